"""A corrupt chunk in the middle of a recording costs only the sweeps in it (issue 20).

The recordings are written by the project's writer (4 sweeps; the writer ends the chunk at every
sweep marker, so each sweep's frames sit in chunks of their own), then 16 bytes in the middle of the
compressed data of sweep 1's chunk are flipped.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hcviz.errors import RecordingError
from hcviz.recording.reader import RecordingReader
from hcviz_testkit.damage import chunk_indexes, flip_middle, sweep_chunk
from hcviz_testkit.recordings import SyntheticSpec, write_synthetic_recording

SPEC = SyntheticSpec(n_sweeps=4, frames_per_sweep=3, width=64, height=48)


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("damage") / "rec.mcap"
    return path, write_synthetic_recording(path, SPEC)


def test_stream_reads_the_sweeps_after_a_corrupt_chunk(tmp_path: Path, rec) -> None:
    src, truth = rec
    bad = tmp_path / "bad.mcap"
    offset = flip_middle(src, truth, bad)
    r = RecordingReader(bad)
    assert r.has_index
    got = [s for s in r.sweeps()]  # every sweep: the streaming path
    assert [s.sweep_id for s in got] == [0, 2, 3]
    assert all(len(s.frames) == SPEC.frames_per_sweep and not s.warnings for s in got)
    assert list(r.unreadable) == [1]
    assert f"corrupt chunk at byte {offset}" in r.unreadable[1] and str(bad) in r.unreadable[1]
    assert r.truncation is None and r.unaccounted_damage() == []


def test_seek_reads_the_sweeps_after_a_corrupt_chunk(tmp_path: Path, rec) -> None:
    src, truth = rec
    bad = tmp_path / "bad.mcap"
    flip_middle(src, truth, bad)
    r = RecordingReader(bad)
    assert [s.sweep_id for s in r.sweeps({0, 1, 2, 3})] == [0, 2, 3]  # the chunk index path
    assert list(r.unreadable) == [1]
    assert r.read_sweep(3).sweep_id == 3
    with pytest.raises(RecordingError, match=r"sweep 1 is unreadable: corrupt chunk at byte \d+"):
        r.read_sweep(1)


def _without_summary(path: Path) -> bytes:
    """The bytes of ``path`` up to the end of its last chunk (no DataEnd, no summary)."""
    last = max(chunk_indexes(path), key=lambda c: c.chunk_start_offset)
    return path.read_bytes()[: last.chunk_start_offset + last.chunk_length]


def test_without_summary_the_scan_goes_on(tmp_path: Path, rec) -> None:
    src, truth = rec
    bad = tmp_path / "bad.mcap"
    flip_middle(src, truth, bad)
    cut = tmp_path / "nosummary.mcap"
    cut.write_bytes(_without_summary(bad))
    r = RecordingReader(cut)
    assert not r.has_index
    assert [s.sweep_id for s in r.sweep_index()] == [0, 1, 2, 3]
    got = []
    with pytest.raises(RecordingError, match="truncated"):  # the file still ends without a summary
        for s in RecordingReader(cut).sweeps():
            got.append(s.sweep_id)
    assert got == [0, 2, 3]


def test_a_broken_chunk_length_is_skipped_by_scanning_for_the_next_chunk(tmp_path: Path, rec) -> None:
    src, truth = rec
    data = bytearray(_without_summary(src))
    c = sweep_chunk(src, truth, 1)
    data[c.chunk_start_offset + 1 : c.chunk_start_offset + 9] = (2**62).to_bytes(8, "little")  # record length
    bad = tmp_path / "badlen.mcap"
    bad.write_bytes(bytes(data))
    r = RecordingReader(bad)
    got = []
    with pytest.raises(RecordingError, match="truncated"):
        for s in r.sweeps():
            got.append(s.sweep_id)
    assert got == [0, 2, 3]
    assert list(r.unreadable) == [1]


def test_a_corrupt_marker_chunk_is_reported(tmp_path: Path, rec) -> None:
    src, truth = rec
    info = truth.sweeps[2]
    (marker,) = [c for c in chunk_indexes(src) if c.message_start_time == c.message_end_time == info.end_ns]
    data = bytearray(src.read_bytes())
    mid = marker.chunk_start_offset + marker.chunk_length - 8  # inside its compressed data
    data[mid : mid + 4] = bytes(b ^ 0xFF for b in data[mid : mid + 4])
    bad = tmp_path / "badmarker.mcap"
    bad.write_bytes(bytes(data))
    r = RecordingReader(bad)
    assert [s.sweep_id for s in r.sweep_index()] == [0, 1, 3]
    assert [s.sweep_id for s in r.sweeps({0, 1, 3})] == [0, 1, 3]
    (lost,) = r.unaccounted_damage()
    assert lost.offset == marker.chunk_start_offset


def test_a_cut_before_the_first_complete_sweep_says_so(tmp_path: Path, rec) -> None:
    """A recording cut inside its first sweep (a copy stopped early, a robot that died at once):
    whatever the cut, one line that names the file and says it broke off before the first
    complete sweep — not a reader's internals (``AnyReaderError: File end magic is invalid``,
    ``TypeError: ord() expected a character``) from the fallback reader."""
    from hcviz.recording.open import open_recording

    src, truth = rec
    data = src.read_bytes()
    first = sweep_chunk(src, truth, 0)
    cuts = {
        "magic": 8,  # the bare magic header
        "header": 20,
        "first chunk": first.chunk_start_offset + first.chunk_length // 2,
        "before the marker": first.chunk_start_offset + first.chunk_length,
    }
    for what, n in cuts.items():
        cut = tmp_path / f"cut-{n}.mcap"
        cut.write_bytes(data[:n])
        with pytest.raises(RecordingError) as e:
            reader = open_recording(cut)
            reader.sweep_index()
            list(reader.sweeps())
        line = str(e.value)
        assert line.startswith(f"{cut}: truncated before the first complete sweep"), (what, line)
        assert "\n" not in line and "Error" not in line and "ord()" not in line, (what, line)
