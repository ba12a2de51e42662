"""Benchmark of the viser app in headless Chromium (prints its figures; not a test).

1. slider → regions redrawn: from the slider input event in the page to the new ``regions: N``
   text in the page (the scene's regions and that text arrive in one atomic update), on a month
   of replica data (target ≤ 250 ms);
2. the page stays responsive while perception runs: the same latency and the page's longest
   event-loop stall while sweeps are being processed;
3. 10 browser clients at once: all see the change, own cameras, no page or server errors.

Before [1]'s browser moves, the same moves are made from the server (the sliders' handles) and the
viser messages each one broadcasts (what every client receives) are counted with their bytes, by
type (:class:`hcviz.app.viser_adapter.MessageCounter`), for the scene's drawing and for the old
drawing that replaced every node (``AnalysisLayers.set_in_place(False)``, the baseline, in the same
run); ``--baseline-browser`` times the path before in the page too (its own app and page, blocks of
moves taken in turn with the new one's, so that both see the same load).

    .venv/bin/python bench/bench_app.py [--recording recordings/replica.mcap] [--clients 10]
        [--parts month,processing,clients] [--baseline-browser]

A month: the processed replica recording when its memory store holds every sweep, otherwise a
real recording of the synthetic replica-like month (720 sweeps, ``hcviz_testkit.reasoning_month``)
with its real memory store pre-filled (``hcviz_testkit.app_fixtures``), in a temporary folder. While
processing: real perception (the shipped detector) on a copy of ``--small``, otherwise on the last
20 sweeps of such a month (17 frames of 320×240 each; the other 700 pre-filled).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
from targetrow import load_average, target_row

from hcviz.app.server import build_app
from hcviz.app.sources import RecordingSource
from hcviz.app.viser_adapter import MessageCounter, message_summary
from hcviz.params import Params, perception_hash
from hcviz_testkit.app_fixtures import synthetic_recording_with_store
from hcviz_testkit.browser import (
    chromium,
    close_notifications,
    install_lag_probe,
    open_page,
    read_lag_ms,
    regions_line,
    set_slider_and_time,
)

SETTLE_S = 6.0
SLIDER_KEYS = {"Table min area": "table_rules.min_area", "τp (m)": "reasoning.tau_p"}
"""The sliders [1] moves (their labels in the page) and the parameters they set."""
SCENE_PER_REGION = 4
"""The bound set on the scene messages per final region a move changes (tests/app/test_scene_messages.py)."""


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return (
        f"median {statistics.median(ms):.0f} ms, p90 {np.percentile(a, 90):.0f} ms, max {a.max():.0f} ms "
        f"(n={len(ms)})"
    )


def month_source(recording: Path | None, tmp: Path) -> tuple[Any, str]:
    if recording is not None and recording.exists():
        src = RecordingSource(recording)
        store = src.open_store()
        try:
            done = store.done_sweep_ids(perception_hash(Params().perception))
        finally:
            store.close()
        if len(done) >= len(src.sweep_index()) > 0:
            return src, f"{recording} ({len(done)} processed sweeps)"
        print(
            f"note: {recording} is not fully processed ({len(done)} / {len(src.sweep_index())}); "
            "using the synthetic month"
        )
    rec = synthetic_recording_with_store(tmp / "month.mcap", 720, seed=0)
    return RecordingSource(
        rec
    ), "synthetic replica-like month (720 sweeps, hcviz_testkit.reasoning_month, real MCAP + store)"


def slider_series(page: Any, label: str, values: list[float], which: str = "regions") -> list[float]:
    out = []
    for v in values:
        ms, _line = set_slider_and_time(page, label, v, which=which)
        out.append(ms)
        time.sleep(0.3)
    return out


def _regions(app: Any) -> dict[str, tuple[bytes, str]]:
    a = app.state.analysis
    return {
        str(r.id): (r.polygon.wkb, a.labels[str(r.id)].label if str(r.id) in a.labels else "")
        for r in a.reasoning.regions
    }


def message_series(app: Any, moves: list[tuple[str, float]]) -> list[tuple[int, int, int, int, list[Any]]]:
    """Per slider move made from the server (its handle's value, as the page's input sets it): the
    messages every client receives, their bytes, the scene's messages among them, the final
    regions the move changed (added, removed, reshaped or relabelled) and the messages."""
    out = []
    with MessageCounter(app.server) as counter:
        for key, value in moves:
            before = _regions(app)
            counter.take()
            app.panels.parameters.param_handles[key].value = value
            assert app.state.wait_idle(60)
            sent = counter.take()
            after = _regions(app)
            changed = sum(1 for k in before.keys() | after.keys() if before.get(k) != after.get(k))
            scene = sum(1 for m in sent if m.node.startswith("/hcviz"))
            out.append((len(sent), sum(m.nbytes for m in sent), scene, changed, sent))
    return out


def _per_region(series: list[tuple[int, int, int, int, list[Any]]]) -> float:
    """The most scene messages per final region changed, over the moves (a move that changes
    none counts its scene messages)."""
    return max(scene / max(changed, 1) for _n, _b, scene, changed, _s in series)


def _print_messages(name: str, series: list[tuple[int, int, int, int, list[Any]]]) -> None:
    n = [x[0] for x in series]
    b = [x[1] for x in series]
    by_type = message_summary([m for x in series for m in x[4]])
    top = ", ".join(
        f"{k} {c / len(series):.1f} ({v / len(series) / 1024:.1f} KiB)" for k, (c, v) in by_type.items()
    )
    print(
        f"    {name}: messages per move median {statistics.median(n):.0f}, max {max(n)}; "
        f"bytes per move median {statistics.median(b) / 1024:.1f} KiB, max {max(b) / 1024:.1f} KiB; "
        f"scene messages per changed region, max {_per_region(series):.1f}; "
        f"regions changed per move median {statistics.median([x[3] for x in series]):.0f}"
    )
    print(f"      per move, by type: {top}")


DRAWINGS = {
    "old": (False, False),
    "per_property": (True, False),
    "new": (True, True),
}
"""The scene's drawings [1] counts: (updated in place, a node's changed properties in one message)."""


def set_drawing(app: Any, name: str) -> None:
    """Draw with one of :data:`DRAWINGS` (the regions layer cleared, every layer drawn afresh at
    the next analysis)."""
    in_place, one_message = DRAWINGS[name]
    app.layers.scene.one_message = one_message
    app.layers.analysis.set_in_place(in_place)


def bench_messages(app: Any, changes: int) -> None:
    """[1] the viser messages of the same slider moves, the old drawing (every node replaced), the
    in-place drawing of one message per property (the path before) and the new one (the changed
    properties of a node in one message, the regions on the nodes that cost the fewest messages),
    on the same app in the same run."""
    moves = [(SLIDER_KEYS["Table min area"], v) for v in [1.5, 0.3] * (changes // 2)]
    moves += [(SLIDER_KEYS["τp (m)"], v) for v in [3.0, 0.0] * (changes // 2)]
    warm = moves[:2] + moves[-2:]
    found = {}
    for name in DRAWINGS:
        set_drawing(app, name)
        message_series(app, warm)  # the first draw after the switch sends every node
        found[name] = message_series(app, moves)
    defaults = Params()
    for key in SLIDER_KEYS.values():
        section, name = key.split(".")
        app.panels.parameters.param_handles[key].value = getattr(getattr(defaults, section), name)
    assert app.state.wait_idle(60)
    old, per_property, new = found["old"], found["per_property"], found["new"]
    print(f"[1] viser messages per slider move (each client receives them all), {len(moves)} moves:")
    _print_messages("new drawing (in place, one message per node)   ", new)
    _print_messages("in place, one message per property (before)    ", per_property)
    _print_messages("old drawing (every node replaced)              ", old)
    target_row(
        f"scene messages per final region a slider move changes, max over {changes} moves of each of 2 sliders, a month",
        _per_region(new),
        float(SCENE_PER_REGION),
        "msgs",
        baseline=_per_region(old),
        baseline_name="old drawing, every node replaced",
    )
    print(
        f"    the same, in place with one message per property (the path before): {_per_region(per_property):.2f}"
    )
    n_new = float(statistics.median([x[0] for x in new]))
    n_old = float(statistics.median([x[0] for x in old]))
    b_new = float(statistics.median([x[1] for x in new])) / 1024
    b_old = float(statistics.median([x[1] for x in old])) / 1024
    print(
        f"    median per move: {n_new:.0f} messages vs {n_old:.0f} ({n_old / max(n_new, 1):.1f}x fewer), "
        f"{b_new:.1f} KiB vs {b_old:.1f} KiB ({b_old / max(b_new, 1e-9):.1f}x less)"
    )


def _chromium_cpu_s() -> float:
    """CPU seconds so far of the Chromium processes this benchmark started (0 without psutil)."""
    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil is in the dev environment
        return 0.0
    total = 0.0
    for proc in psutil.Process().children(recursive=True):
        try:
            if "chrom" in proc.name().lower():
                t = proc.cpu_times()
                total += t.user + t.system
        except psutil.Error:
            pass
    return total


def _moves(
    page: Any, app: Any, label: str, values: list[float], which: str
) -> tuple[list[float], list[float]]:
    """Latencies of the moves in the page and the server's recompute of each (ms)."""
    lat, rec = [], []
    for v in values:
        ms, _line = set_slider_and_time(page, label, v, which=which)
        lat.append(ms)
        rec.append(1000 * app.state.analysis.seconds)
        time.sleep(0.3)
    return lat, rec


