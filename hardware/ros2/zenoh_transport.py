"""ROS 2 over zenoh as rmw_zenoh (Jazzy) speaks it: keys, liveliness tokens, attachments.

One zenoh session per transport: peer mode (rmw_zenoh's default) connecting to the
router ``rmw_zenohd`` at ``tcp/localhost:7447`` unless the spec says otherwise, or
client mode. Multicast scouting is off, as in rmw_zenoh's own session config: peers
are found through the endpoints given and the router's gossip. The node, each
publisher and each subscription declare a liveliness token (``@ros2_lv/...``), which
is what ``ros2 node list`` / ``ros2 topic list`` read on an rmw_zenoh machine; the
transport itself subscribes to the domain's tokens to see who publishes what.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import zenoh

from . import messages
from .names import (
    COMMAND_QOS,
    Entity,
    Qos,
    encode_attachment,
    gid_of,
    liveliness_key,
    parse_liveliness_key,
    topic_name,
    zenoh_topic_key,
)
from .transport import Callback, LinkOptions, Publisher, Ros2Error, Transport

log = logging.getLogger(__name__)


def session_config(options: LinkOptions) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(options.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class _ZenohPublisher(Publisher):
    def __init__(self, transport: ZenohTransport, key: str, gid: bytes, qos: Qos) -> None:
        self._transport = transport
        self._gid = gid
        self._seq = 0
        self._lock = threading.Lock()
        session = transport.session
        if session is None:
            raise Ros2Error("zenoh session is closed")
        express = qos is COMMAND_QOS or qos.depth == 1
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP
            if qos.reliability == "best_effort"
            else zenoh.CongestionControl.BLOCK,
            express=express,
        )

    def put(self, data: bytes) -> None:
        with self._lock:
            self._seq += 1
            attachment = encode_attachment(self._seq, time.time_ns(), self._gid)
        try:
            self._pub.put(data, attachment=attachment)
        except zenoh.ZError as exc:
            raise Ros2Error(f"zenoh put failed: {exc}") from None


class ZenohTransport(Transport):
    def __init__(self, options: LinkOptions) -> None:
        super().__init__(options)
        self.session: zenoh.Session | None = None
        self._tokens: list[object] = []
        self._subs: list[object] = []
        self._next_id = 1
        self._graph: dict[str, Entity] = {}  # liveliness key -> entity (others')
        self._graph_lock = threading.Lock()
        self._zid = ""

    # ---------------------------------------------------------------- lifecycle

    def open(self) -> None:
        opts = self.options
        try:
            self.session = zenoh.open(session_config(opts))
        except zenoh.ZError as exc:
            raise Ros2Error(f"cannot open a zenoh session ({opts.where}): {exc}") from None
        self._zid = str(self.session.info.zid())
        if opts.connect and not self._wait_for_link(opts.connect_timeout_s):
            self.close()
            raise Ros2Error(
                f"no zenoh router or peer at {', '.join(opts.connect)} within "
                f"{opts.connect_timeout_s:g} s (is rmw_zenohd running? set connect=)"
            )
        node = Entity(opts.domain, self._zid, 0, 0, "NN", opts.namespace, opts.node)
        self._token(liveliness_key(node))
        self._subs.append(
            self.session.liveliness().declare_subscriber(
                f"@ros2_lv/{opts.domain}/**", self._on_token, history=True
            )
        )

    def _wait_for_link(self, timeout_s: float) -> bool:
        assert self.session is not None
        end = time.monotonic() + timeout_s
        while True:
            info = self.session.info
            if list(info.routers_zid()) or list(info.peers_zid()):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)

    def close(self) -> None:
        session, self.session = self.session, None
        if session is None:
            return
        for item in [*self._subs, *self._tokens]:
            try:
                item.undeclare()  # type: ignore[attr-defined]
            except Exception as exc:  # best effort at exit
                log.debug("zenoh undeclare failed: %s", exc)
        self._subs.clear()
        self._tokens.clear()
        try:
            session.close()
        except Exception as exc:
            log.debug("zenoh close failed: %s", exc)

    # ------------------------------------------------------------------ entities

    def _token(self, key: str) -> None:
        assert self.session is not None
        self._tokens.append(self.session.liveliness().declare_token(key))

    def _entity(self, kind: str, topic: str, typename: str, qos: Qos) -> tuple[str, str]:
        opts = self.options
        full = topic_name(topic, opts.namespace)
        entity = Entity(
            opts.domain,
            self._zid,
            0,
            self._next_id,
            kind,
            opts.namespace,
            opts.node,
            full,
            typename,
            messages.type_hash(typename),
            qos,
        )
        self._next_id += 1
        token = liveliness_key(entity)
        self._token(token)
        return zenoh_topic_key(opts.domain, full, typename, messages.type_hash(typename)), token

    def publisher(self, topic: str, typename: str, qos: Qos) -> Publisher:
        if self.session is None:
            raise Ros2Error("zenoh session is closed")
        key, token = self._entity("MP", topic, typename, qos)
        return _ZenohPublisher(self, key, gid_of(token), qos)

    def subscribe(self, topic: str, typename: str, qos: Qos, callback: Callback) -> None:
        if self.session is None:
            raise Ros2Error("zenoh session is closed")
        key, _ = self._entity("MS", topic, typename, qos)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            callback(sample.payload.to_bytes(), 0.0)

        self._subs.append(self.session.declare_subscriber(key, on_sample))

    # --------------------------------------------------------------------- graph

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        entity = parse_liveliness_key(key)
        if entity is None or entity.zid == self._zid:
            return
        with self._graph_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._graph[key] = entity
            else:
                self._graph.pop(key, None)

    def publisher_types(self, topic: str) -> set[str]:
        full = topic_name(topic, self.options.namespace)
        with self._graph_lock:
            return {
                e.typename
                for e in self._graph.values()
                if e.kind == "MP" and e.topic == full and e.typename
            }
