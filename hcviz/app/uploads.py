"""What the app takes from the page's upload buttons: safe names, and a size limit applied while
the bytes arrive (viser has none of its own) and again on the whole upload."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from hcviz.app.viser_adapter import UploadTransfers
from hcviz.errors import HcvizError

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
    its bytes are buffered), or as soon as the bytes received pass what it announced or
    ``max_bytes`` (a client whose parts lie about their size), and tell ``on_refused(message)``.

    viser has no upload limit of its own; this listens to its transfer-start and transfer-part
    messages beside viser's own handlers (which run first), counts the bytes of each transfer
    itself, and forgets a refused transfer, so its parts are dropped and the rest are ignored
    (viser's parts: :class:`~hcviz.app.viser_adapter.UploadTransfers`, an error when they moved).
    The upload callbacks check the size again (:func:`check_upload`).
    """
    transfers = UploadTransfers(server)  # ViserInterfaceError when viser's upload parts moved
    lock = threading.Lock()
    received: dict[str, list[Any]] = {}
    """transfer uuid → [bytes allowed, bytes received, shown name, bytes announced]"""

    def drop(message: Any, size: int, text: str) -> None:
        # Close the page's "Uploading…" note: acknowledge the whole transfer (its parts are ignored).
        transfers.drop(message, size)
        on_refused(text)

    def on_start(_client_id: Any, message: Any) -> None:
        size = max(0, int(getattr(message, "size_bytes", 0)))
        name = safe_upload_name(message.filename)
        if size > max_bytes:
            drop(message, size, refusal_text(name, size, max_bytes))
            return
        with lock:
            if len(received) > 64:  # forget finished transfers (viser popped them)
                for uuid in [u for u in received if not transfers.in_flight(u)]:
                    del received[uuid]
            received[message.transfer_uuid] = [size, 0, name, size]

    def on_part(_client_id: Any, message: Any) -> None:
        with lock:
            entry = received.get(message.transfer_uuid)
            if entry is None:
                return
            entry[1] += len(message.content)
            if entry[1] <= entry[0]:
                if not transfers.in_flight(message.transfer_uuid):  # complete
                    del received[message.transfer_uuid]
                return
            del received[message.transfer_uuid]
        _allowed, got, name, announced = entry
        drop(
            message,
            announced,
            f"{name}: upload refused: {_size(got)} received, more than the {_size(announced)} it "
            f"announced (the limit is {_size(max_bytes)})",
        )

    transfers.on_start(on_start)
    transfers.on_part(on_part)


class UploadRefused(HcvizError):
    """An upload over its size limit."""


def _size(n: int) -> str:
    return f"{n} bytes" if n < 100_000 else f"{n / 1e6:.1f} MB"


def refusal_text(name: str, size: int, max_bytes: int) -> str:
    return f"{name}: upload of {size / 1e6:.1f} MB refused (the limit is {max_bytes / 1e6:.1f} MB)"


def check_upload(name: object, content: bytes, max_bytes: int) -> str:
    """The upload's safe name, or :class:`UploadRefused` when it is larger than ``max_bytes``."""
    safe = safe_upload_name(name)
    if len(content) > max_bytes:
        raise UploadRefused(refusal_text(safe, len(content), max_bytes))
    return safe
