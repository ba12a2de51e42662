"""What a web page, a careless user or another origin can make the app do (docs/security.md).

The app runs for real behind its gate (``start_viser``): HTTP requests and websocket handshakes go
over loopback sockets, and a real headless Chromium plays the hostile page on another port. File
checks look at the disk, outside the recording's folder too.
"""

from __future__ import annotations

import http.server
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from hcviz.app.security import AccessPolicy, check_port_free, start_viser
from hcviz.app.server import AppHandle, build_app
from hcviz.app.uploads import safe_upload_name
from hcviz.errors import HcvizError
from hcviz.params import Params
from hcviz_testkit.app_fixtures import ObservedSource, synthetic_recording_with_store
from hcviz_testkit.browser import chromium, open_page

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``root/`` holds a victim file beside the recording's folder ``root/rec/``."""
    root = tmp_path_factory.mktemp("security")
    (root / "rec").mkdir()
    (root / "victim.txt").write_text("the user's own file\n")
    synthetic_recording_with_store(root / "rec" / "office.mcap", 60, seed=0)
    return root


@pytest.fixture(scope="module")
def app(tree: Path):
    gated = start_viser("127.0.0.1", 0)
    handle = build_app(ObservedSource(tree / "rec" / "office.mcap"), gated)
    assert handle.wait_until_processed(60)
    yield handle
    handle.stop()


def _port(app: AppHandle) -> int:
    return int(app.server.get_port())


def _token(app: AppHandle) -> str:
    return app.url.split("token=", 1)[1]


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kwargs):  # noqa: ANN002, ANN003
            return None

    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def _cookie(app: AppHandle) -> str:
    status, headers, _ = _get(app.url)
    assert status == 303 and headers["Location"] == "/"
    assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
    return headers["Set-Cookie"].split(";", 1)[0]


def _ws(
    app: AppHandle, *, origin: str | None, headers: dict[str, str] | None = None, path: str = ""
) -> bytes:
    """Open the app's websocket and return its first message (raises InvalidStatus when refused)."""
    with connect(
        f"ws://127.0.0.1:{_port(app)}/{path}",
        origin=origin,
        additional_headers=headers or {},
        subprotocols=[SUBPROTOCOL],
        open_timeout=10,
    ) as ws:
        return ws.recv(timeout=10)


# ------------------------------------------------------------------------------------------------
# The gate


def test_the_printed_url_carries_a_fresh_token(app: AppHandle) -> None:
    token = _token(app)
    assert len(token) >= 32 and app.url.startswith(f"http://127.0.0.1:{_port(app)}/?token=")
    other = start_viser("127.0.0.1", 0)
    try:
        assert other.policy.token != token
    finally:
        other.server.stop()


def test_a_page_without_the_token_gets_nothing(app: AppHandle) -> None:
    port = _port(app)
    for path in ("/", "/index.html", "/?token=wrong"):
        status, _, body = _get(f"http://127.0.0.1:{port}{path}")
        assert status == 403, path
        assert b"<html" not in body.lower() and b"token" in body
    with pytest.raises(InvalidStatus) as refused:
        _ws(app, origin=f"http://127.0.0.1:{port}")
    assert refused.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        _ws(app, origin=None, path="?token=wrong")


def test_the_token_opens_the_page_and_the_websocket(app: AppHandle) -> None:
    cookie = _cookie(app)
    status, _, body = _get(f"http://127.0.0.1:{_port(app)}/", {"Cookie": cookie})
    assert status == 200 and b"<html" in body.lower()
    assert len(_ws(app, origin=f"http://127.0.0.1:{_port(app)}", headers={"Cookie": cookie})) > 100
    # A non-browser client (no Origin header) with the token in the URL is let in too.
    assert len(_ws(app, origin=None, path=f"?token={_token(app)}")) > 100


def test_a_cross_origin_websocket_is_refused_even_with_the_cookie(app: AppHandle) -> None:
    cookie = _cookie(app)  # the browser would send it: cookies are not isolated by port
    port = _port(app)
    for origin in ("http://evil.example", f"http://127.0.0.1:{port + 1}", f"http://localhost:{port}", "null"):
        with pytest.raises(InvalidStatus) as refused:
            _ws(app, origin=origin, headers={"Cookie": cookie})
        assert refused.value.response.status_code == 403, origin


def test_a_rebound_host_name_is_refused_on_loopback(app: AppHandle) -> None:
    status, _, _ = _get(app.url, {"Host": f"attacker.example:{_port(app)}"})
    assert status == 403


