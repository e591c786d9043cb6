"""The operator view: a small Flask app served from a background thread of the controller.

Endpoints (docs/operator.md has the full reference):

- ``GET /`` the console page (plain HTML + JS under ``static/``, no build step);
- ``GET /api/state`` mode, reason, gap, speed, action probabilities, alert, event log,
  counters (read-only: open on loopback, the token off loopback);
- ``GET /api/frame.jpg`` the newest annotated camera frame (as ``/api/state``);
- ``POST /api/start | /api/cancel | /api/acknowledge | /api/reset`` queue an
  :class:`~escort_robot.types.OperatorCommand` for the next control tick. Each needs
  the configured token (``Authorization: Bearer <token>`` or ``X-Escort-Token``),
  compared in constant time; without it the request is refused and the stack is not
  touched. With no token configured, control is disabled altogether;
- ``POST /api/auth`` answers 204 for the right token (the page's unlock check).

Why it is safe enough to leave running on a robot: it binds to ``operator.host``
(loopback unless configured, and the config loader refuses any other address without a
token); bound off loopback, every endpoint but the page and its static files needs the
token, so the camera's view of escortees and bystanders is not open to the LAN; a
token is only ever read from a header, never a cookie or the URL, so another web site
cannot make a browser send it (no CORS headers are served, so a cross-origin page cannot
read the answers either); requests naming a host this server is not (see
:func:`host_allowed`) are refused, which defeats DNS rebinding; bodies over a few kB
are refused before anything else is looked at, chunked ones too; OPTIONS is not served.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flask import Flask, Response, jsonify, request, send_from_directory
from werkzeug.exceptions import HTTPException
from werkzeug.serving import BaseWSGIServer, WSGIRequestHandler, make_server

from escort_robot.config import OperatorConfig
from escort_robot.operator.guard import body_bytes_over, host_allowed, is_loopback, own_host_names
from escort_robot.operator.snapshot import EventLog, state_json
from escort_robot.types import OperatorCommand

if TYPE_CHECKING:
    from escort_robot.runtime.control_stack import ControlStack

log = logging.getLogger("escort_robot.operator")

STATIC_DIR = Path(__file__).with_name("static")
CONTROL_ENDPOINTS: dict[str, OperatorCommand] = {c.value: c for c in OperatorCommand}
MAX_BODY_BYTES = 4096


class OperatorServerError(RuntimeError):
    """The operator view could not start (address in use, bad host...)."""


def tokens_equal(presented: str, expected: str) -> bool:
    """Constant-time comparison that leaks neither the content nor the length.

    ``hmac.compare_digest`` is constant-time only for inputs of equal length, so both
    sides are hashed to 32 bytes first.
    """
    a = hashlib.sha256(presented.encode("utf-8", "surrogateescape")).digest()
    b = hashlib.sha256(expected.encode("utf-8")).digest()
    return hmac.compare_digest(a, b)


def _listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: the system picks a free one)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET  # as werkzeug decides
    try:
        addr = socket.getaddrinfo(host, port, family, socket.SOCK_STREAM)[0][4]
    except socket.gaierror as exc:
        raise OSError(f"cannot resolve {host!r}: {exc.strerror}") from None
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(64)
    except OSError:
        sock.close()
        raise
    return sock


def _error(status: int, message: str, **headers: str) -> tuple[Response, int, dict[str, str]]:
    return jsonify(error=message, status=status), status, headers


def _presented_token() -> str | None:
    auth = request.headers.get("Authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    token = request.headers.get("X-Escort-Token", "").strip()
    return token or None


class _QuietHandler(WSGIRequestHandler):
    """Logs refusals and commands, not the page's five state polls a second."""

    server_version = "escort-robot"
    sys_version = ""

    def log_request(self, code: int | str = "-", size: int | str = "-") -> None:
        status = int(code) if str(code).isdigit() else 0
        if status >= 400 or self.command not in ("GET", "HEAD"):
            super().log_request(code, size)


