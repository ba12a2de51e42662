"""Who may reach the app: a per-run access token and a same-origin rule, checked before viser sees
a request.

viser serves its page and its websocket on one port and accepts any websocket, from any page the
user's browser has open (browsers let every site open ``ws://127.0.0.1:8080``). hcviz puts a gate
in front of both, as Jupyter does:

* every run draws a random token (``secrets.token_urlsafe``), printed with the URL
  (``http://HOST:PORT/?token=…``); the first page load with the token sets an ``HttpOnly``,
  ``SameSite=Strict`` cookie scoped to the port and redirects to the bare URL, so the token leaves
  the address bar;
* an HTTP request without the token (query or cookie) gets ``403`` and a one-line explanation;
* a websocket handshake needs the token too, and its ``Origin`` header, when present, must be the
  page's own origin (``http://<Host header>``): a page on another origin — another local port
  included, where the browser would send the cookie — is refused with ``403``;
* bound to loopback, the ``Host`` header must name loopback too (no DNS rebinding);
* what the app does not serve gets a plain answer and at most one short terminal line a second
  (:class:`RefusalLog`), never a ``websockets`` traceback: any method but GET ``405``, a request
  line that does not parse or a doubled ``Host``/``Origin`` ``400``
  (:func:`_gated_connection_class`, :class:`_QuietHandshakes`); the token's redirect goes to the
  app's root only.

The gate is a ``process_request`` hook of the ``websockets`` server that viser runs; viser builds
that server inside :class:`viser.ViserServer` with no hook of its own, so :func:`start_viser`
has :func:`hcviz.app.viser_adapter.start_hooked` add it while the server starts, which refuses to
start (:class:`~hcviz.app.viser_adapter.ViserInterfaceError`) when the installed viser is not the
one it is written for or the hook did not run. Every use of viser's private parts is in that
adapter.
"""

from __future__ import annotations

import errno
import hmac
import http
import http.cookies
import ipaddress
import logging
import secrets
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

from hcviz.app.uploads import UploadRefused, check_upload, limit_uploads  # noqa: F401  (see below)
from hcviz.app.viser_adapter import start_hooked
from hcviz.errors import HcvizError

# The upload names and limit live in hcviz.app.uploads; the import above keeps panels.py's old
# import working until its owner commits the new one (then remove it).
TOKEN_PARAM = "token"
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def new_token() -> str:
    """A fresh random access token (32 URL-safe characters)."""
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class AccessPolicy:
    """The rules of the gate for one running app."""

    token: str
    port: int
    loopback_only: bool = True
    """Bound to loopback: the Host header must name loopback as well."""

    @property
    def cookie_name(self) -> str:
        # Cookies are not isolated by port: one name per port keeps two apps apart.
        return f"hcviz_token_{self.port}"

    def token_ok(self, candidate: str | None) -> bool:
        return bool(candidate) and hmac.compare_digest(str(candidate).encode(), self.token.encode())

    def check(self, path: str, headers: Any) -> tuple[int, str, dict[str, str]]:
        """Decide one request: ``(status, text, extra headers)``; status 0 means "let it through".

        A header the gate reads that comes twice (two ``Origin`` or ``Host`` headers), or a path
        that does not parse, is ``400``."""
        try:
            host = _header(headers, "Host") or ""
            origin = _header(headers, "Origin")
            upgrade = _header(headers, "Upgrade") or ""
            cookies = _header(headers, "Cookie") or ""
            parts = urlsplit(path)
            query = parse_qsl(parts.query, keep_blank_values=True)
        except _Malformed as e:
            return 400, f"hcviz: malformed request ({e})", {}
        except ValueError:
            return 400, "hcviz: malformed request (its path does not parse)", {}
        if self.loopback_only and not is_loopback(_hostname(host)):
            return 403, "hcviz: this app only answers to its loopback address", {}
        from_query = next((v for k, v in query if k == TOKEN_PARAM), None)
        from_cookie = _cookie(cookies, self.cookie_name)
        authorised = self.token_ok(from_query) or self.token_ok(from_cookie)
        if upgrade.lower() == "websocket":
            if origin is not None and not _same_origin(origin, host):
                return 403, f"hcviz: websocket from another origin ({origin[:80]}) refused", {}
            if not authorised:
                return 403, "hcviz: websocket without the access token refused", {}
            return 0, "", {}
        if not authorised:
            return (
                403,
                (
                    "hcviz: this page needs the access token; open the URL that hcviz printed "
                    "in its terminal (http://HOST:PORT/?token=...)"
                ),
                {},
            )
        if from_query is not None:
            # Keep the token out of the address bar and the history: cookie, then the bare URL.
            # Always the app's own root: a path such as "/\evil.example/" is read by browsers as
            # another site ("//evil.example/"), so the request's path is never echoed back.
            rest = urlencode([(k, v) for k, v in query if k != TOKEN_PARAM])
            location = "/" + (f"?{rest}" if rest else "")
            cookie = f"{self.cookie_name}={self.token}; HttpOnly; SameSite=Strict; Path=/"
            return (
                303,
                "see the app",
                {"Location": location, "Set-Cookie": cookie, "Cache-Control": "no-store"},
            )
        return 0, "", {}


