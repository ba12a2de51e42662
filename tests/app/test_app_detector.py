"""The app's Detector dropdown without a browser: a real small simulator recording, the real
YOLOX-nano (``hcviz models add`` of the shared file) and the real built-in model; setting the
handle's value from Python runs the switch (perception re-runs, switching back restores)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import viser

from hcviz.app.server import build_app
from hcviz.app.sources import RecordingSource
from hcviz.cli import main
from hcviz.params import perception_hash
from hcviz_testkit.replica import simulate_small_replica

NANO = (
    Path(__file__).resolve().parents[3] / "shared" / "realdata" / "models" / "yolox_nano" / "yolox_nano.onnx"
)


def _wait(cond, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


@pytest.mark.skipif(not NANO.is_file(), reason=f"the shared YOLOX-nano file is not here ({NANO})")
def test_the_detector_dropdown_switches_perception_and_back(tmp_path, monkeypatch):
    monkeypatch.setenv("HCVIZ_CACHE_DIR", str(tmp_path / "cache"))
    assert main(["models", "add", "yolox-nano", str(NANO)]) == 0
    rec = simulate_small_replica(tmp_path / "office.mcap", sweeps=2)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(RecordingSource(rec), server)
    try:
        st, p = app.state, app.panels
        assert app.wait_until_processed(120)
        assert st.detector_choice.spec == "builtin" and st.detector_requested == "auto"
        assert (
            "**builtin**" in p.recording.md_detector.content
            and "simulator" in p.recording.md_detector.content
        )
        assert tuple(p.recording.detector.options) == ("auto", "builtin", "yolox-nano")
        before = st.analysis.summary
        p.recording.detector.value = "yolox-nano"
        _wait(lambda: st.analysis.params.perception.detector == "yolox-nano", 180)
        assert app.wait_until_processed(180)
        assert "**yolox-nano**" in p.recording.md_detector.content
        store = st.source.open_store()
        try:
            assert len(store.done_sweep_ids(perception_hash(st.params.perception))) == 2
        finally:
            store.close()
        p.recording.detector.value = "auto"  # back: the shelf gives the built-in model's rows again
        # auto that means the built-in model stays "auto" in the parameters (the same cache key)
        _wait(
            lambda: st.detector_choice.spec == "builtin" and st.analysis.params.perception.detector == "auto"
        )
        assert app.wait_until_processed(60)
        assert st.analysis.summary["counts"] == before["counts"]
        p.recording.detector.value = "onnx:/nowhere.onnx"  # not offered: refused, nothing changes
        time.sleep(0.3)
        assert st.detector_choice.spec == "builtin"
    finally:
        app.stop()
