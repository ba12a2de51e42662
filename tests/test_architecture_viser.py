"""viser's private parts behind one adapter (hcviz/app/viser_adapter.py): the installed viser is
the one it is written for, a real server starts behind the gate, and an interface that differs —
stand-ins lacking a part, another version — stops the start with one clear error, never a server
without its gate."""

from __future__ import annotations

import dataclasses
import tomllib
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import viser
import websockets.asyncio.server as ws_server
from viser import _gui_api, _messages

from hcviz.app.security import start_viser
from hcviz.app.uploads import limit_uploads
from hcviz.app.viser_adapter import (
    VISER_RANGE,
    ViserInterfaceError,
    check_server,
    check_viser_interface,
    in_range,
    interface_problems,
    server_problems,
    start_hooked,
)

ROOT = Path(__file__).resolve().parents[1]


def test_the_installed_viser_is_the_one_the_adapter_is_written_for() -> None:
    check_viser_interface()  # raises with the differences otherwise
    assert interface_problems(viser.__version__, _messages, ws_server, _gui_api.GuiApi) == []
    assert in_range(viser.__version__, VISER_RANGE), (
        f"viser {viser.__version__} is installed; hcviz/app/viser_adapter.py is written for "
        f">={VISER_RANGE[0]},<{VISER_RANGE[1]}: check its parts against this viser and move the range"
    )
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pin = next(d for d in deps if d.startswith("viser"))
    assert pin.replace(" ", "") == f"viser>={VISER_RANGE[0]},<{VISER_RANGE[1]}", (
        f"pyproject.toml pins {pin!r}; the adapter is written for viser >={VISER_RANGE[0]},<{VISER_RANGE[1]}"
    )


def test_versions_compare_by_their_numbers() -> None:
    assert in_range("1.1.1", ("1.1", "1.2")) and in_range("1.1", ("1.1", "1.2"))
    assert not in_range("1.2.0", ("1.1", "1.2")) and not in_range("1.0.9", ("1.1", "1.2"))
    assert not in_range("1.10.0", ("1.1", "1.2")) and not in_range("?", ("1.1", "1.2"))
    assert in_range("1.1.2rc1", ("1.1", "1.2"))


def test_a_started_server_is_behind_the_gate() -> None:
    gated = start_viser("127.0.0.1", 0)
    try:
        check_server(gated.server)
        assert server_problems(gated.server) == []
        bare = f"http://127.0.0.1:{gated.server.get_port()}/"
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(bare, timeout=10)
        assert refused.value.code == 403  # the hook ran: the gate answers, not viser
        browser = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
        with browser.open(gated.url, timeout=10) as page:  # the token, its cookie, the page
            assert page.status == 200 and page.url == bare
    finally:
        gated.server.stop()


@dataclasses.dataclass
class _PartWithoutContent:
    source_component_uuid: str
    transfer_uuid: str


class _GuiKeyedByClient:
    _current_file_upload_states: dict[Any, Any] = {}

    def _handle_file_transfer_start(self, client_id: Any, message: Any) -> None:
        self._current_file_upload_states[(client_id, message.transfer_uuid)] = {}


def test_a_changed_interface_is_named_part_by_part() -> None:
    messages = SimpleNamespace(
        FileTransferStartUpload=_messages.FileTransferStartUpload, FileTransferPart=_PartWithoutContent
    )

    def old_serve(handler: Any, host: str, port: int, process_request: Any = None) -> None: ...

    found = interface_problems("1.2.0", messages, SimpleNamespace(serve=old_serve), _GuiKeyedByClient, "17.0")
    assert found == [
        "viser 1.2.0 is outside >=1.1,<1.2",
        "websockets 17.0 is outside >=13.1,<17",
        "viser._messages.FileTransferPart has no field content",
        "viser._messages has no FileTransferPartAck",
        "viser._messages has no SceneNodeUpdateMessage",
        "websockets.asyncio.server.serve takes no logger, create_connection",
        "websockets.asyncio.server has no ServerConnection",
        "viser's GuiApi._handle_file_transfer_start no longer keys _current_file_upload_states by "
        "the transfer uuid",
    ]
    assert server_problems(SimpleNamespace(gui=SimpleNamespace())) == [
        "ViserServer has no _websock_server",
        "ViserServer.gui has no _current_file_upload_states table",
    ]
    lacking_ack = SimpleNamespace(_websock_server=SimpleNamespace(register_handler=print), gui=None)
    assert server_problems(lacking_ack)[0] == "ViserServer._websock_server has no queue_message"


def test_a_changed_interface_stops_the_start_with_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ViserInterfaceError, match=r"viser_adapter\.py.*refusing to serve"):
        check_server(SimpleNamespace())
    with pytest.raises(ViserInterfaceError, match="_websock_server"):
        limit_uploads(SimpleNamespace(gui=SimpleNamespace()), 10, print)  # never silently unlimited

    stopped = []

    class _ServerWithoutWebsockets:  # a viser that would serve some other way: the hook never runs
        def __init__(self, **kwargs: Any) -> None:
            self._websock_server = SimpleNamespace(register_handler=print, queue_message=print)
            self.gui = SimpleNamespace(_current_file_upload_states={})

        def stop(self) -> None:
            stopped.append(True)

    real_serve = ws_server.serve
    with pytest.raises(ViserInterfaceError, match="without websockets.asyncio.server.serve"):
        start_hooked(lambda kw: None, factory=_ServerWithoutWebsockets)
    assert stopped == [True] and ws_server.serve is real_serve  # stopped, and serve put back

    monkeypatch.setattr(viser, "__version__", "2.0.0")
    with pytest.raises(ViserInterfaceError, match=r"viser 2\.0\.0 is outside >=1\.1,<1\.2.*pip install"):
        start_viser("127.0.0.1", 0)