class OperatorServer:
    """Serve the operator view for ``stack`` on ``cfg.host:cfg.port`` (port 0: any free).

    ``frame_source()`` returns the newest annotated JPEG (or None); typically
    :meth:`escort_robot.operator.frames.LatestFrame.jpeg`. ``on_start()`` runs on an
    accepted START before the command is queued: the runtime arms its reference capture
    there (perception enrols the escortee on the next frame). Use as a context manager,
    or ``start()`` / ``stop()``.
    """

    def __init__(
        self,
        stack: ControlStack,
        cfg: OperatorConfig,
        frame_source: Callable[[], bytes | None] | None = None,
        on_start: Callable[[], None] | None = None,
        max_body_bytes: int = MAX_BODY_BYTES,
        host_names: frozenset[str] | None = None,
    ) -> None:
        self.stack = stack
        self.cfg = cfg
        self.frame_source = frame_source
        self.on_start = on_start
        self.max_body_bytes = max_body_bytes
        # Names the page may be reached by off loopback (default: this machine's own).
        self.host_names = own_host_names() if host_names is None else host_names
        self.loopback_only = is_loopback(cfg.host)
        self.events = EventLog()
        self.app = self._build_app()
        self._server: BaseWSGIServer | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ lifecycle

    def start(self) -> OperatorServer:
        if self._server is not None:
            return self
        try:
            sock = _listen(self.cfg.host, self.cfg.port)
        except OSError as exc:
            raise OperatorServerError(
                f"operator view cannot listen on {self.cfg.host}:{self.cfg.port} "
                f"(operator.host / operator.port): {exc.strerror or exc}"
            ) from None
        # werkzeug would sys.exit() on a bind error, so it gets an already bound socket.
        with sock:
            server = make_server(
                self.cfg.host,
                self.cfg.port,
                self.app,
                threaded=True,
                request_handler=_QuietHandler,
                fd=sock.fileno(),
            )
        self._server = server
        self.events.attach(self.stack)
        self._thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.1}, name="operator-view"
        )
        self._thread.daemon = True  # never keeps a dying controller alive
        self._thread.start()
        log.info("operator view on %s (control %s)", self.url, self._control_state())
        return self

    def stop(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.shutdown()
        server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.events.detach(self.stack)

    def __enter__(self) -> OperatorServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        if self._server is None:
            raise OperatorServerError("operator view is not running: call start() first")
        return int(self._server.socket.getsockname()[1])

    @property
    def url(self) -> str:
        host = self.cfg.host
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"  # reachable from this machine whatever the interfaces are
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    def _control_state(self) -> str:
        return "enabled" if self.cfg.token else "disabled: no operator.token"

    # ------------------------------------------------------------------ app

    def _build_app(self) -> Flask:
        # The static route is added by hand, as every route here, without Flask's
        # automatic OPTIONS: nothing is meant for a cross-origin preflight (405).
        app = Flask("escort_robot.operator", static_folder=None)
        app.config["MAX_CONTENT_LENGTH"] = self.max_body_bytes
        app.json.sort_keys = False  # type: ignore[attr-defined]
        app.before_request(self._check_host)
        app.before_request(self._check_body)
        app.before_request(self._check_read_token)
        app.after_request(_security_headers)
        app.register_error_handler(HTTPException, _http_error)
        no_options = {"provide_automatic_options": False}
        app.add_url_rule(
            "/", "index", lambda: send_from_directory(STATIC_DIR, "index.html"), **no_options
        )
        app.add_url_rule(
            "/static/<path:filename>",
            "static",
            lambda filename: send_from_directory(STATIC_DIR, filename),
            **no_options,
        )
        app.add_url_rule("/api/state", "state", self._state, **no_options)
        app.add_url_rule("/api/frame.jpg", "frame", self._frame, **no_options)
        for name, command in CONTROL_ENDPOINTS.items():
            app.add_url_rule(
                f"/api/{name}",
                name,
                self._control_view(command),
                methods=["POST"],
                provide_automatic_options=False,
            )
        # Lets the page check a token before any button is pressed; changes nothing.
        app.add_url_rule(
            "/api/auth", "auth", self._auth, methods=["POST"], provide_automatic_options=False
        )
        return app

    def _check_host(self) -> Any:
        # DNS rebinding: a page from evil.example re-resolved to the robot's address
        # reaches this server, but its requests still say Host: evil.example.
        if not host_allowed(request.host, self.cfg.host, self.host_names):
            where = "loopback only" if self.loopback_only else "use the robot's address or name"
            return _error(400, f"host {request.host!r} is not served here ({where})")
        return None

    def _check_body(self) -> Any:
        """413 for a body over the limit, with or without Content-Length."""
        if body_bytes_over(self.max_body_bytes):
            log.warning(
                "refused %s %s from %s: body too large",
                request.method,
                request.path,
                request.remote_addr,
            )
            return _error(413, f"request body over {self.max_body_bytes} bytes", Connection="close")
        return None

    def _check_read_token(self) -> Any:
        """Off loopback, the state and the camera need the token as the controls do."""
        if self.loopback_only or request.endpoint in _OPEN_ENDPOINTS:
            return None
        return self._refused(f"{request.method} {request.path}")

    def _state(self) -> Any:
        doc = state_json(self.stack, self.events, controls_enabled=bool(self.cfg.token))
        doc["frame_available"] = self.frame_source is not None
        return jsonify(doc)

    def _frame(self) -> Any:
        data = self.frame_source() if self.frame_source is not None else None
        if data is None:
            return _error(503, "no camera frame yet")
        return Response(data, mimetype="image/jpeg")

    def _control_view(self, command: OperatorCommand) -> Callable[[], Any]:
        def view() -> Any:
            return self._control(command)

        view.__name__ = f"control_{command.value}"
        return view

    def _control(self, command: OperatorCommand) -> Any:
        refused = self._refused(f"operator {command.value}")
        if refused is not None:
            return refused
        if command is OperatorCommand.START and self.on_start is not None:
            try:
                self.on_start()
            except Exception as exc:  # the runtime's hook: report it, queue nothing
                log.exception("operator start: reference capture could not be armed")
                return _error(500, f"could not arm the reference capture: {exc}")
        self.stack.operator(command)
        log.info("operator %s from %s", command.value, request.remote_addr)
        # ``mode`` is the mode when the command was queued; the next tick acts on it.
        return jsonify(accepted=command.value, mode=self.stack.mode.value), 202

    def _auth(self) -> Any:
        return self._refused("operator token check") or Response(status=204)

    def _refused(self, what: str) -> Any | None:
        """The error response for a request that must not reach the stack (None: it may)."""
        refusal = self._refusal()
        if refusal is None:
            return None
        status, message = refusal
        log.warning("refused %s from %s: %s", what, request.remote_addr, message)
        headers = {"WWW-Authenticate": 'Bearer realm="escort-robot"'} if status == 401 else {}
        return _error(status, message, **headers)

    def _refusal(self) -> tuple[int, str] | None:
        """Why this request must not reach the stack (None: it may); the body was
        bounded already (:meth:`_check_body`)."""
        if not self.cfg.token:
            return 403, "control is disabled: no operator.token configured"
        presented = _presented_token()
        if presented is None:
            return 401, "operator token required (Authorization: Bearer <token>)"
        if not tokens_equal(presented, self.cfg.token):
            return 403, "wrong operator token"
        return None


# Reachable without the token from anywhere: the page and its script and style (they
# hold nothing of the robot's; the page asks for the token before it shows anything).
_OPEN_ENDPOINTS = frozenset({"index", "static"})


def _http_error(exc: HTTPException) -> Any:
    return _error(exc.code or 500, exc.description or exc.name)


def _security_headers(response: Response) -> Response:
    h = response.headers
    h["X-Content-Type-Options"] = "nosniff"
    h["X-Frame-Options"] = "DENY"
    h["Referrer-Policy"] = "no-referrer"
    h["Content-Security-Policy"] = (
        "default-src 'self'; img-src 'self' data: blob:; style-src 'self'; script-src 'self'; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
    )
    if request.path.startswith("/api/"):
        h["Cache-Control"] = "no-store"
    return response