def test_the_policy_needs_the_token_on_every_interface() -> None:
    policy = AccessPolicy(token="t" * 32, port=8080, loopback_only=False)  # --host 0.0.0.0
    assert policy.check("/", {"Host": "demo-room.local:8080"})[0] == 403
    assert policy.check("/?token=" + "t" * 32, {"Host": "demo-room.local:8080"})[0] == 303
    ws = {"Host": "demo-room.local:8080", "Upgrade": "websocket", "Origin": "http://demo-room.local:8080"}
    assert policy.check("/", ws)[0] == 403
    assert policy.check("/", {**ws, "Cookie": "hcviz_token_8080=" + "t" * 32})[0] == 0
    assert (
        policy.check("/", {**ws, "Cookie": "hcviz_token_8080=" + "t" * 32, "Origin": "http://x.example"})[0]
        == 403
    )


def test_a_busy_port_is_an_error_unless_port_0(app: AppHandle) -> None:
    with pytest.raises(HcvizError, match=f"port {_port(app)}.*busy"):
        start_viser("127.0.0.1", _port(app))
    with pytest.raises(HcvizError, match="busy"):
        check_port_free("127.0.0.1", _port(app))


def test_a_hostile_page_on_another_port_gets_no_app_state(app: AppHandle, tmp_path: Path) -> None:
    """The user opened the app (the browser holds its cookie), then visits a page on another local
    port that opens a websocket to the app: the browser sends the cookie, the gate sees the origin."""
    port = _port(app)
    (tmp_path / "evil.html").write_text(f"""<!doctype html><title>evil</title><script>
      window.result = {{opened: false, bytes: 0, closed: false}};
      const ws = new WebSocket("ws://127.0.0.1:{port}", ["{SUBPROTOCOL}"]);
      ws.binaryType = "arraybuffer";
      ws.onopen = () => {{ window.result.opened = true; }};
      ws.onmessage = (m) => {{ window.result.bytes += (m.data.byteLength || m.data.length || 0); }};
      ws.onclose = () => {{ window.result.closed = true; }};
      ws.onerror = () => {{ window.result.closed = true; }};
    </script>""")
    handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path), **k)  # noqa: E731
    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    try:
        with chromium() as browser:
            page = open_page(browser, app.url, width=900, height=600, timeout_s=120)  # the user's tab
            hostile = page.context.new_page()
            hostile.goto(f"http://127.0.0.1:{evil.server_address[1]}/evil.html")
            hostile.wait_for_function("() => window.result.closed", timeout=20000)
            result = hostile.evaluate("() => window.result")
            assert result == {"opened": False, "bytes": 0, "closed": True}
            assert page.get_by_text("regions:", exact=False).first.is_visible()  # the user's tab still works
            page.context.close()
    finally:
        evil.shutdown()


# ------------------------------------------------------------------------------------------------
# Files


def _snapshot(root: Path) -> dict[str, tuple[str, bytes | str]]:
    out: dict[str, tuple[str, bytes | str]] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p))
            elif p.is_file() and not rel.startswith("rec/office."):
                out[rel] = ("file", p.read_bytes())
            elif p.is_dir():
                out[rel] = ("dir", "")
    return out


HOSTILE_NAMES = [
    "../victim",
    "../victim.txt",
    "/etc/passwd",
    "/tmp/hcviz-owned",
    "..",
    ".",
    "",
    "sub/dir",
    "..\\victim",
    ".hidden",
    "a" * 65,
    "x\x00y",
    "~/x",
    "nul:",
    "victim\n",
]


def test_save_and_load_take_names_not_paths(app: AppHandle, tree: Path) -> None:
    state = app.state
    before = _snapshot(tree)
    for name in HOSTILE_NAMES:
        with pytest.raises(HcvizError):
            state.save_params(name)
        with pytest.raises(HcvizError):
            state.load_params(name)
    assert _snapshot(tree) == before
    assert not Path("/tmp/hcviz-owned.params.json").exists()
    # The GUI's box and buttons go the same way (the callbacks report instead of raising).
    p = app.panels
    for name in HOSTILE_NAMES[:6]:
        p.parameters.params_file.value = name
        p.parameters.save_params.value = True
        p.parameters.load_params.value = True
    assert _snapshot(tree) == before
    assert any("use letters, digits" in text for _, text in state.messages)


