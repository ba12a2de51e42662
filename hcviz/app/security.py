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
* bound to loopback, the ``Host`` header must name loopback too (no DNS rebinding).

The gate is a ``process_request`` hook of the ``websockets`` server that viser runs; viser builds
that server inside :class:`viser.ViserServer` with no hook of its own, so :func:`start_viser`
wraps ``websockets.asyncio.server.serve`` for exactly the moment the server starts (under a lock)
and checks afterwards that the gate is the one installed (:attr:`GatedServer.gated`).
"""

from __future__ import annotations

import contextlib
import hmac
import http
import http.cookies
import io
import ipaddress
import secrets
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

from hcviz.errors import HcvizError

TOKEN_PARAM = "token"
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
_PATCH_LOCK = threading.Lock()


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
        """Decide one request: ``(status, text, extra headers)``; status 0 means "let it through"."""
        host = headers.get("Host", "") or ""
        if self.loopback_only and not is_loopback(_hostname(host)):
            return 403, "hcviz: this app only answers to its loopback address", {}
        parts = urlsplit(path)
        query = parse_qsl(parts.query, keep_blank_values=True)
        from_query = next((v for k, v in query if k == TOKEN_PARAM), None)
        from_cookie = _cookie(headers.get("Cookie", ""), self.cookie_name)
        authorised = self.token_ok(from_query) or self.token_ok(from_cookie)
        if (headers.get("Upgrade") or "").lower() == "websocket":
            origin = headers.get("Origin")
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
            rest = urlencode([(k, v) for k, v in query if k != TOKEN_PARAM])
            location = (parts.path or "/") + (f"?{rest}" if rest else "")
            cookie = f"{self.cookie_name}={self.token}; HttpOnly; SameSite=Strict; Path=/"
            return (
                303,
                "see the app",
                {"Location": location, "Set-Cookie": cookie, "Cache-Control": "no-store"},
            )
        return 0, "", {}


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
    """A ``process_request`` hook that applies ``policy`` and then hands over to ``inner``."""
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    def gate(connection: Any, request: Any) -> Any:
        status, text, extra = policy.check(request.path, request.headers)
        if status:
            body = (text + "\n").encode()
            headers = Headers(
                {"Content-Type": "text/plain; charset=utf-8", "Content-Length": str(len(body)), **extra}
            )
            return Response(status, http.HTTPStatus(status).phrase, headers, body)
        return None if inner is None else inner(connection, request)

    gate.hcviz_policy = policy  # type: ignore[attr-defined]
    return gate


def check_port_free(host: str, port: int) -> None:
    """Raise a one-line error when ``host:port`` is taken (viser would silently move to the next port)."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise HcvizError(
                f"port {port} on {host} is busy ({exc.strerror}); choose another with --port, "
                "or --port 0 for any free port"
            ) from exc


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

    ``port=0`` takes any free port; any other busy port is an error (never the next one).
    """
    import viser
    import websockets.asyncio.server as ws_server

    check_port_free(host, port)
    token = token or new_token()
    holder: dict[str, AccessPolicy] = {}
    installed = {"n": 0}
    real_serve = ws_server.serve

    def gated_serve(handler: Any, *args: Any, **kw: Any) -> Any:
        # The port is known only once bound (port 0); the policy reads it lazily below.
        kw["process_request"] = make_gate(_LazyPolicy(holder), kw.get("process_request"))
        installed["n"] += 1
        return real_serve(handler, *args, **kw)

    with _PATCH_LOCK, contextlib.redirect_stdout(io.StringIO()):
        # (viser's banner prints the URL without the token, which would only get a 403.)
        # websockets.asyncio.server.serve is a class; the gate stands in for it during this start
        ws_server.serve = gated_serve  # type: ignore[misc, assignment]
        try:
            server = viser.ViserServer(host=host, port=port, label=label, verbose=False, **kwargs)
        finally:
            ws_server.serve = real_serve  # type: ignore[misc]
    bound = int(server.get_port())
    holder["policy"] = AccessPolicy(token=token, port=bound, loopback_only=is_loopback(host))
    if installed["n"] == 0:
        server.stop()
        raise HcvizError(
            "viser started its server without hcviz's access gate; refusing to serve "
            "(this viser version is not supported)"
        )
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


# ------------------------------------------------------------------------------------------------
# Uploads

MAX_UPLOAD_NAME = 100


def safe_upload_name(name: object) -> str:
    """The last path component of an uploaded file's name, printable, at most 100 characters."""
    text = str(name or "")
    base = text.replace("\\", "/").rsplit("/", 1)[-1]
    base = "".join(ch for ch in base if ch.isprintable() and ch not in '<>:"|?*').strip().lstrip(".")
    if len(base) > MAX_UPLOAD_NAME:
        stem, dot, ext = base.rpartition(".")
        ext = ext[:10] if dot else ""
        base = (stem if dot else base)[: MAX_UPLOAD_NAME - len(ext) - 2] + "…" + (f".{ext}" if ext else "")
    return base or "upload"


def limit_uploads(server: Any, max_bytes: int, on_refused: Callable[[str], None]) -> None:
    """Drop an upload larger than ``max_bytes`` as soon as the browser announces it (before any of
    its bytes are buffered), and tell ``on_refused(message)``.

    viser has no upload limit of its own; this listens to its transfer-start message beside viser's
    own handler and forgets the transfer, so the parts that follow are ignored. The upload
    callbacks check the size again (:func:`check_upload`), which holds even if viser changes.
    """
    from viser import _messages

    interface = getattr(server, "_websock_server", None)
    states = getattr(getattr(server, "gui", None), "_current_file_upload_states", None)
    if interface is None or states is None:
        return

    def on_start(_client_id: Any, message: Any) -> None:
        size = int(getattr(message, "size_bytes", 0))
        if size > max_bytes:
            states.pop(message.transfer_uuid, None)
            # Close the page's "Uploading…" note: acknowledge the whole transfer (its parts are ignored).
            interface.queue_message(
                _messages.FileTransferPartAck(
                    source_component_uuid=message.source_component_uuid,
                    transfer_uuid=message.transfer_uuid,
                    transferred_bytes=size,
                    total_bytes=size,
                )
            )
            on_refused(refusal_text(safe_upload_name(message.filename), int(message.size_bytes), max_bytes))

    interface.register_handler(_messages.FileTransferStartUpload, on_start)


class UploadRefused(HcvizError):
    """An upload over its size limit."""


def refusal_text(name: str, size: int, max_bytes: int) -> str:
    return f"{name}: upload of {size / 1e6:.1f} MB refused (the limit is {max_bytes / 1e6:.1f} MB)"


def check_upload(name: object, content: bytes, max_bytes: int) -> str:
    """The upload's safe name, or :class:`UploadRefused` when it is larger than ``max_bytes``."""
    safe = safe_upload_name(name)
    if len(content) > max_bytes:
        raise UploadRefused(refusal_text(safe, len(content), max_bytes))
    return safe
