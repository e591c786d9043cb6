"""ROS 2 over DDS with Cyclone DDS: ``rt/<topic>`` and ``pkg::msg::dds_::Name_`` types.

Any ROS 2 rmw on DDS (Fast DDS, ROS's default, and Cyclone) names topics and types
this way and speaks standard RTPS, so a ROS 2 node on the same domain sees these
readers and writers. Cyclone's Python binding wants a Python class per type: they are
generated here from rosbags' field definitions (:func:`idl_class`), and samples are
carried as the CDR bytes rosbags writes (deserialised into the generated class to
write, serialised back on receipt; both sides produce the same bytes).

Samples are taken on the transport's own thread, woken by a WaitSet, not in Cyclone
listener callbacks: a listener running while close() deletes the readers deadlocks
Cyclone's Python finalisers (seen when a publisher vanished mid-run).

Network settings come from Cyclone's own ``CYCLONEDDS_URI`` (interfaces, multicast,
peers), as for a ROS 2 node with ``RMW_IMPLEMENTATION=rmw_cyclonedds_cpp``.

Cyclone's Python objects cost: converting a ``sequence<uint8>`` element by element took
~70 ms for a 640x360 ``bgr8`` frame each way. So samples go in and out as the CDR bytes
themselves, through the binding's own C layer (``ddspy_write``, ``ddspy_take``, what
``DataWriter.write`` and ``DataReader.take`` call after converting; a private module,
hence the extra's pin on cyclonedds 11): the bytes Cyclone would have written are the
ones rosbags writes (checked in the tests). A received sample in another representation
than plain CDR (XCDR2, from a writer that asked for it) takes the converting path, so
the drivers always get plain CDR.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import types as pytypes
from typing import Any

import cyclonedds.idl.types as idl_types
from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import (
    DDSException,
    GuardCondition,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from . import messages
from .names import Qos as RosQos
from .names import dds_topic_name, dds_type_name, ros_type_name, topic_name
from .transport import Callback, LinkOptions, Publisher, Ros2Error, Transport

log = logging.getLogger(__name__)

# Cyclone's field types are subscripted at run time (sequence[uint8]); mypy does not
# know them as generics.
idl: Any = idl_types

_BASE = {
    "bool": bool,
    "byte": idl.byte,
    "octet": idl.byte,
    "char": idl.uint8,
    "int8": idl.int8,
    "uint8": idl.uint8,
    "int16": idl.int16,
    "uint16": idl.uint16,
    "int32": idl.int32,
    "uint32": idl.uint32,
    "int64": idl.int64,
    "uint64": idl.uint64,
    "float32": idl.float32,
    "float64": idl.float64,
}


def _field_type(kind: int, detail: Any) -> Any:
    # rosbags' Nodetype: 1 BASE, 2 NAME, 3 ARRAY (fixed), 4 SEQUENCE
    if kind == 1:
        base, bound = detail
        if base == "string":
            return idl.bounded_str[bound] if bound else str
        if base not in _BASE:
            raise ValueError(f"no DDS mapping for the ROS type {base!r}")
        return _BASE[base]
    if kind == 2:
        return idl_class(detail)
    (sub_kind, sub_detail), length = detail
    sub = _field_type(sub_kind, sub_detail)
    if kind == 3:
        return idl.array[sub, length]
    return idl.sequence[sub, length] if length else idl.sequence[sub]


@functools.cache
def idl_class(typename: str) -> type:
    """A Cyclone IdlStruct with the layout and DDS name of the ROS type ``typename``."""
    _, fields = messages.typestore().fielddefs[typename]
    annotations = {name: _field_type(kind, detail) for name, (kind, detail) in fields}
    short = typename.rsplit("/", 1)[1] + "_"
    cls = pytypes.new_class(
        short,
        (IdlStruct,),
        {"typename": dds_type_name(typename)},
        lambda ns: ns["__annotations__"].update(annotations),
    )
    return dataclasses.dataclass(cls)


def _qos(qos: RosQos) -> Qos:
    reliability = (
        Policy.Reliability.Reliable(duration(milliseconds=100))
        if qos.reliability == "reliable"
        else Policy.Reliability.BestEffort
    )
    durability = (
        Policy.Durability.TransientLocal
        if qos.durability == "transient_local"
        else Policy.Durability.Volatile
    )
    return Qos(reliability, durability, Policy.History.KeepLast(qos.depth))


# The encapsulation of plain CDR, big and little endian (XCDR1; rosbags writes 00 01).
_PLAIN_CDR = (b"\x00\x00", b"\x00\x01")
_TAKE_MASK = SampleState.Any | ViewState.Any | InstanceState.Any  # as DataReader.take


class _DdsPublisher(Publisher):
    def __init__(self, writer: DataWriter) -> None:
        self._writer = writer

    def put(self, data: bytes) -> None:
        # Padded to 4 bytes, as DataWriter.write pads what it serialised.
        ret = ddspy_write(self._writer._ref, data.ljust((len(data) + 3) & ~3, b"\0"))
        if ret < 0:
            raise Ros2Error(f"DDS write failed: {DDSException(ret, 'write')}")


def _take_cdr(reader: DataReader, cls: Any, n: int) -> list[bytes]:
    """Up to ``n`` unread samples of ``reader`` as plain CDR (see the module docstring)."""
    got = ddspy_take(reader._ref, _TAKE_MASK, n)
    if isinstance(got, int):
        raise DDSException(got, "take")
    out = []
    for data, info in got:
        if not info.valid_data:
            continue  # an invalid sample (a writer's disposal) carries no data
        raw = bytes(data)
        out.append(raw if raw[:2] in _PLAIN_CDR else cls.deserialize(raw).serialize())
    return out


class DdsTransport(Transport):
    def __init__(self, options: LinkOptions) -> None:
        super().__init__(options)
        self._participant: DomainParticipant | None = None
        self._topics: dict[str, Topic] = {}
        self._entities: list[Any] = []
        self._graph: BuiltinDataReader | None = None
        self._seen: dict[str, set[str]] = {}
        self._lock = threading.Lock()
        self._readers: list[tuple[DataReader, type, Callback]] = []
        self._waitset: WaitSet | None = None
        self._wake: GuardCondition | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> None:
        try:
            self._participant = DomainParticipant(self.options.domain)
            self._graph = BuiltinDataReader(self._participant, BuiltinTopicDcpsPublication)
            self._waitset = WaitSet(self._participant)
            self._wake = GuardCondition(self._participant)
            self._waitset.attach(self._wake)
        except DDSException as exc:
            raise Ros2Error(
                f"cannot join DDS domain {self.options.domain} (check CYCLONEDDS_URI): {exc}"
            ) from None
        self._closing.clear()
        self._thread = threading.Thread(target=self._receive, name="ros2-dds-rx", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        waitset = self._waitset
        assert waitset is not None
        while not self._closing.is_set():
            try:
                waitset.wait(duration(milliseconds=200))
            except DDSException as exc:
                log.debug("DDS wait failed: %s", exc)
                return
            if self._closing.is_set():
                return
            with self._lock:
                readers = list(self._readers)
            for reader, cls, callback in readers:
                try:
                    samples = _take_cdr(reader, cls, 16)
                except DDSException as exc:
                    log.debug("DDS take failed: %s", exc)
                    continue
                for data in samples:
                    callback(data, 0.0)

    def close(self) -> None:
        participant, self._participant = self._participant, None
        if participant is None:
            return
        self._closing.set()
        if self._wake is not None:
            self._wake.set(True)
        if self._thread is not None:
            self._thread.join(2.0)
        with self._lock:
            self._readers.clear()
        self._entities.clear()
        self._topics.clear()
        self._graph = None
        self._waitset = None
        self._wake = None
        # Deleting the participant deletes its readers and writers (the graph sees them
        # leave); nothing of ours runs in Cyclone's threads, so nothing can deadlock.
        del participant

    def _topic(self, topic: str, typename: str) -> Topic:
        if self._participant is None:
            raise Ros2Error("DDS participant is closed")
        full = topic_name(topic, self.options.namespace)
        key = f"{full}:{typename}"
        if key not in self._topics:
            try:
                self._topics[key] = Topic(
                    self._participant, dds_topic_name(full), idl_class(typename)
                )
            except DDSException as exc:
                raise Ros2Error(f"DDS topic {dds_topic_name(full)}: {exc}") from None
        return self._topics[key]

    def publisher(self, topic: str, typename: str, qos: RosQos) -> Publisher:
        tp = self._topic(topic, typename)
        assert self._participant is not None  # _topic checked
        try:
            writer = DataWriter(self._participant, tp, qos=_qos(qos))
        except DDSException as exc:
            raise Ros2Error(f"DDS writer on {topic}: {exc}") from None
        self._entities.append(writer)
        return _DdsPublisher(writer)

    def subscribe(self, topic: str, typename: str, qos: RosQos, callback: Callback) -> None:
        tp = self._topic(topic, typename)
        assert self._participant is not None  # _topic checked
        try:
            reader = DataReader(self._participant, tp, qos=_qos(qos))
            condition = ReadCondition(
                reader, SampleState.NotRead | ViewState.Any | InstanceState.Any
            )
            assert self._waitset is not None
            self._waitset.attach(condition)
        except DDSException as exc:
            raise Ros2Error(f"DDS reader on {topic}: {exc}") from None
        self._entities += [reader, condition]
        with self._lock:
            self._readers.append((reader, idl_class(typename), callback))

    def publisher_types(self, topic: str) -> set[str]:
        if self._graph is not None:
            try:
                for pub in self._graph.take(64):
                    with self._lock:
                        self._seen.setdefault(pub.topic_name, set()).add(pub.type_name)
            except DDSException as exc:
                log.debug("DDS discovery read failed: %s", exc)
        name = dds_topic_name(topic_name(topic, self.options.namespace))
        with self._lock:
            return {ros_type_name(t) for t in self._seen.get(name, set())}