def test_symlinks_and_foreign_files_are_never_replaced_or_read(app: AppHandle, tree: Path) -> None:
    state, folder = app.state, tree / "rec"
    link = folder / "link.params.json"
    link.symlink_to(tree / "victim.txt")
    foreign = folder / "notes.params.json"
    foreign.write_text("my notes, not parameters\n")
    try:
        before = _snapshot(tree)
        for name in ("link", "notes"):
            with pytest.raises(HcvizError, match="symbolic link|not an hcviz parameter file"):
                state.save_params(name)
        with pytest.raises(HcvizError, match="symbolic link"):
            state.load_params("link")
        assert _snapshot(tree) == before
        assert (tree / "victim.txt").read_text() == "the user's own file\n"
    finally:
        link.unlink()
        foreign.unlink()


def test_an_own_parameter_file_is_saved_replaced_and_loaded(app: AppHandle, tree: Path) -> None:
    state = app.state
    state.set_param("reasoning.tau_p", 1.5)
    path = state.save_params("mine")
    assert path == tree / "rec" / "mine.params.json"
    state.set_param("reasoning.tau_p", 0.5)
    state.save_params("mine.params.json")  # the full file name is the same name
    assert json.loads(path.read_text())["reasoning"]["tau_p"] == 0.5
    state.reset_params()
    state.load_params("mine")
    assert state.params.reasoning.tau_p == 0.5
    state.reset_params()
    path.unlink()


def test_the_params_folder_can_be_chosen(tree: Path, tmp_path: Path) -> None:
    from hcviz.app.state import AppState

    state = AppState(ObservedSource(tree / "rec" / "office.mcap"), params_dir=tmp_path)
    assert state.save_params("x") == tmp_path / "x.params.json"
    assert not (tree / "rec" / "x.params.json").exists()


def test_uploaded_params_are_parsed_in_memory(app: AppHandle, tree: Path) -> None:
    before = _snapshot(tree)
    good = json.dumps(Params().to_dict()).encode()
    app.state.load_params_bytes(good, "p.json")
    with pytest.raises(HcvizError, match="up.json"):
        app.state.load_params_bytes(b'{"reasoning": {"tau_p": NaN}}', "up.json")
    assert _snapshot(tree) == before  # no temporary file, nothing written


def test_upload_names_are_made_safe() -> None:
    assert safe_upload_name("../../etc/passwd") == "passwd"
    assert safe_upload_name("C:\\Users\\me\\ref.geojson") == "ref.geojson"
    assert safe_upload_name("") == "upload" and safe_upload_name("..") == "upload"
    long = safe_upload_name("r" * 300 + ".geojson")
    assert len(long) <= 100 and long.endswith(".geojson")
    assert "\n" not in safe_upload_name("a\nb\x1b[31m.json")


def test_oversized_uploads_are_refused_in_the_browser(app: AppHandle, tree: Path, tmp_path: Path) -> None:
    """A 6 MB GeoJSON and a 2 MB parameter file through the page's upload buttons: refused, with a
    message, and nothing imported or written; a 300-character name is shortened, not a crash."""
    from hcviz.app.panels import MAX_GEOJSON_BYTES

    big = tmp_path / "big.geojson"
    filler = json.dumps({"type": "FeatureCollection", "features": [], "pad": "x" * (MAX_GEOJSON_BYTES + 10)})
    big.write_text(filler)
    long_name = tmp_path / ("r" * 200 + ".json")
    long_name.write_text("{" + " " * 2_000_000 + "}")
    regions_before = len(app.state.book.snapshot())
    n_messages = len(app.state.messages)
    before = _snapshot(tree)
    with chromium() as browser:
        page = open_page(browser, app.url, width=1200, height=900, timeout_s=120)

        def wait_refusals(n: int) -> None:
            for _ in range(60):
                if sum("refused" in t for _, t in app.state.messages[n_messages:]) >= n:
                    return
                page.wait_for_timeout(500)

        page.locator('input[type="file"][accept="application/geo+json"]').set_input_files(str(big))
        wait_refusals(1)
        page.get_by_text("big.geojson: upload of", exact=False).first.wait_for(
            state="attached", timeout=20000
        )
        page.locator('input[type="file"][accept="application/json"]').set_input_files(str(long_name))
        wait_refusals(2)
        page.context.close()
    refusals = [t for _, t in app.state.messages[n_messages:] if "refused" in t]
    assert len(refusals) == 2, app.state.messages[n_messages:]
    assert any("big.geojson" in t for t in refusals)
    assert all(len(t) < 300 for t in refusals)
    assert len(app.state.book.snapshot()) == regions_before
    assert _snapshot(tree) == before