class _Malformed(ValueError):
    """A request the gate cannot read unambiguously."""


def _header(headers: Any, name: str) -> str | None:
    """The one value of header ``name`` (None when absent); :class:`_Malformed` when it comes twice
    (``websockets`` headers keep every copy; a plain mapping, in tests, has one)."""
    get_all = getattr(headers, "get_all", None)
    if get_all is None:
        value = headers.get(name)
        return None if value is None else str(value)
    values = get_all(name)
    if len(values) > 1:
        raise _Malformed(f"{len(values)} {name} headers")
    return values[0] if values else None


def _hostname(host_header: str) -> str:
    host = host_header.strip()
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _same_origin(origin: str, host_header: str) -> bool:
    try:
        o = urlsplit(origin)
    except ValueError:
        return False
    return (
        o.scheme in ("http", "https") and o.netloc.lower() == host_header.strip().lower() and bool(o.netloc)
    )


def _cookie(header: str, name: str) -> str | None:
    jar = http.cookies.SimpleCookie()
    try:
        jar.load(header)
    except http.cookies.CookieError:
        return None
    morsel = jar.get(name)
    return None if morsel is None else morsel.value


def make_gate(policy: AccessPolicy | _LazyPolicy, inner: Callable[..., Any] | None) -> Callable[..., Any]:
    """A ``process_request`` hook that applies ``policy`` and then hands over to ``inner``; a
    ``400``/``403`` is one short line in the terminal (:data:`REFUSALS`)."""

    def gate(connection: Any, request: Any) -> Any:
        try:
            status, text, extra = policy.check(request.path, request.headers)
        except Exception as e:  # noqa: BLE001 - never a traceback for what a page sent
            status, text, extra = 400, f"hcviz: malformed request ({type(e).__name__})", {}
        if status:
            if status in (400, 403):
                REFUSALS.say(
                    f"refused GET {_shown(request.path)} from {_peer(connection)}: "
                    f"{status} {text.removeprefix('hcviz: ')}"
                )
            return plain_response(status, text, extra)
        return None if inner is None else inner(connection, request)

    gate.hcviz_policy = policy  # type: ignore[attr-defined]
    return gate


def plain_response(status: int, text: str, extra: dict[str, str] | None = None) -> Any:
    """A ``text/plain`` HTTP response of ``websockets`` (``Connection: close``)."""
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    body = (text + "\n").encode()
    headers = Headers(
        {
            "Content-Type": "text/plain; charset=utf-8",
            "Content-Length": str(len(body)),
            "Connection": "close",
            **(extra or {}),
        }
    )
    return Response(status, http.HTTPStatus(status).phrase, headers, body)


# ------------------------------------------------------------------------------------------------
# What the terminal says about refused requests


class RefusalLog:
    """Says refused requests on stderr, one short line each, at most one every ``interval_s``
    seconds (the others are counted into the next line): a page cannot fill the terminal."""

    def __init__(self, interval_s: float = 1.0) -> None:
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._last = -float("inf")
        self._held = 0

    def say(self, line: str) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._last < self.interval_s:
                self._held += 1
                return
            held, self._held, self._last = self._held, 0, now
        more = f" ({held} more refused since the last line)" if held else ""
        print(f"hcviz: {line}{more}", file=sys.stderr, flush=True)


REFUSALS = RefusalLog()


def _shown(text: object, limit: int = 60) -> str:
    """``text`` printable and at most ``limit`` characters (what a request sent, in a log line)."""
    s = "".join(ch if ch.isprintable() else "?" for ch in str(text))
    return s if len(s) <= limit else s[: limit - 1] + "…"


def _peer(connection: Any) -> str:
    try:
        host, port = connection.remote_address[:2]
    except (AttributeError, TypeError, ValueError):
        return "?"
    return f"{host}:{port}"


_MAX_REQUEST_LINE = 8192


def _request_line_answer(line: bytes) -> tuple[int, str, dict[str, str]] | None:
    """The answer to an HTTP request line the app does not serve (``405`` for any method but
    GET, ``400`` for one that does not parse), else None."""
    parts = line.rstrip(b"\r\n").split(b" ")
    if len(parts) != 3 or not parts[0].isalpha() or not parts[2].startswith(b"HTTP/"):
        return 400, "hcviz: malformed request (not an HTTP request line)", {}
    if parts[0] != b"GET":
        return 405, f"hcviz: method {_shown(parts[0].decode('latin-1'), 12)} not allowed", {"Allow": "GET"}
    return None


