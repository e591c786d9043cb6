"""What the robot tells a ROS 2 graph: diagnostics, the escortee, the mode, the prompts.

    escort-robot run ... --ros2 'ros2://?transport=zenoh&domain=0'

A :class:`RosGraphPublisher` is a ControlStack listener: the control thread only hands
it the tick record (newest wins; prompts and mode changes are queued, never lost), and
its own thread publishes, so a slow or unreachable middleware never delays a tick.

==========================  ===================================  ======================
topic                       type                                 QoS
==========================  ===================================  ======================
/diagnostics                diagnostic_msgs/DiagnosticArray      reliable, depth 10; 1 Hz
/escort/escortee            geometry_msgs/PointStamped (odom)    best effort, depth 5;
                                                                 each new estimate, <= 20 Hz
/escort/mode                std_msgs/String                      reliable, transient local,
                                                                 depth 1; on change and 1 Hz
/escort/prompt              std_msgs/String                      reliable, depth 10; each prompt
==========================  ===================================  ======================

Transient local (latching) is DDS's; over zenoh a late subscriber gets the mode with the
next diagnostics, within a second. Header stamps are the controller's clock carried onto
the wall clock (what ROS 2 nodes stamp with) by one offset read at start.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from escort_robot.hardware import Camera, MotorDriver
from escort_robot.hardware.ros2 import messages as m
from escort_robot.hardware.ros2.names import DEFAULT_QOS, LATCHED_QOS, SENSOR_QOS
from escort_robot.hardware.ros2.transport import Publisher, Ros2Error, Transport
from escort_robot.runtime.control_stack import TickRecord
from escort_robot.types import Mode

log = logging.getLogger("escort_robot.ros2")

_OK, _WARN, _ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
_POINT_PERIOD_S = 0.05


class RosGraphPublisher:
    """Publishes the topics of the module docstring from tick records."""

    def __init__(
        self,
        transport: Transport,
        *,
        robot_name: str,
        camera: Camera | None = None,
        base: MotorDriver | None = None,
        odom_frame: str = "odom",
        diagnostics_period_s: float = 1.0,
        now_s: Callable[[], float] = time.monotonic,
        wall_offset_s: float | None = None,
    ) -> None:
        self._transport = transport
        self._robot = robot_name
        self._camera = camera
        self._base = base
        self._frame = odom_frame
        self._period_s = diagnostics_period_s
        self._now_s = now_s
        self._wall_offset_s = time.time() - now_s() if wall_offset_s is None else wall_offset_s
        m.warm_up(m.DIAGNOSTIC_ARRAY, m.POINT_STAMPED, m.STRING)
        self._pubs: dict[str, tuple[Publisher, str]] = {
            "diagnostics": (
                transport.publisher("/diagnostics", m.DIAGNOSTIC_ARRAY, DEFAULT_QOS),
                m.DIAGNOSTIC_ARRAY,
            ),
            "escortee": (
                transport.publisher("/escort/escortee", m.POINT_STAMPED, SENSOR_QOS),
                m.POINT_STAMPED,
            ),
            "mode": (transport.publisher("/escort/mode", m.STRING, LATCHED_QOS), m.STRING),
            "prompt": (transport.publisher("/escort/prompt", m.STRING, DEFAULT_QOS), m.STRING),
        }
        self._cond = threading.Condition()
        self._latest: TickRecord | None = None
        self._said: list[tuple[float, str]] = []
        self._mode: Mode | None = None
        self._mode_sent: Mode | None = None
        self._faults: dict[str, str] = {}
        self._closed = False
        self._errors = 0
        self.published: dict[str, int] = dict.fromkeys(self._pubs, 0)
        self._thread = threading.Thread(target=self._run, name="escort-ros2-graph", daemon=True)
        self._thread.start()

    # ------------------------------------------------------- control thread side

    def on_tick(self, record: TickRecord) -> None:
        """A ControlStack listener: never blocks, never raises."""
        with self._cond:
            self._latest = record
            self._mode = record.decision.mode
            if record.decision.prompt:
                self._said.append((record.stamp_s, record.decision.prompt))
            for f in record.faults:
                self._faults[f.source] = f.message
            if record.operator is not None and record.operator.value == "reset":
                self._faults.clear()
            self._cond.notify()

    def close(self, close_transport: bool = False) -> None:
        """Stop publishing; ``close_transport``: close the transport too (its session and
        callback threads, which would otherwise keep the process from exiting)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(2.0)
        if close_transport:
            self._transport.close()

    # ---------------------------------------------------------- own thread side

    def _run(self) -> None:
        next_diag = self._now_s()
        last_point_stamp: float | None = None
        while True:
            with self._cond:
                self._cond.wait(_POINT_PERIOD_S)
                closed = self._closed
                record, said, self._said = self._latest, self._said, []
                mode = self._mode
                faults = dict(self._faults)
            if mode is not None and mode is not self._mode_sent:
                self._put("mode", self._string(mode.value))
                self._mode_sent = mode
            for _stamp_s, text in said:
                self._put("prompt", self._string(text))
            est = None if record is None else record.estimate
            fresh = est is not None and est.seen and est.stamp_s != last_point_stamp
            if fresh and record is not None and record.odometry is not None:
                assert est is not None
                self._put("escortee", self._point(record))
                last_point_stamp = est.stamp_s
            now = self._now_s()
            if now >= next_diag or closed:
                next_diag = now + self._period_s
                self._put("diagnostics", self._diagnostics(record, mode, faults))
                if mode is not None:  # late joiners over zenoh (no transient local there)
                    self._put("mode", self._string(mode.value))
            if closed:
                return

    def _put(self, name: str, msg: Any) -> None:
        pub, typename = self._pubs[name]
        try:
            pub.put(m.encode(msg, typename))
            self.published[name] += 1
        except (Ros2Error, ValueError, TypeError) as exc:
            self._errors += 1
            if self._errors == 1:  # one line, not one per tick
                log.warning("ROS 2 graph: publishing %s failed: %s", name, exc)

    def _ros_stamp(self, stamp_s: float) -> float:
        return stamp_s + self._wall_offset_s

    def _string(self, text: str) -> Any:
        return m.msg_class(m.STRING)(data=text)

    def _point(self, record: TickRecord) -> Any:
        est, odom = record.estimate, record.odometry
        assert est is not None and odom is not None
        c, s = math.cos(odom.yaw_rad), math.sin(odom.yaw_rad)
        x = odom.x_m + c * est.x_m - s * est.y_m  # robot frame -> odom frame
        y = odom.y_m + s * est.x_m + c * est.y_m
        point = m.msg_class("geometry_msgs/msg/Point")(x=x, y=y, z=0.0)
        return m.msg_class(m.POINT_STAMPED)(
            header=m.header(self._ros_stamp(est.stamp_s), self._frame), point=point
        )

    def _diagnostics(self, record: TickRecord | None, mode: Mode | None, faults: dict) -> Any:
        status = m.msg_class("diagnostic_msgs/msg/DiagnosticStatus")
        kv = m.msg_class("diagnostic_msgs/msg/KeyValue")
        stamp = self._ros_stamp(self._now_s() if record is None else record.stamp_s)
        controller_level = _ERROR if mode is Mode.FAULT else _OK
        ctrl_values = [kv(key="mode", value=mode.value if mode else "starting")]
        ctrl_values += [kv(key=f"fault.{src}", value=msg) for src, msg in sorted(faults.items())]
        if record is not None:
            twist = record.command.twist
            ctrl_values.append(kv(key="command_linear_mps", value=f"{twist.linear_mps:.3f}"))
            ctrl_values.append(kv(key="command_angular_radps", value=f"{twist.angular_radps:.3f}"))
        reason = "" if record is None else record.decision.reason
        statuses = [
            status(
                level=controller_level,
                name="escort_robot: controller",
                message=(mode.value if mode else "starting") + (f": {reason}" if reason else ""),
                hardware_id=self._robot,
                values=ctrl_values,
            )
        ]
        # (diagnostic name, device, the fault source that blames it)
        for name, device, source in (
            ("camera", self._camera, "camera"),
            ("base", self._base, "driver"),
        ):
            if device is None:
                continue
            try:
                info = dict(device.info)
            except Exception as exc:  # a driver's report must not stop the others
                info = {"state": f"unreadable ({type(exc).__name__})"}
            if name == "camera" and isinstance(device, Camera):
                st = device.stats
                info.update(
                    frames=str(st.frames),
                    dropped=str(st.dropped),
                    repeated=str(st.stalled),
                    reconnects=str(st.reconnects),
                )
            state = info.get("state", "unknown")
            level = _ERROR if source in faults else (_OK if state == "ok" else _WARN)
            statuses.append(
                status(
                    level=level,
                    name=f"escort_robot: {name}",
                    message=state,
                    hardware_id=self._robot,
                    values=[kv(key=k, value=str(v)) for k, v in sorted(info.items())],
                )
            )
        return m.msg_class(m.DIAGNOSTIC_ARRAY)(header=m.header(stamp, ""), status=statuses)
