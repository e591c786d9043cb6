"""A ROS 2 base: velocity commands out on ``cmd_vel``, ``nav_msgs/Odometry`` back.

    ros2://cmd_vel?odom=odom&domain=0&transport=zenoh
    ros2:///robot1/cmd_vel_smoothed?transport=dds&stamped=1&odom_timeout_ms=250

A ROS base has no acknowledgement, so *fresh odometry* stands in for one: a command
counts as acknowledged (``last_ack_s``) when the newest odometry is younger than
``odom_timeout``. Once odometry goes stale (the base driver died, the publisher left,
its stamps stopped), :meth:`Ros2Base.send` publishes zero and raises
:class:`DriverTimeoutError`, and :meth:`Ros2Base.odometry` raises it too, so the
controller faults and brakes exactly as for a RoboClaw that stops answering. The
base's own command timeout (diff_drive_controller's ``cmd_vel_timeout``, the velocity
smoother's) stops it if nothing gets through.

Odometry stamps come from the base's header (its clock, the wall clock on a ROS
robot) and are mapped onto the controller's clock by :class:`~.messages.StampMap`;
a header stamp of zero (some drivers leave it unset) counts as "now".

Options (durations take ``_s`` or ``_ms``), besides the link's (``transport``,
``domain``, ``connect``, ``listen``, ``mode``, ``namespace``, ``node``,
``connect_timeout``; see :class:`~.transport.LinkOptions`):

==============  ==========================================================
odom            odometry topic (``odom``)
stamped         1: publish ``geometry_msgs/TwistStamped`` (Jazzy's
                diff_drive_controller wants it) instead of ``Twist`` (0)
frame_id        header frame of a TwistStamped (``base_link``)
odom_timeout    odometry older than this is stale: a fault (250 ms)
==============  ==========================================================
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Any

from escort_robot.clock import Clock
from escort_robot.config import RobotConfig
from escort_robot.types import Odometry, Twist

from ..bases.motor import MotorDriver
from ..errors import (
    DriverDisconnectedError,
    DriverRefusedError,
    DriverTimeoutError,
    NotConnectedError,
    SpecError,
)
from ..spec import Spec, duration_option_names
from . import messages as m
from .link import open_transport
from .names import COMMAND_QOS, DISTRIBUTION, SENSOR_QOS, topic_name
from .transport import LINK_OPTIONS, LinkOptions, Publisher, Ros2Error, Transport

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Ros2BaseConfig:
    link: LinkOptions
    cmd_topic: str = "cmd_vel"
    odom_topic: str = "odom"
    stamped: bool = False
    frame_id: str = "base_link"
    odom_timeout_s: float = 0.25

    @classmethod
    def from_spec(cls, spec: Spec) -> Ros2BaseConfig:
        spec.check_known(
            [*LINK_OPTIONS, "odom", "stamped", "frame_id", *duration_option_names("odom_timeout")]
        )
        link = LinkOptions.from_spec(spec, node="escort_base")
        cmd = spec.path or "cmd_vel"
        odom = spec.get_str("odom", "odom")
        for name, value in (("path", cmd), ("odom", odom)):
            try:
                topic_name(value, link.namespace)
            except ValueError as exc:
                raise SpecError(f"{spec.raw}: {name}: {exc}") from None
        return cls(
            link=link,
            cmd_topic=cmd,
            odom_topic=odom,
            stamped=spec.get_bool("stamped", False),
            frame_id=spec.get_str("frame_id", "base_link"),
            odom_timeout_s=spec.get_duration_s("odom_timeout", 0.25, min_s=0.01, max_s=10.0),
        )


class Ros2Base(MotorDriver):
    """``cmd_vel`` / ``odom`` behind the MotorDriver interface (see the module docstring)."""

    def __init__(self, config: Ros2BaseConfig, clock: Clock) -> None:
        self.config = config
        self._clock = clock
        link = config.link
        self._cmd = topic_name(config.cmd_topic, link.namespace)
        self._odom_topic = topic_name(config.odom_topic, link.namespace)
        self._name = f"ros2 base {self._cmd} ({link.where})"
        self._lock = threading.Lock()
        self._transport: Transport | None = None
        self._pub: Publisher | None = None
        self._stamps = m.StampMap()
        self._odom: Odometry | None = None  # newest, stamp on our clock
        self._odom_received_s: float | None = None
        self._odom_count = 0
        self._enabled = True
        self._last_ack_s: float | None = None
        self._cmd_type = m.TWIST_STAMPED if config.stamped else m.TWIST
        self.stats = {"commands": 0, "odometry": 0, "stale": 0, "bad_odometry": 0}

    # ---------------------------------------------------------------- lifecycle

    def connect(self) -> None:
        if self.is_connected:
            return
        self._close()
        m.warm_up(self._cmd_type, m.ODOMETRY)
        try:
            transport = open_transport(self.config.link)
        except Ros2Error as exc:
            raise DriverDisconnectedError(f"{self._name}: {exc}") from None
        try:
            self._pub = transport.publisher(self._cmd, self._cmd_type, COMMAND_QOS)
            transport.subscribe(self._odom_topic, m.ODOMETRY, SENSOR_QOS, self._on_odometry)
        except Ros2Error as exc:
            transport.close()
            raise DriverDisconnectedError(f"{self._name}: {exc}") from None
        self._transport = transport
        timeout_s = self.config.link.connect_timeout_s
        if not self._wait_for_odometry(timeout_s):
            problem = self._no_odometry_reason(timeout_s)
            self._close()
            raise DriverTimeoutError(f"{self._name}: {problem}")
        self._publish(Twist(0.0, 0.0))  # start from standstill, whatever the last owner left
        log.info("%s: connected, odometry on %s", self._name, self._odom_topic)

    def _wait_for_odometry(self, timeout_s: float) -> bool:
        end = self._clock.now_s() + timeout_s
        while self._odom_count == 0:
            now = self._clock.now_s()
            if now >= end:
                return False
            self._clock.sleep_until(min(end, now + 0.01))
        return True

    def _no_odometry_reason(self, timeout_s: float) -> str:
        others = self._transport.publisher_types(self._odom_topic) if self._transport else set()
        others.discard(m.ODOMETRY)
        if others:
            return (
                f"{self._odom_topic} is published as {', '.join(sorted(others))}, "
                f"expected {m.ODOMETRY}"
            )
        if self.stats["bad_odometry"]:
            return f"odometry on {self._odom_topic} could not be decoded as {m.ODOMETRY}"
        return (
            f"no odometry on {self._odom_topic} within {timeout_s:g} s "
            "(is the base driver running, on this domain and transport?)"
        )

    def disconnect(self) -> None:
        if self._transport is None:
            return
        self.stop()
        self._close()

    def _close(self) -> None:
        transport, self._transport, self._pub = self._transport, None, None
        if transport is not None:
            transport.close()
        with self._lock:
            self._odom, self._odom_received_s, self._odom_count = None, None, 0
        self._stamps = m.StampMap()

    @property
    def is_connected(self) -> bool:
        return self._transport is not None

    # ----------------------------------------------------------------- commands

    def send(self, twist: Twist) -> None:
        self._require("send")
        if not twist.is_finite():
            raise DriverRefusedError(f"{self._name}: refused non-finite command {twist}")
        moving = twist.linear_mps != 0.0 or twist.angular_radps != 0.0
        if moving and not self._enabled:
            raise DriverRefusedError(f"{self._name}: disabled; call enable() first")
        now = self._clock.now_s()
        stale = self._staleness(now)
        if stale is not None:
            self._publish(Twist(0.0, 0.0))  # a base we cannot see gets no motion
            self.stats["stale"] += 1
            raise DriverTimeoutError(f"{self._name}: {stale}")
        self._publish(twist)
        self._last_ack_s = now

    def stop(self) -> None:
        if self._transport is None:
            return
        try:
            self._publish(Twist(0.0, 0.0))
        except DriverDisconnectedError as exc:
            log.warning("%s: stop not sent: %s", self._name, exc)

    def enable(self) -> None:
        self._require("enable")
        self._enabled = True

    def disable(self) -> None:
        self._require("disable")
        self._enabled = False
        self._publish(Twist(0.0, 0.0))

    def odometry(self) -> Odometry:
        self._require("read odometry")
        stale = self._staleness(self._clock.now_s())
        if stale is not None:
            raise DriverTimeoutError(f"{self._name}: {stale}")
        with self._lock:
            assert self._odom is not None
            return self._odom

    @property
    def last_ack_s(self) -> float | None:
        return self._last_ack_s

    @property
    def info(self) -> dict[str, str]:
        cfg = self.config
        state = "closed"
        if self._transport is not None:
            state = self._staleness(self._clock.now_s()) or ("ok" if self._enabled else "disabled")
        return {
            "model": f"ROS 2 {DISTRIBUTION} base over {cfg.link.transport}",
            "firmware": "n/a",
            "command_topic": f"{self._cmd} ({self._cmd_type})",
            "odometry_topic": f"{self._odom_topic} ({m.ODOMETRY})",
            "link": cfg.link.where,
            "odom_timeout_s": f"{cfg.odom_timeout_s:g}",
            "state": state,
        }

    # ---------------------------------------------------------------- internals

    def _require(self, action: str) -> None:
        if self._transport is None:
            raise NotConnectedError(self._name, action)

    def _staleness(self, now: float) -> str | None:
        """Why the odometry cannot vouch for the base now (None: it is fresh)."""
        with self._lock:
            odom = self._odom
        timeout = self.config.odom_timeout_s
        if odom is None:
            return f"no odometry on {self._odom_topic}"
        age_s = now - odom.stamp_s
        if age_s > timeout:
            return (
                f"odometry on {self._odom_topic} is stale: newest {age_s * 1e3:.0f} ms old, "
                f"limit {timeout * 1e3:g} ms (base driver gone or its stamps stopped)"
            )
        return None

    def _publish(self, twist: Twist) -> None:
        pub = self._pub
        if pub is None:
            raise NotConnectedError(self._name, "send")
        msg: Any = m.twist(twist.linear_mps, twist.angular_radps)
        if self.config.stamped:
            remote = self._stamps.to_remote(self._clock.now_s())
            msg = m.msg_class(m.TWIST_STAMPED)(
                header=m.header(remote or 0.0, self.config.frame_id), twist=msg
            )
        try:
            pub.put(m.encode(msg, self._cmd_type))
        except Ros2Error as exc:
            raise DriverDisconnectedError(f"{self._name}: {exc}") from None
        self.stats["commands"] += 1

    def _on_odometry(self, data: bytes, _source_ns: float) -> None:
        received_s = self._clock.now_s()
        try:
            msg = m.decode(data, m.ODOMETRY)
            remote_s = m.stamp_of(msg.header)
            stamp_s = received_s if remote_s == 0.0 else self._stamps.to_local(remote_s, received_s)
            pose, twist = msg.pose.pose, msg.twist.twist
            odom = Odometry(
                stamp_s=min(stamp_s, received_s),
                x_m=float(pose.position.x),
                y_m=float(pose.position.y),
                yaw_rad=m.yaw_of(pose.orientation),
                linear_mps=float(twist.linear.x),
                angular_radps=float(twist.angular.z),
            )
        except Exception as exc:  # garbage on the topic: counted, never raised in a callback
            self.stats["bad_odometry"] += 1
            if self.stats["bad_odometry"] == 1:
                log.warning("%s: undecodable odometry: %s", self._name, exc)
            return
        if not all(math.isfinite(v) for v in (odom.x_m, odom.y_m, odom.yaw_rad)):
            self.stats["bad_odometry"] += 1
            return
        with self._lock:
            if self._odom is not None and odom.stamp_s < self._odom.stamp_s:
                return  # out of order: keep the newest
            self._odom = odom
            self._odom_received_s = received_s
            self._odom_count += 1
        self.stats["odometry"] += 1


def open_ros2_base(spec: Spec, clock: Clock, robot: RobotConfig | None) -> MotorDriver:
    """Registry factory for ``ros2://`` bases."""
    try:
        config = Ros2BaseConfig.from_spec(spec)
    except SpecError:
        raise
    except ValueError as exc:
        raise SpecError(f"{spec.raw}: {exc}") from None
    return Ros2Base(config, clock)
