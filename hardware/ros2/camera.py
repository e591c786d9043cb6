"""A ROS 2 camera: ``sensor_msgs/Image`` or ``CompressedImage``, checked against ``CameraInfo``.

    ros2://image_raw?transport=zenoh
    ros2:///rear_camera/image_raw/compressed?info=/rear_camera/camera_info&transport=dds

The subscription keeps only the newest message (undecoded); :meth:`Ros2Camera.read`
decodes it, so a reader slower than the camera skips frames and counts them as
dropped (``Frame.index`` is the count of messages received), as the other cameras do.
``stamp_s`` is the header's capture stamp on the controller's clock
(:class:`~.messages.StampMap`; a zero stamp counts as the receive time).

A path ending in ``/compressed`` (image_transport's name) takes JPEG or PNG
``CompressedImage``; otherwise ``Image`` in ``bgr8``, ``rgb8``, ``mono8``, ``bgra8`` or
``rgba8``. ``CameraInfo`` (default: ``camera_info`` beside the image topic; ``info=none``
skips it) must agree with the robot file's camera: ``escort-robot run`` passes the
robot's size and intrinsics as ``expect_*`` options, and connect() refuses a camera
whose K matrix or size differs by more than ``intrinsics_tolerance`` (2 %).

Options besides the link's (see :class:`~.transport.LinkOptions`):
``info``, ``timeout`` (read waits this long for a new image before the camera counts
as lost; 1 s), ``expect_width``, ``expect_height``, ``expect_fx``, ``expect_fy``,
``expect_cx``, ``expect_cy``, ``intrinsics_tolerance``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from escort_robot.clock import Clock

from ..cameras.camera import Camera, CameraStats, Frame, FrameCounter
from ..errors import CameraError, CameraLostError, NotConnectedError, SpecError
from ..spec import Spec, duration_option_names
from . import messages as m
from .link import open_transport
from .names import DISTRIBUTION, SENSOR_QOS, topic_name
from .transport import LINK_OPTIONS, LinkOptions, Ros2Error, Transport

log = logging.getLogger(__name__)

_EXPECT = ("width", "height", "fx", "fy", "cx", "cy")
_CHANNELS = {"bgr8": 3, "rgb8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}


@dataclass(frozen=True)
class Ros2CameraConfig:
    link: LinkOptions
    image_topic: str
    info_topic: str | None  # None: no CameraInfo check
    compressed: bool
    read_timeout_s: float = 1.0
    expect: tuple[tuple[str, float], ...] = ()  # (name, value) from the robot file
    intrinsics_tolerance: float = 0.02

    @classmethod
    def from_spec(cls, spec: Spec) -> Ros2CameraConfig:
        spec.check_known(
            [
                *LINK_OPTIONS,
                "info",
                *duration_option_names("timeout"),
                *(f"expect_{k}" for k in _EXPECT),
                "intrinsics_tolerance",
            ]
        )
        link = LinkOptions.from_spec(spec, node="escort_camera")
        image = spec.path or "image_raw"
        compressed = image.rstrip("/").endswith("/compressed") or image == "compressed"
        try:
            full = topic_name(image, link.namespace)
            stem = full[: -len("/compressed")] if compressed else full
            default_info = stem.rsplit("/", 1)[0] + "/camera_info"
            info = spec.get_str("info", default_info)
            info_topic = None if info == "none" else topic_name(info, link.namespace)
        except ValueError as exc:
            raise SpecError(f"{spec.raw}: {exc}") from None
        expect = tuple(
            (k, v)
            for k in _EXPECT
            if (v := spec.get_float(f"expect_{k}", None, min=0.0, max=100_000.0)) is not None
        )
        return cls(
            link=link,
            image_topic=full,
            info_topic=info_topic,
            compressed=compressed,
            read_timeout_s=spec.get_duration_s("timeout", 1.0, min_s=0.01, max_s=60.0),
            expect=expect,
            intrinsics_tolerance=spec.get_float("intrinsics_tolerance", 0.02, min=0.0, max=1.0),
        )


class Ros2Camera(Camera):
    """The newest image of a ROS 2 topic behind the Camera interface."""

    def __init__(self, config: Ros2CameraConfig, clock: Clock) -> None:
        self.config = config
        self._clock = clock
        self._type = m.COMPRESSED_IMAGE if config.compressed else m.IMAGE
        self._name = f"ros2 camera {config.image_topic} ({config.link.where})"
        self._cond = threading.Condition()
        self._transport: Transport | None = None
        self._latest: tuple[bytes, float, int] | None = None  # (CDR, received_s, index)
        self._received = 0
        self._info: object | None = None
        self._stamps = m.StampMap()
        self._counter = FrameCounter()
        self._last_index = 0
        self._lost = False
        self._ever_connected = False
        self._size = ""

    # ---------------------------------------------------------------- lifecycle

    def connect(self) -> None:
        if self._transport is not None and not self._lost:
            return
        if self._transport is None:
            self._open()
        elif not self._wait(self._last_index, self.config.link.connect_timeout_s):
            raise CameraLostError(f"{self._name}: still no image")
        if self._ever_connected:
            self._counter.reconnected()
        self._ever_connected = True
        self._lost = False

    def _open(self) -> None:
        cfg = self.config
        m.warm_up(self._type, m.CAMERA_INFO)
        try:
            transport = open_transport(cfg.link)
            transport.subscribe(cfg.image_topic, self._type, SENSOR_QOS, self._on_image)
            if cfg.info_topic is not None:
                transport.subscribe(cfg.info_topic, m.CAMERA_INFO, SENSOR_QOS, self._on_info)
        except Ros2Error as exc:
            raise CameraError(f"{self._name}: {exc}") from None
        self._transport = transport
        timeout_s = cfg.link.connect_timeout_s
        try:
            if not self._wait(0, timeout_s):
                others = transport.publisher_types(cfg.image_topic) - {self._type}
                if others:
                    raise CameraError(
                        f"{self._name}: {cfg.image_topic} is published as "
                        f"{', '.join(sorted(others))}, expected {self._type}"
                    )
                raise CameraError(
                    f"{self._name}: no image on {cfg.image_topic} within {timeout_s:g} s "
                    "(is the camera driver running, on this domain and transport?)"
                )
            if cfg.info_topic is not None:
                self._check_info(timeout_s)
        except CameraError:
            self.disconnect()
            raise

    def _check_info(self, timeout_s: float) -> None:
        cfg = self.config
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._info is None and time.monotonic() < end:
                self._cond.wait(0.01)
            info = self._info
        if info is None:
            raise CameraError(
                f"{self._name}: no CameraInfo on {cfg.info_topic} within {timeout_s:g} s "
                "(give info=none to run on the robot file's intrinsics unchecked)"
            )
        got = {
            "width": float(info.width),  # type: ignore[attr-defined]
            "height": float(info.height),  # type: ignore[attr-defined]
            "fx": float(info.k[0]),  # type: ignore[attr-defined]
            "fy": float(info.k[4]),  # type: ignore[attr-defined]
            "cx": float(info.k[2]),  # type: ignore[attr-defined]
            "cy": float(info.k[5]),  # type: ignore[attr-defined]
        }
        tol = cfg.intrinsics_tolerance
        for name, want in cfg.expect:
            have = got[name]
            if abs(have - want) > tol * max(abs(want), 1.0):
                raise CameraError(
                    f"{self._name}: CameraInfo on {cfg.info_topic} says {name}={have:g}, "
                    f"the robot file's camera {want:g} (tolerance {tol:.0%}): calibrate the "
                    "robot file's camera: section or fix the camera driver"
                )

    def disconnect(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    @property
    def is_connected(self) -> bool:
        return self._transport is not None and not self._lost

    # ---------------------------------------------------------------------- read

    def read(self) -> Frame:
        if self._transport is None:
            raise NotConnectedError(self._name, "read")
        if self._lost:
            raise CameraLostError(f"{self._name}: camera lost; reconnect to read")
        if not self._wait(self._last_index, self.config.read_timeout_s):
            self._lost = True
            raise CameraLostError(
                f"{self._name}: no image for {self.config.read_timeout_s:g} s (publisher gone?)"
            )
        with self._cond:
            assert self._latest is not None
            data, received_s, index = self._latest
        self._last_index = index
        try:
            msg = m.decode(data, self._type)
            image = self._image(msg)
        except CameraError:
            raise
        except Exception as exc:
            raise CameraError(f"{self._name}: undecodable {self._type}: {exc}") from None
        remote_s = m.stamp_of(msg.header)
        stamp_s = received_s if remote_s == 0.0 else self._stamps.to_local(remote_s, received_s)
        frame = Frame(image=image, stamp_s=min(stamp_s, received_s), index=index, source=self._name)
        self._counter.count(frame)
        self._size = f"{frame.width_px}x{frame.height_px}"
        return frame

    def _wait(self, after_index: int, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._received <= after_index:
                remaining = end - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._cond.wait(remaining)
        return True

    def _image(self, msg: object) -> np.ndarray:
        if self.config.compressed:
            raw = np.frombuffer(bytes(msg.data), np.uint8)  # type: ignore[attr-defined]
            image = cv2.imdecode(raw, cv2.IMREAD_COLOR)
            if image is None:
                fmt = msg.format  # type: ignore[attr-defined]
                raise CameraError(f"{self._name}: cannot decode a {fmt!r} CompressedImage")
            return image
        enc = str(msg.encoding)  # type: ignore[attr-defined]
        channels = _CHANNELS.get(enc)
        if channels is None:
            raise CameraError(
                f"{self._name}: image encoding {enc!r} is not supported; "
                f"expected one of {', '.join(_CHANNELS)}"
            )
        h, w, step = int(msg.height), int(msg.width), int(msg.step)  # type: ignore[attr-defined]
        data = np.asarray(msg.data, dtype=np.uint8)  # type: ignore[attr-defined]
        if step < w * channels or data.size < h * step:
            raise CameraError(f"{self._name}: {w}x{h} {enc} image with step {step}: too short")
        rows = data[: h * step].reshape(h, step)[:, : w * channels]
        pixels = rows.reshape(h, w, channels)  # [H, W, C]
        if enc == "bgr8":
            return np.ascontiguousarray(pixels)
        code = {
            "rgb8": cv2.COLOR_RGB2BGR,
            "mono8": cv2.COLOR_GRAY2BGR,
            "bgra8": cv2.COLOR_BGRA2BGR,
            "rgba8": cv2.COLOR_RGBA2BGR,
        }[enc]
        return cv2.cvtColor(pixels, code)

    # ----------------------------------------------------------------- callbacks

    def _on_image(self, data: bytes, _source_ns: float) -> None:
        received_s = self._clock.now_s()
        with self._cond:
            self._received += 1
            self._latest = (data, received_s, self._received)
            self._cond.notify_all()

    def _on_info(self, data: bytes, _source_ns: float) -> None:
        try:
            info = m.decode(data, m.CAMERA_INFO)
        except Exception as exc:
            log.warning("%s: undecodable CameraInfo: %s", self._name, exc)
            return
        with self._cond:
            self._info = info
            self._cond.notify_all()

    # ------------------------------------------------------------------ reports

    @property
    def stats(self) -> CameraStats:
        return self._counter.stats

    @property
    def info(self) -> dict[str, str]:
        state = "closed" if self._transport is None else "lost" if self._lost else "ok"
        return {
            "source": self._name,
            "type": f"{self._type} ({DISTRIBUTION})",
            "size_px": self._size or "unknown",
            "camera_info": self.config.info_topic or "not checked",
            "state": state,
        }


def open_ros2_camera(spec: Spec, clock: Clock) -> Camera:
    """Registry factory for ``ros2://`` cameras."""
    try:
        config = Ros2CameraConfig.from_spec(spec)
    except SpecError:
        raise
    except ValueError as exc:
        raise SpecError(f"{spec.raw}: {exc}") from None
    return Ros2Camera(config, clock)