def test_any_name_from_the_page_stays_in_the_folder(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Property: whatever name the page sends, save and load either work on a plain file directly in
    the folder or raise HcvizError; nothing outside the folder is created, changed or read."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from hcviz.app.paramfiles import ParamFolder

    root = tmp_path_factory.mktemp("names")
    folder = root / "rec"
    folder.mkdir()
    (root / "victim.params.json").write_text(json.dumps(Params().to_dict()))
    (folder / "foreign.params.json").write_text("not parameters")
    outside = {k: v for k, v in _snapshot(root).items() if not k.startswith("rec")}
    params = Params()
    pieces = st.sampled_from(
        [
            "..",
            ".",
            "/",
            "\\",
            "~",
            "victim",
            "foreign",
            ".params.json",
            "\x00",
            "\n",
            " ",
            "a",
            "Z9",
            "-",
            "_",
            "é",
            "%2e%2e",
            "/etc/passwd",
            "rec",
        ]
    )
    names = st.one_of(st.text(max_size=80), st.lists(pieces, max_size=8).map("".join))

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(name=names)
    def check(name: str) -> None:
        pf = ParamFolder(folder)
        try:
            path = pf.save(name, params)
        except HcvizError:
            path = None
        if path is not None:
            assert path.parent == folder and path.is_file() and not path.is_symlink()
            assert pf.load(name)[1] == path
        else:
            try:
                pf.load(name)
            except HcvizError:
                pass
        now = _snapshot(root)
        assert {k: v for k, v in now.items() if not k.startswith("rec")} == outside
        assert (folder / "foreign.params.json").read_text() == "not parameters"

    check()


def test_view_on_a_busy_port_is_one_line_and_exit_2(
    app: AppHandle, tree: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hcviz.cli import main

    assert main(["view", str(tree / "rec" / "office.mcap"), "--port", str(_port(app))]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "busy" in err[0] and "--port 0" in err[0]


# ------------------------------------------------------------------------------------------------
# Requests a page (or anything on the network) can send: a plain answer, one short line


def _raw(port: int, request: bytes) -> bytes:
    """Send ``request`` on a fresh connection and return all the server answers before it closes."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


def test_unauthenticated_and_malformed_requests_get_a_plain_answer_and_no_traceback(
    app: AppHandle, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every method a page can send cross-site (a form POST, fetch PUT…), CONNECT, garbage and
    doubled headers: a status line and a short text, never a silent close; the terminal gets a
    line now and then, never a websockets traceback, even for a flood."""
    from hcviz.app import security

    if hasattr(security, "RefusalLog"):  # no line held back from the tests before
        monkeypatch.setattr(security, "REFUSALS", security.RefusalLog())
    port = _port(app)
    host = f"Host: 127.0.0.1:{port}\r\n"
    cases = {
        b"POST / HTTP/1.1\r\n" + host.encode() + b"Content-Length: 3\r\n\r\nabc": 405,
        b"PUT /index.html HTTP/1.1\r\n" + host.encode() + b"\r\n": 405,
        b"DELETE / HTTP/1.1\r\n" + host.encode() + b"\r\n": 405,
        b"CONNECT evil.example:443 HTTP/1.1\r\nHost: evil.example:443\r\n\r\n": 405,
        b"GET / HTTP/1.1\r\n"
        + host.encode()
        + b"Upgrade: websocket\r\nOrigin: http://a\r\nOrigin: http://b\r\n\r\n": 400,
        b"GET / HTTP/1.1\r\n" + host.encode() + b"Host: evil.example\r\n\r\n": 400,
        b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03 hello\r\n\r\n": 400,  # TLS to a plain port
        b"GET / HTTP/1.1\r\n" + host.encode() + b"\r\n": 403,
    }
    for request, status in cases.items():
        answer = _raw(port, request)
        assert answer.startswith(f"HTTP/1.1 {status} ".encode()), (request[:30], answer[:80])
        assert b"hcviz:" in answer and b"<html" not in answer.lower()
    for _ in range(60):  # a page looping over fetch()
        assert _raw(port, b"POST / HTTP/1.1\r\n" + host.encode() + b"\r\n").startswith(b"HTTP/1.1 405 ")
    time.sleep(1.1)
    assert _raw(port, b"PATCH / HTTP/1.1\r\n" + host.encode() + b"\r\n").startswith(b"HTTP/1.1 405 ")
    err = capfd.readouterr().err
    assert "Traceback" not in err and "opening handshake failed" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and all(line.startswith("hcviz: refused") and len(line) < 200 for line in lines), lines
    assert len(lines) <= 20, f"{len(lines)} lines for {len(cases) + 61} requests"
    assert "more refused since the last line" in lines[-1] and "PATCH" in lines[-1]
    # the app still serves its own page
    status, _, body = _get(app.url.replace("?token=", "?x=1&token="))
    assert status == 303


def test_the_token_redirect_stays_on_the_apps_own_root(app: AppHandle) -> None:
    """``/\\evil.example/`` and ``//evil.example/`` are read by browsers as another site: the
    redirect that drops the token goes to ``/`` whatever the path was."""
    token, port = _token(app), _port(app)
    for path in ("/\\evil.example/", "//evil.example/", "/%5Cevil.example/", "/index.html", "/a/b"):
        status, headers, _ = _get(f"http://127.0.0.1:{port}{path}?token={token}")
        assert status == 303 and headers["Location"] == "/", (path, headers.get("Location"))
    status, headers, _ = _get(f"http://127.0.0.1:{port}/?view=top&token={token}")
    assert status == 303 and headers["Location"] == "/?view=top"


def test_an_upload_whose_parts_lie_about_its_size_is_dropped_at_the_limit(app: AppHandle) -> None:
    """A client announces a 1 kB GeoJSON in many parts and sends 1 MB parts: the transfer is
    dropped as soon as its bytes pass what it announced (not buffered until it disconnects), with
    a message; one that sends past 5 MB while announcing 5 MB is dropped too."""
    import msgspec
    from viser import _messages

    button = app.panels.annotation.import_ref._impl.uuid
    states = app.server.gui._current_file_upload_states
    n_messages = len(app.state.messages)

    def send(ws, message) -> None:  # noqa: ANN001 - a websockets connection, a viser message
        ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    with connect(
        f"ws://127.0.0.1:{_port(app)}/?token={_token(app)}",
        subprotocols=[SUBPROTOCOL],
        open_timeout=10,
        max_size=None,
    ) as ws:
        ws.recv(timeout=10)
        for uuid, announced, parts in (("lie-1", 1_000, 8), ("lie-2", 5_000_000, 7)):
            send(
                ws,
                _messages.FileTransferStartUpload(
                    source_component_uuid=button,
                    transfer_uuid=uuid,
                    filename=f"{uuid}.geojson",
                    mime_type="application/geo+json",
                    part_count=1000,
                    size_bytes=announced,
                ),
            )
            for i in range(parts):
                send(ws, _messages.FileTransferPart(button, uuid, i, b"x" * 1_000_000))
        for _ in range(100):
            refusals = [t for _, t in app.state.messages[n_messages:] if "refused" in t]
            if len(refusals) >= 2:
                break
            time.sleep(0.1)
    assert len(refusals) == 2, app.state.messages[n_messages:]
    assert "lie-1.geojson" in refusals[0] and "1000 bytes it announced" in refusals[0]
    assert "lie-2.geojson" in refusals[1] and "5.0 MB" in refusals[1]
    assert "lie-1" not in states and "lie-2" not in states  # nothing of them is buffered


@pytest.mark.parametrize("host", ["not a host", "192.0.2.1"])
def test_a_host_that_cannot_be_bound_is_one_line_at_once(host: str) -> None:
    """A name that does not resolve, an address that is not this machine's: viser would wait for
    ever; the plain socket tried first says so in one line naming the host and the port."""
    outcome: list[BaseException | object] = []

    def start() -> None:
        try:
            outcome.append(start_viser(host, 0))
        except BaseException as e:  # noqa: BLE001 - looked at below
            outcome.append(e)

    worker = threading.Thread(target=start, daemon=True)
    worker.start()
    worker.join(10)
    assert outcome, f"start_viser({host!r}) still waiting after 10 s"
    assert isinstance(outcome[0], HcvizError), outcome
    msg = str(outcome[0])
    assert host in msg and "port 0" in msg and "\n" not in msg and "busy" not in msg
    with pytest.raises(HcvizError, match=f"{host}.*port 8080.*(bind|address of this machine)"):
        check_port_free(host, 8080)
