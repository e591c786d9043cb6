"""How ROS 2 (Jazzy) names things on the wire: topics, types, QoS, liveliness, attachments.

Pure functions and constants, no middleware import, so they can be tested alone.

rmw_zenoh (the Jazzy release, rmw_zenoh_cpp 0.2) puts a topic's samples on the key

    <domain>/<topic without leading '/'>/<DDS type name>/<RIHS01 type hash>
    0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16...

and announces every node, publisher and subscription with a liveliness token

    @ros2_lv/<domain>/<zenoh id>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/
        <node name>[/<topic>/<type>/<type hash>/<qos>]

where each name has its '/' replaced by '%' (an empty one is just '%') and the QoS is
``reliability:durability:history,depth:deadline_s,ns:lifespan_s,ns:liveliness,s,ns``
with a field left empty where it equals rmw_zenoh's default (reliable, volatile,
keep last 10). DDS (any rmw) uses ``rt/<topic>`` and the same DDS type name.

Each sample of rmw_zenoh carries an attachment: sequence number (int64), source
timestamp (int64 ns, wall clock) and the publisher's 16-byte GID, in zenoh-ext's
serialisation (little-endian integers, fixed arrays without a length). Early Jazzy
builds (2024-10) put a key before each value (``sequence_number``, ... as
length-prefixed strings); :func:`decode_attachment` reads both, :func:`encode_attachment`
writes the newer layout.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass
from typing import Literal

DISTRIBUTION = "jazzy"  # the ROS 2 distribution whose wire format this speaks
GID_BYTES = 16  # RMW_GID_STORAGE_SIZE since Iron
_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/msg/([A-Za-z][A-Za-z0-9_]*)$")
_TOPIC_RE = re.compile(r"^/?[A-Za-z_~{][A-Za-z0-9_/{}~]*$")

Reliability = Literal["reliable", "best_effort"]
Durability = Literal["volatile", "transient_local"]

# rmw's enum values (rmw/types.h), as they appear in liveliness tokens.
_RELIABILITY_CODE = {"reliable": 1, "best_effort": 2}
_DURABILITY_CODE = {"transient_local": 1, "volatile": 2}
_DEFAULT_DEPTH = 10


@dataclass(frozen=True)
class Qos:
    """The QoS policies this project uses (history is always keep-last)."""

    reliability: Reliability = "reliable"
    depth: int = _DEFAULT_DEPTH
    durability: Durability = "volatile"

    def __post_init__(self) -> None:
        if self.reliability not in _RELIABILITY_CODE:
            raise ValueError(f"reliability {self.reliability!r}: reliable or best_effort")
        if self.durability not in _DURABILITY_CODE:
            raise ValueError(f"durability {self.durability!r}: volatile or transient_local")
        if not 1 <= self.depth <= 10_000:
            raise ValueError(f"depth {self.depth}: expected 1..10000")


# What ROS tools expect (rclcpp's rmw_qos_profile_sensor_data, a command topic).
SENSOR_QOS = Qos("best_effort", 5)
COMMAND_QOS = Qos("reliable", 1)
DEFAULT_QOS = Qos()
LATCHED_QOS = Qos("reliable", 1, "transient_local")


def check_type(typename: str) -> str:
    """``pkg/msg/Name`` or raise ValueError."""
    if not _TYPE_RE.match(typename):
        raise ValueError(f"message type {typename!r}: expected package/msg/Name")
    return typename


def dds_type_name(typename: str) -> str:
    """geometry_msgs/msg/Twist -> geometry_msgs::msg::dds_::Twist_ (both middlewares)."""
    match = _TYPE_RE.match(typename)
    if match is None:
        raise ValueError(f"message type {typename!r}: expected package/msg/Name")
    package, name = match.groups()
    return f"{package}::msg::dds_::{name}_"


def ros_type_name(dds_name: str) -> str:
    """The inverse of :func:`dds_type_name` (names that are not ROS types pass through)."""
    parts = dds_name.split("::")
    if len(parts) == 4 and parts[2] == "dds_" and parts[3].endswith("_"):
        return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"
    return dds_name


def topic_name(topic: str, namespace: str = "") -> str:
    """The fully qualified topic: ``odom`` in namespace ``/robot1`` is ``/robot1/odom``."""
    if not topic or not _TOPIC_RE.match(topic) or "//" in topic or topic.endswith("/"):
        raise ValueError(f"topic {topic!r} is not a valid ROS 2 topic name")
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{topic}"


def zenoh_topic_key(domain: int, topic: str, typename: str, type_hash: str) -> str:
    """rmw_zenoh's key expression for a topic's samples."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(typename)}/{type_hash}"


def dds_topic_name(topic: str) -> str:
    """The DDS topic of a ROS 2 topic: ``/cmd_vel`` -> ``rt/cmd_vel``."""
    return "rt/" + topic.strip("/")


def mangle(name: str) -> str:
    """A name inside a liveliness token: '/' -> '%' (so '/' and '' become '%')."""
    return name.replace("/", "%") if name else "%"