def bench_month(
    browser: Any,
    recording: Path | None,
    changes: int,
    tmp: Path,
    baseline_browser: bool = False,
    block: int = 5,
) -> None:
    """[1] slider → the page's numbers changed on a month. With ``baseline_browser`` the path
    before (one message per property, the analysis' panels outside the scene's atomic update,
    viser's default shadows) runs beside it in its own app and page, in blocks of ``block`` moves
    taken in turn, so both see the same load."""
    src, what = month_source(recording, tmp)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(src, server, process=False)
    apps = {"new": app}
    try:
        assert app.state.wait_idle(60)
        bench_messages(app, changes)
        if baseline_browser:
            old_app = build_app(
                RecordingSource(src.recording),
                viser.ViserServer(host="127.0.0.1", port=0, verbose=False),
                process=False,
                analysis_in_one_batch=False,
            )
            apps["before"] = old_app
            assert old_app.state.wait_idle(60)
            set_drawing(old_app, "per_property")
            old_app.layers.scene.set_shadows(True)
        pages = {name: open_page(browser, a.url) for name, a in apps.items()}
        time.sleep(SETTLE_S)
        for page in pages.values():
            close_notifications(page)
        # Only the page being timed runs: the other is frozen (no frames, no script), or its idle
        # frames would load the software renderer the timed page shares.
        lifecycle = (
            {name: pg.context.new_cdp_session(pg) for name, pg in pages.items()} if len(pages) > 1 else {}
        )
        found = {name: {"area": [], "tau": [], "rec_area": [], "rec_tau": [], "cpu": 0.0} for name in apps}
        sliders = [
            ("Table min area", [1.5, 0.3], "regions", "area"),
            ("τp (m)", [3.0, 0.0], "expanded regions", "tau"),
        ]
        for label, values, which, key in sliders:
            done = 0
            while done < changes:
                n = min(block, changes - done)
                for name, a in apps.items():
                    if lifecycle:
                        for other, cdp in lifecycle.items():
                            state = "active" if other == name else "frozen"
                            cdp.send("Page.setWebLifecycleState", {"state": state})
                        time.sleep(1.0)
                    vals = [values[(done + i) % 2] for i in range(n)]
                    c0 = _chromium_cpu_s()
                    lat, rec = _moves(pages[name], a, label, vals, which)
                    found[name]["cpu"] += _chromium_cpu_s() - c0
                    found[name][key] += lat
                    found[name]["rec_" + key] += rec
                done += n
        print(f"[1] data: {what}")
        print(
            f"    regions: {app.state.analysis.n_regions}, sweeps used: {len(app.state.analysis.sweep_ids)}"
        )
        for name, f in found.items():
            tag = "" if len(apps) == 1 else f" [{name}]"
            print(f"    table min-area slider → 'regions: N' in the page{tag}: {_stats(f['area'])}")
            print(f"    τp slider → 'expanded regions: N' in the page{tag}:    {_stats(f['tau'])}")
            print(
                f"    server recompute per move{tag}: min-area {_stats(f['rec_area'])}; τp {_stats(f['rec_tau'])}"
            )
            if f["cpu"]:
                print(
                    f"    Chromium CPU per move{tag} (its 0.3 s pause included): {1000 * f['cpu'] / (2 * changes):.0f} ms"
                )
        server_ms = [1000 * s for _v, s in app.layers.analysis.redraws[-changes:]]
        print(f"    server side: scene push {_stats(server_ms)}")
        for page in pages.values():
            if page.hc_errors:
                print(f"    page errors: {page.hc_errors[:3]}")
        both = found["new"]["area"] + found["new"]["tau"]
        extra = {}
        if "before" in found:
            old = found["before"]["area"] + found["before"]["tau"]
            extra = {
                "baseline": float(np.percentile(np.asarray(old), 99)),
                "baseline_name": "the path before, its own page, blocks taken in turn",
            }
        target_row(
            f"slider → the page's numbers changed, p99 over {changes} moves of each of 2 sliders, a month",
            float(np.percentile(np.asarray(both), 99)),
            100.0,
            "ms",
            **extra,
        )
        for cdp in lifecycle.values():
            cdp.send("Page.setWebLifecycleState", {"state": "active"})
        for page in pages.values():
            page.context.close()
    finally:
        for a in apps.values():
            a.stop()


