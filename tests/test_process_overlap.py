"""`process` with the decode overlapped (issue 26): the same stored rows, ids included, as the
sequential path; a run stopped mid-way resumes to the same store; damage reported the same way;
the decode thread stays a bounded number of sweeps ahead; the viewpoints' waypoint positions taken
from the decoded sweeps equal the ones decoded again."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from hcviz.params import Params
from hcviz.recording.open import open_recording
from hcviz.workflows.process import process_recording
from hcviz.workflows.sweeps import SweepPrefetch
from hcviz.workflows.viewpoints import waypoint_positions
from hcviz_testkit.comparisons import stored_rows
from hcviz_testkit.damage import flip_middle
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording
from hcviz_testkit.replica import simulate_small_replica


@pytest.fixture(scope="module")
def replica(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 medium-pattern replica sweeps at 320×240 (tables, chairs, people: rows to compare)."""
    out = tmp_path_factory.mktemp("overlap") / "replica.mcap"
    simulate_small_replica(out, sweeps=4, workers=1)
    return out


def _copy(src: Path, folder: Path) -> Path:
    folder.mkdir()
    out = folder / src.name
    shutil.copy(src, out)
    return out


def _rows(recording: Path) -> list[tuple[Any, ...]]:
    """The store's sweeps (without their write time), observations (with ids) and coverage."""
    return stored_rows(recording.with_suffix(".hcdb"))


@pytest.fixture(scope="module")
def sequential(replica: Path, tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Any, ...]]:
    rec = _copy(replica, tmp_path_factory.mktemp("seq") / "a")
    report = process_recording(rec, Params(), progress=False, overlap=False)
    assert report.processed == 4 and not report.camera_xy
    rows = _rows(rec)
    assert len(rows) > 4 + 4, "a store without observations proves nothing"
    return rows


def test_overlapped_and_sequential_store_the_same_rows(replica: Path, sequential, tmp_path: Path) -> None:
    rec = _copy(replica, tmp_path / "b")
    order: list[int] = []
    report = process_recording(rec, Params(), progress=False, on_sweep=lambda r, *_: order.append(r.sweep_id))
    assert report.processed == 4 and order == [0, 1, 2, 3]
    assert _rows(rec) == sequential
    assert set(report.timings) >= {"decode", "decode_wait", "perception", "store", "detector"}
    assert report.timings["perception"] > 0 and report.timings["decode"] > 0


def test_a_stopped_overlapped_run_resumes_to_the_same_rows(replica: Path, sequential, tmp_path: Path) -> None:
    rec = _copy(replica, tmp_path / "c")
    stop = threading.Event()

    def on_sweep(record: Any, done: int, total: int) -> None:
        if done == 2:
            stop.set()

    report = process_recording(rec, Params(), progress=False, stop_event=stop, on_sweep=on_sweep)
    assert report.processed == 2  # the sweep decoded ahead is not perceived
    resumed = process_recording(rec, Params(), progress=False)
    assert (resumed.processed, resumed.skipped) == (2, 2)
    assert _rows(rec) == sequential


def test_a_corrupt_chunk_is_reported_the_same_way(tmp_path: Path) -> None:
    spec = SyntheticSpec(n_sweeps=4, frames_per_sweep=3, width=64, height=48)
    src = tmp_path / "src.mcap"
    truth = write_synthetic_recording(src, spec)
    flip_middle(src, truth, tmp_path / "bad.mcap")
    reports, rows = [], []
    for overlap in (False, True):
        rec = _copy(tmp_path / "bad.mcap", tmp_path / f"run-{overlap}")
        r = process_recording(rec, Params(), progress=False, overlap=overlap)
        why = [w.replace(str(rec), "REC") for w in r.unreadable_why]
        reports.append((r.processed, r.unreadable, why, r.lost, r.error))
        rows.append(_rows(rec))
    assert reports[0] == reports[1] and reports[0][1] == [1]
    assert rows[0] == rows[1]


class _Counting:
    """A real reader whose ``sweeps`` counts what it has yielded."""

    def __init__(self, reader: Any) -> None:
        self.reader, self.yielded = reader, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.reader, name)

    def sweeps(self, sweep_ids: set[int] | None = None) -> Any:
        for sweep in self.reader.sweeps(sweep_ids=sweep_ids):
            self.yielded += 1
            yield sweep


def test_the_decode_thread_stays_a_bounded_number_of_sweeps_ahead(tmp_path: Path) -> None:
    src = tmp_path / "many.mcap"
    write_synthetic_recording(src, SyntheticSpec(n_sweeps=8, frames_per_sweep=2, width=32, height=24))
    reader = _Counting(open_recording(src))
    ahead = SweepPrefetch(reader, set(range(8)), depth=1)
    items = iter(ahead)
    first = next(items)
    assert first.sweep is not None and first.sweep.sweep_id == 0
    time.sleep(1.0)  # time enough to decode every sweep, were it not bounded
    # one taken, one waiting in the queue, one decoded and waiting to be put
    assert reader.yielded <= 3
    ids = [first.sweep.sweep_id] + [i.sweep.sweep_id for i in items if i.sweep is not None]
    assert ids == list(range(8)) and reader.yielded == 8
    ahead.close()


def test_a_closed_prefetch_stops_reading(tmp_path: Path) -> None:
    src = tmp_path / "many.mcap"
    write_synthetic_recording(src, SyntheticSpec(n_sweeps=8, frames_per_sweep=2, width=32, height=24))
    reader = _Counting(open_recording(src))
    ahead = SweepPrefetch(reader, set(range(8)), depth=1)
    next(iter(ahead))
    ahead.close()
    seen = reader.yielded
    time.sleep(0.3)
    assert reader.yielded == seen <= 3


def test_waypoint_positions_from_the_decoded_sweeps_equal_the_decoded_again(
    replica: Path, tmp_path: Path
) -> None:
    rec = _copy(replica, tmp_path / "d")
    report = process_recording(rec, Params(), progress=False)
    assert sorted(report.camera_xy) == [0, 1, 2, 3]
    reader = open_recording(rec)
    index = reader.sweep_index()
    assert waypoint_positions(reader, index, report.camera_xy) == waypoint_positions(reader, index)
