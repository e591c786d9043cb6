"""ROS 2 messages as CDR bytes, from rosbags' pure-Python type store (Jazzy's types).

The type store is built once; each message type's first (de)serialisation compiles
code for it (~20-30 ms), so drivers call :func:`warm_up` with their types at connect
instead of paying that on the first control tick.

Stamps: a ROS ``builtin_interfaces/Time`` is seconds + nanoseconds on the sender's
clock (the wall clock on a ROS 2 robot). :class:`StampMap` carries them onto the
controller's injected clock.
"""

from __future__ import annotations

import functools
import math
import threading
from typing import Any

try:
    from rosbags.typesys import Stores, get_typestore
except ImportError as exc:  # the registry turns this into one line naming the spec
    raise ImportError(
        f"ROS 2 needs the ros2 extra (pip install 'escort-robot[ros2]'): {exc}"
    ) from None

from .names import DISTRIBUTION

_STORE_OF = {"jazzy": Stores.ROS2_JAZZY}

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
STRING = "std_msgs/msg/String"


@functools.cache
def typestore() -> Any:
    return get_typestore(_STORE_OF[DISTRIBUTION])


def msg_class(typename: str) -> Any:
    try:
        return typestore().types[typename]
    except KeyError:
        raise ValueError(f"{typename} is not a {DISTRIBUTION} message type rosbags knows") from None


@functools.cache
def type_hash(typename: str) -> str:
    """The RIHS01 hash ROS 2 (Iron and later) names a type's wire layout with."""
    msg_class(typename)
    return str(typestore().hash_rihs01(typename))


def encode(msg: Any, typename: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typename))


def decode(data: bytes | bytearray | memoryview, typename: str) -> Any:
    return typestore().deserialize_cdr(bytes(data), typename)


def warm_up(*typenames: str) -> None:
    """Compile the (de)serialisers of these types now (see the module docstring)."""
    for name in typenames:
        decode(encode(default(name), name), name)


def default(typename: str) -> Any:
    """A message of ``typename`` with every field zero / empty."""
    return _build(typename)


def _build(typename: str) -> Any:
    import numpy as np

    store = typestore()
    _, fields = store.fielddefs[typename]
    values: dict[str, Any] = {}
    for name, (kind, detail) in fields:
        values[name] = _zero(store, kind, detail, np)
    return msg_class(typename)(**values)


def _zero(store: Any, kind: int, detail: Any, np: Any) -> Any:
    # rosbags' Nodetype: 1 BASE, 2 NAME, 3 ARRAY (fixed), 4 SEQUENCE
    if kind == 1:
        base = detail[0]
        return "" if base == "string" else (False if base == "bool" else 0)
    if kind == 2:
        return _build(detail)
    sub_kind, sub_detail = detail[0]
    length = detail[1] if kind == 3 else 0
    if sub_kind == 1 and sub_detail[0] != "string":
        dtype = {"bool": np.bool_, "octet": np.uint8, "char": np.uint8}.get(
            sub_detail[0], sub_detail[0]
        )
        return np.zeros(length, dtype=dtype)
    return [_zero(store, sub_kind, sub_detail, np) for _ in range(length)]


def time_msg(stamp_s: float) -> Any:
    sec = math.floor(stamp_s)
    nanosec = min(999_999_999, round((stamp_s - sec) * 1e9))
    return msg_class("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=int(nanosec))


def header(stamp_s: float, frame_id: str) -> Any:
    return msg_class("std_msgs/msg/Header")(stamp=time_msg(stamp_s), frame_id=frame_id)


def stamp_of(msg_header: Any) -> float:
    return float(msg_header.stamp.sec) + float(msg_header.stamp.nanosec) * 1e-9


def yaw_of(q: Any) -> float:
    """Heading (rad) of a quaternion: rotation about z."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion(yaw_rad: float) -> Any:
    q = msg_class("geometry_msgs/msg/Quaternion")
    return q(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return msg_class("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def twist(linear_mps: float, angular_radps: float) -> Any:
    return msg_class(TWIST)(linear=vector3(linear_mps), angular=vector3(z=angular_radps))


class StampMap:
    """Sender stamps onto the controller's clock: ``local = remote + offset``.

    The offset is the smallest ``receive - send`` seen: the transport's least delay
    counts as zero, so a message that waited in a queue keeps its true, older stamp,
    and a sender whose stamps stop advancing (a frozen driver, its clock stepped back)
    reads as ever older, never as fresh. A sender clock that steps forward simply
    lowers the offset.
    """

    def __init__(self) -> None:
        self._offset_s: float | None = None
        self._lock = threading.Lock()

    def to_local(self, remote_s: float, received_s: float) -> float:
        with self._lock:
            seen = received_s - remote_s
            if self._offset_s is None or seen < self._offset_s:
                self._offset_s = seen
            return remote_s + self._offset_s

    def to_remote(self, local_s: float) -> float | None:
        with self._lock:
            return None if self._offset_s is None else local_s - self._offset_s