LIVE_VARIANTS: dict[str, tuple[bool, int | None, float | None, float | None]] = {
    # name: (in its own process, the child's niceness increment, seconds between applied batches,
    # seconds a due batch waits for the sliders to rest)
    "perception in a thread (the old path)": (False, None, None, 0.0),
    "perception in its own process, as before (nice 0, applied per sweep)": (True, 0, 0.0, 0.0),
    "perception in its own process (the default: niced, in batches)": (True, None, None, None),
    "perception in its own process, a due batch held while sliders move (tried; off by default)": (
        True,
        None,
        None,
        1.0,
    ),
}


def bench_while_processing(browser: Any, small: Path | None, tmp: Path) -> None:
    """[2] four times in one run: perception in a thread of the app (the old path, the baseline),
    in a process of its own as it first was (the app's priority, each sweep applied at once), as it
    is now (the default: niced, its sweeps applied in batches) and with a batch that falls due while
    a slider moves held back until the sliders rest 1 s (tried; off by default); each row's ratio
    against the thread's."""
    found: dict[str, tuple[list[float], float]] = {}
    for k, (name, (in_process, nice, every, hold)) in enumerate(LIVE_VARIANTS.items()):
        print(f"    load average before '{name}': {load_average()}")
        found[name] = _while_processing(browser, small, tmp / f"p{k}", in_process, nice, every, hold)
    base, base_lag = next(iter(found.values()))
    base99 = float(np.percentile(base, 99)) if base else None
    for k, (where, (lat, lag)) in enumerate(found.items()):
        thread = "the thread, in the same run"
        if lat:
            p99 = float(np.percentile(lat, 99))
            if k == 0 or base99 is None:
                target_row(f"slider p99 while perception runs ({where})", p99, 150.0, "ms")
            else:
                target_row(
                    f"slider p99 while perception runs ({where})",
                    p99,
                    150.0,
                    "ms",
                    baseline=base99,
                    baseline_name=thread,
                )
        if k == 0:
            target_row(f"the page's longest stall while perception runs ({where})", lag, 100.0, "ms")
        else:
            target_row(
                f"the page's longest stall while perception runs ({where})",
                lag,
                100.0,
                "ms",
                baseline=base_lag,
                baseline_name=thread,
            )
    print(f"    load average after [2]: {load_average()}")


