"""The middleware under the ROS 2 drivers: publish and subscribe CDR bytes by ROS name.

Two implementations speak the same ROS 2 (Jazzy) graph: :mod:`.zenoh_transport`
(rmw_zenoh's keys and liveliness tokens) and :mod:`.dds_transport` (Cyclone DDS,
ROS's ``rt/`` topics). Drivers see only this interface, so a fault reads the same
whichever carries it. :class:`LinkOptions` is what a ``ros2://`` spec says about the
link (transport, domain, endpoints, node name), parsed once for base, camera and graph.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from ..errors import HardwareError
from ..spec import Spec, duration_option_names
from .names import Qos

TransportKind = Literal["zenoh", "dds"]
Callback = Callable[[bytes, float], None]  # (CDR bytes, source stamp ns or 0) -> None

LINK_OPTIONS = (
    "transport",
    "domain",
    "connect",
    "listen",
    "mode",
    "namespace",
    "node",
    *duration_option_names("connect_timeout"),
)


class Ros2Error(HardwareError):
    """The ROS 2 link cannot be opened or used (no router, a bad endpoint, no library)."""


@dataclass(frozen=True)
class LinkOptions:
    transport: TransportKind = "zenoh"
    domain: int = 0  # ROS_DOMAIN_ID
    # zenoh: where the router (rmw_zenohd) or a peer listens; rmw_zenoh's default
    connect: tuple[str, ...] = ("tcp/localhost:7447",)
    listen: tuple[str, ...] = ()  # zenoh: endpoints this process listens on
    mode: Literal["peer", "client"] = "peer"
    namespace: str = ""
    node: str = "escort_robot"
    connect_timeout_s: float = 2.0  # how long connect() waits for the router / first data

    @classmethod
    def from_spec(cls, spec: Spec, node: str) -> LinkOptions:
        def endpoints(name: str, default: tuple[str, ...]) -> tuple[str, ...]:
            text = spec.get_str(name)
            if text is None:
                return default
            items = tuple(e.strip() for e in text.split(",") if e.strip())
            for e in items:
                proto, sep, rest = e.partition("/")
                if (
                    not sep
                    or not rest
                    or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream")
                ):
                    raise spec.error(name, text, "zenoh endpoints such as tcp/127.0.0.1:7447")
            return items

        transport = spec.get_str("transport", "zenoh", choices=("zenoh", "dds"))
        mode = spec.get_str("mode", "peer", choices=("peer", "client"))
        name = spec.get_str("node", node)
        if not name.replace("_", "a").isalnum() or name[0].isdigit():
            raise spec.error("node", name, "a ROS node name: letters, digits and '_'")
        return cls(
            transport=transport,  # type: ignore[arg-type]
            domain=spec.get_int("domain", 0, min=0, max=232),
            connect=endpoints("connect", cls.connect),
            listen=endpoints("listen", ()),
            mode=mode,  # type: ignore[arg-type]
            namespace=spec.get_str("namespace", ""),
            node=name,
            connect_timeout_s=spec.get_duration_s(
                "connect_timeout", cls.connect_timeout_s, min_s=0.05, max_s=60.0
            ),
        )

    @property
    def where(self) -> str:
        if self.transport == "dds":
            return f"DDS domain {self.domain}"
        return f"zenoh {self.mode} via {', '.join(self.connect) or 'no endpoint'}"


class Publisher(ABC):
    @abstractmethod
    def put(self, data: bytes) -> None:
        """Send one sample; raises Ros2Error when the link is gone."""


class Transport(ABC):
    """One ROS 2 node's worth of publishers and subscriptions."""

    def __init__(self, options: LinkOptions) -> None:
        self.options = options

    @abstractmethod
    def open(self) -> None:
        """Join the graph; raise Ros2Error naming what is missing."""

    @abstractmethod
    def close(self) -> None:
        """Leave the graph (tokens withdrawn). Never raises."""

    @abstractmethod
    def publisher(self, topic: str, typename: str, qos: Qos) -> Publisher: ...

    @abstractmethod
    def subscribe(self, topic: str, typename: str, qos: Qos, callback: Callback) -> None: ...

    @abstractmethod
    def publisher_types(self, topic: str) -> set[str]:
        """The message types others publish ``topic`` with (what discovery has seen)."""