def _gated_connection_class() -> type:
    """A ``websockets`` server connection that answers a request line websockets does not take
    (POST, PUT, CONNECT…, garbage) with 405/400 and one short line, instead of a silent close
    and a traceback; it reads nothing but that line before handing over to websockets."""
    from websockets.asyncio.server import ServerConnection

    class GatedConnection(ServerConnection):
        _head: bytes | None = b""

        def data_received(self, data: bytes) -> None:
            if self._head is None:  # the request line was fine: websockets reads the rest
                super().data_received(data)
                return
            self._head += data
            end = self._head.find(b"\n")
            if end < 0 and len(self._head) < _MAX_REQUEST_LINE:
                return  # the rest of the request line is on its way
            head, self._head = self._head, None
            line = head[: end + 1] if end >= 0 else head
            answer = _request_line_answer(line) if end >= 0 else (400, "hcviz: request line too long", {})
            if answer is None:
                super().data_received(head)
                return
            status, text, extra = answer
            peer = self.transport.get_extra_info("peername") or ("?", "?")
            REFUSALS.say(
                f"refused {_shown(line.strip().decode('latin-1'))} from {peer[0]}:{peer[1]}: {status}"
            )
            self.transport.write(plain_response(status, text, extra).serialize())
            self.transport.close()

    return GatedConnection


class _QuietHandshakes(logging.Filter):
    """``websockets`` logs each failed opening handshake with its traceback; here it is one short
    line (:data:`REFUSALS`), or nothing for a connection closed before it sent a request (a
    browser's unused pre-connection, a client that gave up)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg != "opening handshake failed":
            return True
        exc = record.exc_info[1] if record.exc_info else None
        chain: list[BaseException] = []
        while exc is not None and len(chain) < 8:
            chain.append(exc)
            exc = exc.__cause__ or exc.__context__
        if any(isinstance(e, EOFError) for e in chain) or not chain:
            return False
        root = chain[-1]
        REFUSALS.say(
            f"refused a malformed request from {_peer(getattr(record, 'websocket', None))}: "
            f"{_shown(f'{type(root).__name__}: {root}', 100)}"
        )
        return False


GATE_LOG = logging.getLogger("hcviz.app.websockets")
"""The logger of the gated ``websockets`` server (failed handshakes made one line)."""
GATE_LOG.addFilter(_QuietHandshakes())


def check_port_free(host: str, port: int) -> None:
    """Raise a one-line error when ``host:port`` cannot be bound: taken (viser would silently move
    to the next port), or ``host`` is not an address of this machine (viser would wait forever).
    ``port`` 0 checks the host only."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise HcvizError(
            f"--host {host!r} (port {port}): not a host name or address this machine can bind ({why})"
        ) from None
    family, _type, _proto, _name, address = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise HcvizError(
                    f"port {port} on {host} is busy ({exc.strerror}); choose another with --port, "
                    "or --port 0 for any free port"
                ) from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise HcvizError(
                    f"--host {host} (port {port}): not an address of this machine ({exc.strerror}); "
                    "use 127.0.0.1, or 0.0.0.0 for every interface"
                ) from None
            raise HcvizError(f"cannot bind {host} port {port} ({exc.strerror or exc})") from None


@dataclass
class GatedServer:
    """A viser server behind the gate, with the URL (token included) a user opens."""

    server: Any
    policy: AccessPolicy
    gated: bool

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        shown = f"[{shown}]" if ":" in shown else shown
        return f"http://{shown}:{self.server.get_port()}/?{TOKEN_PARAM}={self.policy.token}"


def start_viser(
    host: str = "127.0.0.1", port: int = 0, *, token: str | None = None, label: str = "hcviz", **kwargs: Any
) -> GatedServer:
    """Start a :class:`viser.ViserServer` on ``host:port`` behind the token/origin gate.

    ``port=0`` takes any free port; any other busy port is an error (never the next one), and so
    is a ``host`` this machine cannot bind (checked with a plain socket first: viser would wait
    for ever). A viser whose internals differ from what the gate is written for is an error too
    (:class:`~hcviz.app.viser_adapter.ViserInterfaceError`): the app never serves without its gate.
    """
    check_port_free(host, port)
    token = token or new_token()
    holder: dict[str, AccessPolicy] = {}

    def gate(kw: dict[str, Any]) -> None:
        # The port is known only once bound (port 0); the policy reads it lazily below.
        kw["process_request"] = make_gate(_LazyPolicy(holder), kw.get("process_request"))
        kw.setdefault("logger", GATE_LOG)  # failed handshakes: one line, no traceback
        kw.setdefault("create_connection", _gated_connection_class())  # POST, CONNECT…: 405

    # (viser's banner, silenced there, prints the URL without the token, which would only get a 403.)
    server = start_hooked(gate, host=host, port=port, label=label, verbose=False, **kwargs)
    bound = int(server.get_port())
    holder["policy"] = AccessPolicy(token=token, port=bound, loopback_only=is_loopback(host))
    if port != 0 and bound != port:
        server.stop()
        raise HcvizError(
            f"port {port} on {host} is busy; choose another with --port, or --port 0 for any free port"
        )
    return GatedServer(server=server, policy=holder["policy"], gated=True)


class _LazyPolicy:
    """Stands for the policy until the bound port is known; refuses everything until then."""

    def __init__(self, holder: dict[str, AccessPolicy]) -> None:
        self._holder = holder

    def check(self, path: str, headers: Any) -> tuple[int, str, dict[str, str]]:
        policy = self._holder.get("policy")
        if policy is None:
            return 503, "hcviz: starting", {}
        return policy.check(path, headers)
