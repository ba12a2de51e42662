"""Every use of viser's private parts, in one place, written for the viser versions in
:data:`VISER_RANGE` (``pyproject.toml`` pins the same range; a test keeps the two equal).

hcviz's access gate (:mod:`hcviz.app.security`) and its upload limit lean on what viser does not
offer as API:

* viser builds its ``websockets`` server inside :class:`viser.ViserServer` with no hook of its own:
  :func:`start_hooked` replaces ``websockets.asyncio.server.serve`` for exactly the moment the
  server starts (under a lock), so that the gate's keyword arguments reach it, and counts the calls;
* the upload limit listens to viser's transfer messages (``viser._messages``) on its message
  handler (``ViserServer._websock_server``) and forgets a refused transfer in viser's table of
  uploads in flight (``ViserServer.gui._current_file_upload_states``, keyed by the transfer uuid)
  (:class:`UploadTransfers`).

:func:`interface_problems` lists what of all that the installed viser and websockets lack;
:func:`check_viser_interface` (run by :func:`start_hooked` before the server starts) and
:func:`check_server` (after) raise :class:`ViserInterfaceError` naming each difference, so a viser
release that moves these parts stops the app with one clear message instead of serving it without
its gate.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import io
import threading
from collections.abc import Callable
from typing import Any

from hcviz.errors import HcvizError

VISER_RANGE = ("1.1", "1.2")
"""The viser versions this module is written for: at least the first, below the second (tested
with 1.1.1)."""
WEBSOCKETS_RANGE = ("13.1", "17")
"""The websockets versions (viser 1.1's own requirement) whose ``serve`` takes the gate's hooks."""
SERVE_KEYWORDS = ("process_request", "logger", "create_connection")
"""The keyword arguments of ``websockets.asyncio.server.serve`` the gate sets."""
UPLOAD_MESSAGES: dict[str, tuple[str, ...]] = {
    "FileTransferStartUpload": ("source_component_uuid", "transfer_uuid", "filename", "size_bytes"),
    "FileTransferPart": ("source_component_uuid", "transfer_uuid", "content"),
    "FileTransferPartAck": ("source_component_uuid", "transfer_uuid", "transferred_bytes", "total_bytes"),
}
"""viser's upload messages (``viser._messages``) and the fields of each that hcviz reads or sets."""
SCENE_MESSAGES: dict[str, tuple[str, ...]] = {"SceneNodeUpdateMessage": ("name", "updates")}
"""The scene message :func:`set_props` builds itself (one update of several properties)."""
HANDLER_METHODS = ("register_handler", "queue_message")
"""What hcviz calls on ``ViserServer._websock_server``."""
_START_LOCK = threading.Lock()


class ViserInterfaceError(HcvizError):
    """The installed viser (or its websockets) is not the one :mod:`hcviz.app.viser_adapter` is
    written for: the access gate cannot be installed as designed, so the app does not start."""


def _version_tuple(text: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in text.split("."):
        digits = "".join(ch for ch in part if ch.isdigit()) if part[:1].isdigit() else ""
        if not digits:
            break
        out.append(int(digits))
    return tuple(out)


def in_range(version: str, bounds: tuple[str, str]) -> bool:
    """Whether ``version`` is at least ``bounds[0]`` and below ``bounds[1]`` (numeric parts)."""
    v = _version_tuple(version)
    return bool(v) and _version_tuple(bounds[0]) <= v < _version_tuple(bounds[1])


def _fields(cls: Any) -> set[str]:
    if dataclasses.is_dataclass(cls):
        return {f.name for f in dataclasses.fields(cls)}
    return set(getattr(cls, "__annotations__", {}))


def interface_problems(
    viser_version: str,
    messages: Any,
    ws_server: Any,
    gui_api: Any = None,
    websockets_version: str | None = None,
) -> list[str]:
    """What of the parts hcviz uses the given viser pieces lack (empty: all there).

    ``messages``: ``viser._messages``; ``ws_server``: ``websockets.asyncio.server``; ``gui_api``:
    viser's ``GuiApi`` class (its upload table must be keyed by the transfer uuid)."""
    out: list[str] = []
    if not in_range(viser_version, VISER_RANGE):
        out.append(f"viser {viser_version} is outside >={VISER_RANGE[0]},<{VISER_RANGE[1]}")
    if websockets_version is not None and not in_range(websockets_version, WEBSOCKETS_RANGE):
        out.append(
            f"websockets {websockets_version} is outside >={WEBSOCKETS_RANGE[0]},<{WEBSOCKETS_RANGE[1]}"
        )
    for name, wanted in {**UPLOAD_MESSAGES, **SCENE_MESSAGES}.items():
        cls = getattr(messages, name, None)
        if cls is None:
            out.append(f"viser._messages has no {name}")
            continue
        missing = [f for f in wanted if f not in _fields(cls)]
        if missing:
            out.append(f"viser._messages.{name} has no field {', '.join(missing)}")
    serve = getattr(ws_server, "serve", None)
    if serve is None:
        out.append("websockets.asyncio.server has no serve")
    else:
        try:
            params = set(inspect.signature(serve).parameters)
        except (TypeError, ValueError):
            params = set()
        missing = [k for k in SERVE_KEYWORDS if k not in params]
        if missing:
            out.append(f"websockets.asyncio.server.serve takes no {', '.join(missing)}")
    if getattr(ws_server, "ServerConnection", None) is None:
        out.append("websockets.asyncio.server has no ServerConnection")
    if gui_api is not None:
        start = getattr(gui_api, "_handle_file_transfer_start", None)
        try:
            source = inspect.getsource(start) if start is not None else ""
        except (OSError, TypeError):
            source = ""
        if "_current_file_upload_states[message.transfer_uuid]" not in source:
            out.append(
                "viser's GuiApi._handle_file_transfer_start no longer keys "
                "_current_file_upload_states by the transfer uuid"
            )
    return out


def _raise(problems: list[str], viser_version: str) -> None:
    if problems:
        raise ViserInterfaceError(
            f"viser {viser_version} differs from what hcviz's access gate is written for "
            f"(hcviz/app/viser_adapter.py, viser >={VISER_RANGE[0]},<{VISER_RANGE[1]}): "
            + "; ".join(problems)
            + f"; refusing to serve. Install a supported viser: pip install "
            f"'viser>={VISER_RANGE[0]},<{VISER_RANGE[1]}'"
        )


def check_viser_interface() -> None:
    """Raise :class:`ViserInterfaceError` when the installed viser or websockets lacks a part
    hcviz uses (run before every server start)."""
    import viser
    import websockets
    import websockets.asyncio.server as ws_server
    from viser import _gui_api, _messages

    version = str(getattr(viser, "__version__", "?"))
    _raise(
        interface_problems(
            version,
            _messages,
            ws_server,
            getattr(_gui_api, "GuiApi", None),
            str(getattr(websockets, "__version__", "?")),
        ),
        version,
    )


def server_problems(server: Any) -> list[str]:
    """What of the parts hcviz uses a started viser server lacks (empty: all there)."""
    out = []
    handler = getattr(server, "_websock_server", None)
    if handler is None:
        out.append("ViserServer has no _websock_server")
    else:
        out += [f"ViserServer._websock_server has no {m}" for m in HANDLER_METHODS if not hasattr(handler, m)]
    states = getattr(getattr(server, "gui", None), "_current_file_upload_states", None)
    if not isinstance(states, dict):
        out.append("ViserServer.gui has no _current_file_upload_states table")
    return out


def check_server(server: Any) -> None:
    """Raise :class:`ViserInterfaceError` when a started viser server lacks a part hcviz uses."""
    import viser

    _raise(server_problems(server), str(getattr(viser, "__version__", "?")))


def start_hooked(
    hook: Callable[[dict[str, Any]], None],
    factory: Callable[..., Any] | None = None,
    **kwargs: Any,
) -> Any:
    """Start a viser server (``factory(**kwargs)``, default :class:`viser.ViserServer`, its banner
    silenced) with ``hook(keyword arguments)`` applied to every ``websockets.asyncio.server.serve``
    call it makes while starting. Raises :class:`ViserInterfaceError` (the server stopped) when the
    installed viser differs (:func:`check_viser_interface`, :func:`check_server`) or when the server
    started without calling ``serve`` (the hook never ran)."""
    import viser
    import websockets.asyncio.server

    module: Any = websockets.asyncio.server
    check_viser_interface()
    real_serve = module.serve
    calls = {"n": 0}

    def hooked_serve(handler: Any, *args: Any, **kw: Any) -> Any:
        hook(kw)
        calls["n"] += 1
        return real_serve(handler, *args, **kw)

    with _START_LOCK, contextlib.redirect_stdout(io.StringIO()):
        # websockets.asyncio.server.serve is a class; the hook stands in for it during this start
        module.serve = hooked_serve
        try:
            server = (factory or viser.ViserServer)(**kwargs)
        finally:
            module.serve = real_serve
    problems = [] if calls["n"] else ["viser started its server without websockets.asyncio.server.serve"]
    problems += server_problems(server)
    if problems:
        server.stop()
        _raise(problems, str(getattr(viser, "__version__", "?")))
    return server


class UploadTransfers:
    """viser's upload bookkeeping of one server, as the upload limit uses it: its transfer-start
    and transfer-part messages, its table of uploads in flight, the acknowledgement that closes the
    page's "Uploading…" note."""

    def __init__(self, server: Any) -> None:
        check_server(server)
        self._handler = server._websock_server
        self._states: dict[str, Any] = server.gui._current_file_upload_states

    def on_start(self, callback: Callable[[Any, Any], None]) -> None:
        """``callback(client_id, message)`` for each transfer start, after viser's own handler."""
        from viser import _messages

        self._handler.register_handler(_messages.FileTransferStartUpload, callback)

    def on_part(self, callback: Callable[[Any, Any], None]) -> None:
        """``callback(client_id, message)`` for each transfer part, after viser's own handler."""
        from viser import _messages

        self._handler.register_handler(_messages.FileTransferPart, callback)

    def in_flight(self, transfer_uuid: str) -> bool:
        """Whether viser still collects the parts of this transfer."""
        return transfer_uuid in self._states

    def drop(self, message: Any, size: int) -> None:
        """Forget the transfer of ``message`` (its further parts are ignored) and acknowledge all of
        its ``size`` bytes to the page."""
        from viser import _messages

        self._states.pop(message.transfer_uuid, None)
        self._handler.queue_message(
            _messages.FileTransferPartAck(
                source_component_uuid=message.source_component_uuid,
                transfer_uuid=message.transfer_uuid,
                transferred_bytes=size,
                total_bytes=size,
            )
        )


@dataclasses.dataclass
class SentMessage:
    """One message the server queued for every client (:class:`MessageCounter`)."""

    kind: str
    """Its viser message class, e.g. ``MeshMessage``, ``SceneNodeUpdateMessage``."""
    nbytes: int
    """Its size on the wire: msgpack of its fields plus its binary buffers (before viser's zstd of
    the msgpack part, which the counter does not repeat)."""
    node: str
    """The scene node (or GUI component) it names; empty when it names none."""
    props: str = ""
    """For an update of a node's or component's properties: their names (comma-separated)."""
    atomic: bool = False
    """Whether it was queued inside a ``server.atomic()`` block (held back, then sent to each page
    with the rest of the block in one batch)."""


class MessageCounter:
    """Counts what a viser server broadcasts (to every client: the scene and the GUI of
    ``server.scene`` / ``server.gui``), by message type, with its bytes; a context manager.

    It wraps ``queue_message`` of the server's websocket interface (``ViserServer._websock_server``,
    the one method every broadcast goes through) for the instance only, and puts it back on
    :meth:`close`. Every client receives each broadcast message once (viser's buffer may drop one
    that a newer message of the same key replaced before it was sent, so these are upper bounds)."""

    def __init__(self, server: Any) -> None:
        check_server(server)
        self._handler = server._websock_server
        self._real = self._handler.queue_message
        self._buffer = self._handler.get_message_buffer()
        self._lock = threading.Lock()
        self.sent: list[SentMessage] = []
        self._handler.queue_message = self._queue

    def _queue(self, message: Any) -> None:
        import msgspec

        buffers: list[memoryview] = []
        body = msgspec.msgpack.encode(message.as_serializable_dict(buffers))
        name = getattr(message, "name", None) or getattr(message, "uuid", None) or ""
        updates = getattr(message, "updates", None)
        found = SentMessage(
            type(message).__name__,
            len(body) + sum(b.nbytes for b in buffers),
            str(name),
            ",".join(sorted(updates)) if isinstance(updates, dict) else "",
            getattr(self._buffer, "atomic_counter", 0) > 0,
        )
        with self._lock:
            self.sent.append(found)
        self._real(message)

    def take(self) -> list[SentMessage]:
        """The messages counted since the last call (or the start), and start again."""
        with self._lock:
            out, self.sent = self.sent, []
        return out

    def close(self) -> None:
        """Stop counting (the server's own ``queue_message`` is back)."""
        if self._handler.__dict__.get("queue_message") == self._queue:
            del self._handler.queue_message

    def __enter__(self) -> MessageCounter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def message_summary(sent: list[SentMessage]) -> dict[str, tuple[int, int]]:
    """Message type → (count, bytes) of ``sent``, the most frequent first."""
    out: dict[str, tuple[int, int]] = {}
    for m in sent:
        n, b = out.get(m.kind, (0, 0))
        out[m.kind] = (n + 1, b + m.nbytes)
    return dict(sorted(out.items(), key=lambda kv: (-kv[1][0], kv[0])))


def set_props(handle: Any, **values: Any) -> int:
    """Assign several properties of one scene node and send the ones that changed in ONE
    ``SceneNodeUpdateMessage`` (viser sends one message per assigned property); returns how many
    changed (0: nothing sent).

    Each value goes through viser's own setter (its casts, its skip of an unchanged value, its
    server-side copy that late clients replay); only the queueing is gathered: the setter's
    ``_queue_update`` is held on the instance for the assignments, then the updates leave as one
    message, which the page merges into the node's properties as it does a single one (viser's
    client applies ``updates`` as a dict; the buffer keys an update by its sorted property names,
    so the latest value of each property is the one replayed)."""
    from viser import _messages

    gathered: dict[str, Any] = {}

    def gather(name: str, value: Any) -> None:
        gathered[name] = value

    object.__setattr__(handle, "_queue_update", gather)
    try:
        for name, value in values.items():
            setattr(handle, name, value)
    finally:
        del handle.__dict__["_queue_update"]
    if gathered:
        impl = handle._impl
        impl.api._queue_scene_message(_messages.SceneNodeUpdateMessage(impl.name, gathered))
    return len(gathered)