def qos_keyexpr(qos: Qos) -> str:
    """The QoS field of a liveliness token, defaults left empty as rmw_zenoh writes it."""
    rel = "" if qos.reliability == "reliable" else str(_RELIABILITY_CODE[qos.reliability])
    dur = "" if qos.durability == "volatile" else str(_DURABILITY_CODE[qos.durability])
    depth = "" if qos.depth == _DEFAULT_DEPTH else str(qos.depth)
    return f"{rel}:{dur}:,{depth}:,:,:,,"


def parse_qos_keyexpr(text: str) -> Qos | None:
    """The reliability, durability and depth of a token's QoS field (None: unreadable)."""
    parts = text.split(":")
    if len(parts) < 6:
        return None
    history = parts[2].split(",")
    try:
        rel = {"": "reliable", "1": "reliable", "2": "best_effort"}[parts[0]]
        dur = {"": "volatile", "2": "volatile", "1": "transient_local"}[parts[1]]
        depth = int(history[1]) if len(history) > 1 and history[1] else _DEFAULT_DEPTH
        return Qos(rel, depth, dur)  # type: ignore[arg-type]
    except (KeyError, ValueError):
        return None


@dataclass(frozen=True)
class Entity:
    """One liveliness token's meaning."""

    domain: int
    zid: str
    node_id: int
    entity_id: int
    kind: str  # NN node, MP publisher, MS subscription, SS/SC services
    namespace: str
    node: str
    topic: str | None = None  # fully qualified, with its leading '/'
    typename: str | None = None  # ROS form, pkg/msg/Name
    type_hash: str | None = None
    qos: Qos | None = None


def liveliness_key(entity: Entity, enclave: str = "") -> str:
    parts = [
        "@ros2_lv",
        str(entity.domain),
        entity.zid,
        str(entity.node_id),
        str(entity.entity_id),
        entity.kind,
        mangle(enclave),
        mangle(entity.namespace),
        mangle(entity.node),
    ]
    if entity.topic is not None:
        assert entity.typename is not None and entity.type_hash is not None
        parts += [
            mangle(entity.topic),
            mangle(dds_type_name(entity.typename)),
            mangle(entity.type_hash),
            qos_keyexpr(entity.qos or DEFAULT_QOS),
        ]
    return "/".join(parts)


def parse_liveliness_key(key: str) -> Entity | None:
    """The entity a token names, or None for a token that is not rmw_zenoh's."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != "@ros2_lv":
        return None

    def unmangle(text: str) -> str:
        return "" if text == "%" else text.replace("%", "/")

    try:
        domain, node_id, entity_id = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        return None
    entity = Entity(
        domain, parts[2], node_id, entity_id, parts[5], unmangle(parts[7]), unmangle(parts[8])
    )
    if len(parts) >= 13:
        # A QoS field may itself contain no '/', so the topic fields are fixed places.
        return Entity(
            **{
                **entity.__dict__,
                "topic": unmangle(parts[9]),
                "typename": ros_type_name(unmangle(parts[10])),
                "type_hash": unmangle(parts[11]),
                "qos": parse_qos_keyexpr(parts[12]),
            }
        )
    return entity


def gid_of(key: str) -> bytes:
    """A stable 16-byte GID for an entity (rmw_zenoh hashes its token likewise)."""
    return hashlib.blake2b(key.encode(), digest_size=GID_BYTES).digest()


def encode_attachment(sequence: int, source_stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-sample attachment (the layout without keys)."""
    if len(gid) != GID_BYTES:
        raise ValueError(f"a GID has {GID_BYTES} bytes, got {len(gid)}")
    return struct.pack("<qq", sequence, source_stamp_ns) + gid


def _read_string(data: bytes, at: int) -> tuple[str, int]:
    """A zenoh-ext string: LEB128 length, then UTF-8."""
    length, shift = 0, 0
    while True:
        if at >= len(data):
            raise ValueError("attachment ends inside a length")
        byte = data[at]
        at += 1
        length |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            break
    end = at + length
    if end > len(data):
        raise ValueError("attachment ends inside a string")
    return data[at:end].decode("utf-8", "replace"), end


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence, source stamp ns, gid) from either Jazzy layout; ValueError if neither."""
    plain = 16 + GID_BYTES
    if len(data) == plain:
        seq, stamp = struct.unpack_from("<qq", data)
        return seq, stamp, bytes(data[16:])
    at, values = 0, {}
    for key, size in (("sequence_number", 8), ("source_timestamp", 8), ("source_gid", GID_BYTES)):
        name, at = _read_string(data, at)
        if name != key:
            raise ValueError(f"attachment field {name!r} where {key!r} was expected")
        values[key] = data[at : at + size]
        at += size
        if len(values[key]) != size:
            raise ValueError(f"attachment ends inside {key}")
    (seq,) = struct.unpack("<q", values["sequence_number"])
    (stamp,) = struct.unpack("<q", values["source_timestamp"])
    return seq, stamp, bytes(values["source_gid"])