def _while_processing(
    browser: Any,
    small: Path | None,
    tmp: Path,
    in_process: bool,
    nice: int | None = None,
    apply_every_s: float | None = None,
    hold_s: float | None = None,
) -> tuple[list[float], float]:
    tmp.mkdir(parents=True, exist_ok=True)
    src: Any
    what = "in its own process" if in_process else "in a thread (baseline)"
    if small is not None and small.exists():
        copy = tmp / small.name
        shutil.copy(small, copy)
        try:
            src = RecordingSource(copy)
            what += f", real perception on a copy of {small}"
        except Exception as exc:  # pragma: no cover - depends on the recording
            print(f"note: {small}: {exc}")
            src = None
    else:
        src = None
    if src is None:
        todo = range(700, 720)
        rec = synthetic_recording_with_store(
            tmp / "processing.mcap", 720, seed=0, processed=range(700), large=todo
        )
        src = RecordingSource(rec)
        what += ", real perception on a synthetic month, 20 sweeps of 17 frames 320×240 to go"
    if nice is not None:
        src.perception_nice = nice
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    app = build_app(src, server, perception_in_process=in_process)
    if apply_every_s is not None:  # before the second sweep is stored (the first is applied at once)
        app.state._processing.apply_every_s = apply_every_s
    if hold_s is not None:
        app.state._processing.hold_after_params_s = hold_s
    try:
        page = open_page(browser, app.url)
        time.sleep(SETTLE_S)
        close_notifications(page)
        install_lag_probe(page)
        lat: list[float] = []
        t0 = time.perf_counter()
        i = 0
        while app.state.progress.running and time.perf_counter() - t0 < 120 and len(lat) < 12:
            before = regions_line(page)
            try:
                ms, _line = set_slider_and_time(page, "Table min area", [1.5, 0.3][i % 2], timeout_s=30)
                if before is not None:
                    lat.append(ms)
            except Exception as exc:
                print(f"    slider change failed: {exc}")
            i += 1
            time.sleep(0.5)
        lag = read_lag_ms(page)
        p = app.state.progress
        batches = app.state._processing.applied_batches
        held = app.state._processing.held_batches
        print(
            f"[2] while perception runs ({what}): {p.done}/{p.total} sweeps done so far, "
            f"applied to the page in {batches} batches ({held} held back for a slider)"
        )
        if lat:
            print(f"    slider → 'regions: N': {_stats(lat)}")
        print(
            f"    longest event-loop stall in the page: {lag:.0f} ms; perception still running: {p.running}"
        )
        if p.error:
            print(f"    perception stopped: {p.error}")
        errs = [e for e in page.hc_errors if "WebGL" not in e]
        print(f"    page errors: {len(errs)}")
        page.context.close()
    finally:
        app.stop()
    return lat, lag


