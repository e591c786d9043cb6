"""Checks every request passes before a view runs: its Host, and its body's size.

DNS rebinding: a page of evil.example whose name is re-resolved to the robot's
address reaches the operator view from the visitor's browser, but its requests still
name evil.example in ``Host``. Bodies: the commands take none, so anything over a few
kB is refused before it is read whole, also when it comes chunked (no Content-Length).
"""

from __future__ import annotations

import ipaddress
import socket

from flask import request
from werkzeug.exceptions import BadRequest

_LOOPBACK_NAMES = frozenset({"localhost", "localhost.", "ip6-localhost"})


def is_loopback(host: str) -> bool:
    """True for localhost names and loopback addresses (127.0.0.0/8, ::1)."""
    host = host.strip("[]").lower()
    if host in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def own_host_names() -> frozenset[str]:
    """This machine's names, as a browser on the LAN may call it (``robot``, ``robot.local``,
    the FQDN), lower case."""
    names = {socket.gethostname(), socket.getfqdn()}
    names |= {f"{n.split('.')[0]}.local" for n in list(names) if n}
    return frozenset(n.lower().rstrip(".") for n in names if n)


def host_allowed(host_header: str, bound_host: str, extra_names: frozenset[str]) -> bool:
    """May a request naming ``host_header`` be served by a server bound to ``bound_host``?

    DNS rebinding needs a *name* of the attacker's that resolves to the robot, so:
    bound to loopback, only loopback names and addresses; bound elsewhere, also any IP
    address literal (a browser sends the address it connected to), the bound name, and
    this machine's own names (``extra_names``).
    """
    name = _host_name(host_header).strip("[]").lower().rstrip(".")
    if is_loopback(name):
        return True
    if is_loopback(bound_host):
        return False
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        pass
    return name in extra_names or name == bound_host.lower().rstrip(".")


def _host_name(host_header: str) -> str:
    """``example:8765`` -> ``example``; ``[::1]:8765`` -> ``::1``."""
    if host_header.startswith("["):
        return host_header[1:].split("]", 1)[0]
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


def body_bytes_over(limit: int) -> bool:
    """True when the request's body is over ``limit`` bytes.

    With a Content-Length that is the header; a chunked body has none, so up to
    ``limit + 1`` bytes are read (the views need no body). A chunked body the server did
    not de-chunk cannot be bounded and counts as over; a malformed one is a 400.
    """
    length = request.content_length
    if length is not None:
        return length > limit
    if "chunked" not in request.headers.get("Transfer-Encoding", "").lower():
        return False
    if not request.environ.get("wsgi.input_terminated"):
        return True
    stream = request.environ["wsgi.input"]
    data = b""
    try:
        while len(data) <= limit:
            part = stream.read(limit + 1 - len(data))
            if not part:
                break
            data += part
    except (OSError, ValueError):  # werkzeug's de-chunker: "Invalid chunk header"
        raise BadRequest("malformed chunked request body") from None
    return len(data) > limit