def bench_clients(browser: Any, n: int, tmp: Path) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    rec = synthetic_recording_with_store(tmp / "clients.mcap", 240, seed=0)
    app = build_app(RecordingSource(rec), server, process=True)
    errors: list[str] = []
    try:
        assert app.wait_until_processed(60)
        t = time.perf_counter()
        pages = []
        for _ in range(n):  # start every page loading at once, then wait for all
            ctx = browser.new_context(viewport={"width": 640, "height": 480})
            pg = ctx.new_page()
            pg.hc_errors = []
            pg.on("pageerror", lambda exc, pg=pg: pg.hc_errors.append(f"pageerror: {exc}"))
            pg.on(
                "console",
                lambda m, pg=pg: pg.hc_errors.append(f"console: {m.text}") if m.type == "error" else None,
            )
            pg.goto(app.url, wait_until="commit")
            pages.append(pg)
        for pg in pages:
            pg.get_by_text("regions:", exact=False).first.wait_for(timeout=600_000)
        t_open = time.perf_counter() - t
        time.sleep(3)
        clients = app.server.get_clients()
        first = regions_line(pages[0])
        ms, line = set_slider_and_time(pages[0], "Table min area", 1.5)
        t = time.perf_counter()
        seen = 0
        for pg in pages:
            pg.get_by_text(line, exact=True).wait_for(timeout=30000)
            seen += 1
        t_all = time.perf_counter() - t
        # Own cameras: move one client's camera, the others keep theirs.
        cl = list(clients.values())
        before = [np.asarray(c.camera.position).copy() for c in cl]
        cl[0].camera.position = (before[0][0] + 3.0, before[0][1], before[0][2])
        time.sleep(1.0)
        moved = [not np.allclose(np.asarray(c.camera.position), b) for c, b in zip(cl, before)]
        for pg in pages:
            errors += [e for e in pg.hc_errors if "WebGL" not in e]
        errors += app.state.recompute_errors
        print(
            f"[3] {n} clients: opened in {t_open:.1f} s; {len(clients)} connected; "
            f"'{first}' → '{line}' on client 1 in {ms:.0f} ms, on all {seen} within +{t_all * 1000:.0f} ms"
        )
        print(
            f"    cameras moved by moving client 1's: {sum(moved)} (own cameras: {moved[0] and sum(moved) == 1})"
        )
        print(f"    errors: {len(errors)} {errors[:3]}")
        for pg in pages:
            pg.context.close()
    finally:
        app.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recording", type=Path, default=Path("recordings/replica.mcap"))
    ap.add_argument(
        "--small", type=Path, default=None, help="a small recording for the while-processing part"
    )
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--changes", type=int, default=50, help="moves of each slider on the month")
    ap.add_argument("--parts", default="month,processing,clients", help="which of [1], [2], [3] to run")
    ap.add_argument(
        "--baseline-browser",
        action="store_true",
        help="[1]: time the path before (one message per property, the panels outside the scene's "
        "update, viser's shadows) in its own app and page beside the new one, blocks of moves in turn",
    )
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    threading.current_thread().name = "bench"
    tmp = Path(tempfile.mkdtemp(prefix="hcviz-bench-"))
    print(f"load average {load_average()}")
    try:
        with chromium() as browser:
            if "month" in parts:
                bench_month(browser, args.recording, args.changes, tmp, args.baseline_browser)
            if "processing" in parts:
                bench_while_processing(browser, args.small, tmp)
            if "clients" in parts:
                bench_clients(browser, args.clients, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
