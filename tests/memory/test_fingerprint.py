"""A recording replaced under the same name is perceived again, never served from the memory of
the file it replaced (issue 30): the store keeps the recording's fingerprint (size, mtime, a digest
of sampled blocks; a folder's file list), a changed recording's rows go to the shelf with one line
on stderr, a touched or grown one keeps them — in the SQLite store and in PostGIS."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
from pathlib import Path

import pytest

from hcviz.cli import main
from hcviz.memory import SQLiteStore
from hcviz.params import Params, perception_hash
from hcviz.recording.fingerprint import Fingerprint, compare, fingerprint
from hcviz.workflows.process import process_recording, store_for
from hcviz_testkit.growing import into_chunk_after_marker
from hcviz_testkit.replica import small_replica_args

PHASH = perception_hash(Params().perception)


@pytest.fixture(scope="module")
def sims(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    """Two small replica recordings of different seeds, each with the regions a fresh
    ``hcviz process`` gives in a clean folder."""
    out: dict[str, tuple[Path, str]] = {}
    for name, seed in (("a", 1), ("b", 2)):
        rec = tmp_path_factory.mktemp(f"fresh-{name}") / "rec.mcap"
        args = small_replica_args(rec, sweeps=3, width=160, height=120, workers=1)
        assert main([*args, "--seed", str(seed)]) == 0
        assert main(["process", str(rec), "--out", str(rec.parent / "out")]) == 0
        out[name] = (rec, _regions(rec.parent / "out"))
    assert out["a"][1] != out["b"][1], "the two seeds make different regions"
    return out


def _regions(out: Path) -> str:
    return (out / "regions.geojson").read_text()


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def _changed_lines(err: str, rec: Path) -> list[str]:
    return [line for line in err.splitlines() if line.startswith(f"hcviz: {rec} changed since its memory")]


def test_a_replaced_recording_is_perceived_again_like_a_fresh_one(sims, tmp_path: Path, capsys) -> None:
    (a, regions_a), (b, regions_b) = sims["a"], sims["b"]
    rec = tmp_path / "rec.mcap"
    shutil.copy(a, rec)
    assert main(["process", str(rec), "--out", str(tmp_path / "1")]) == 0
    assert _regions(tmp_path / "1") == regions_a
    capsys.readouterr()
    shutil.copy(b, rec)  # copied over, under the same name; the memory of `a` beside it
    # the app's source opens the store first: already there the old rows are set aside
    from hcviz.app.sources import RecordingSource

    store = RecordingSource(rec).open_store()
    try:
        assert store.done_sweep_ids(PHASH) == set() and store.count() == 0
    finally:
        store.close()
    lines = _changed_lines(capsys.readouterr().err, rec)
    assert len(lines) == 1 and "mtime/content)" in lines[0], lines
    assert "re-perceiving" in lines[0] and "the old observations (3 sweeps) are on the shelf" in lines[0]
    assert main(["process", str(rec), "--out", str(tmp_path / "2")]) == 0
    assert _regions(tmp_path / "2") == regions_b  # what a fresh run of the new file gives
    assert (_summary(tmp_path / "2")["processed"], _summary(tmp_path / "2")["cached"]) == (3, 0)
    assert _changed_lines(capsys.readouterr().err, rec) == []  # said once
    # the old rows are on the shelf under their hash tagged with the old file's fingerprint
    tag_a, tag_b = fingerprint(a).tag, fingerprint(b).tag
    with sqlite3.connect(rec.with_suffix(".hcdb")) as c:
        assert sorted(c.execute("SELECT params_hash FROM shelf")) == [(f"{PHASH}@{tag_a}",)] * 3
    # the old file back: its rows come back from the shelf, no perception runs
    shutil.copy(a, rec)
    assert main(["process", str(rec), "--out", str(tmp_path / "3")]) == 0
    assert len(_changed_lines(capsys.readouterr().err, rec)) == 1
    assert (_summary(tmp_path / "3")["processed"], _summary(tmp_path / "3")["cached"]) == (0, 3)
    assert _regions(tmp_path / "3") == regions_a
    with sqlite3.connect(rec.with_suffix(".hcdb")) as c:
        assert sorted(c.execute("SELECT params_hash FROM shelf")) == [(f"{PHASH}@{tag_b}",)] * 3


def test_a_re_simulated_recording_is_perceived_again(sims, tmp_path: Path, capsys) -> None:
    b, regions_b = sims["b"]
    rec = tmp_path / "rec.mcap"
    args = small_replica_args(rec, sweeps=3, width=160, height=120, workers=1)
    assert main([*args, "--seed", "1"]) == 0
    assert main(["process", str(rec), "--out", str(tmp_path / "1")]) == 0
    assert main([*args, "--seed", "2"]) == 0  # the simulator writes over its own file
    assert fingerprint(rec).digest == fingerprint(b).digest  # b is the same simulation
    capsys.readouterr()
    assert main(["process", str(rec), "--out", str(tmp_path / "2")]) == 0
    assert len(_changed_lines(capsys.readouterr().err, rec)) == 1
    assert _regions(tmp_path / "2") == regions_b


def test_a_touched_or_grown_recording_keeps_its_memory(sims, tmp_path: Path, capsys) -> None:
    b, regions_b = sims["b"]
    rec = tmp_path / "rec.mcap"
    data = b.read_bytes()
    cut = into_chunk_after_marker(b, 0) + 3000  # sweep 0 complete, sweep 1 cut short
    rec.write_bytes(data[:cut])
    assert main(["process", str(rec), "--out", str(tmp_path / "1")]) == 0
    assert _summary(tmp_path / "1")["processed"] == 1
    with open(rec, "ab") as fh:  # the writer appends the rest (a recording completed)
        fh.write(data[cut:])
    capsys.readouterr()
    assert main(["process", str(rec), "--out", str(tmp_path / "2")]) == 0
    assert _changed_lines(capsys.readouterr().err, rec) == []
    assert (_summary(tmp_path / "2")["processed"], _summary(tmp_path / "2")["cached"]) == (2, 1)
    assert _regions(tmp_path / "2") == regions_b
    # touched (or copied without keeping the mtime): the same bytes, the same recording
    st = rec.stat()
    os.utime(rec, ns=(st.st_atime_ns, st.st_mtime_ns + 10**10))
    assert main(["process", str(rec), "--out", str(tmp_path / "3")]) == 0
    assert _changed_lines(capsys.readouterr().err, rec) == []
    assert _summary(tmp_path / "3")["cached"] == 3
    with SQLiteStore.beside(rec, readonly=True) as store:  # the store follows the file
        assert Fingerprint.from_json(store.recording_fingerprint()) == fingerprint(rec)


def test_a_store_made_before_fingerprints_is_kept_and_given_one(sims, tmp_path: Path, capsys) -> None:
    b, regions_b = sims["b"]
    rec = tmp_path / "rec.mcap"
    shutil.copy(b, rec)
    shutil.copy(b.with_suffix(".hcdb"), rec.with_suffix(".hcdb"))
    with sqlite3.connect(rec.with_suffix(".hcdb")) as c:  # as hcviz wrote stores before
        c.execute("DELETE FROM meta WHERE key='recording_fingerprint'")
    capsys.readouterr()
    assert main(["process", str(rec), "--out", str(tmp_path / "1")]) == 0
    assert _changed_lines(capsys.readouterr().err, rec) == []
    assert _summary(tmp_path / "1")["cached"] == 3 and _regions(tmp_path / "1") == regions_b
    with SQLiteStore.beside(rec, readonly=True) as store:
        assert Fingerprint.from_json(store.recording_fingerprint()) == fingerprint(rec)


def test_a_kth_folder_missing_a_cloud_is_perceived_again(sims, tmp_path: Path, capsys) -> None:
    from hcviz.recording.reader import RecordingReader
    from hcviz_testkit.kth_fixture import write_kth_rooms

    b, _ = sims["b"]
    root = tmp_path / "rooms"
    rooms = write_kth_rooms(RecordingReader(b).sweeps(), root)
    first = process_recording(root, Params(), progress=False)
    assert first.processed == 3 and not first.partial
    capsys.readouterr()
    (rooms[1].parent / "intermediate_cloud0003.pcd").unlink()
    again = process_recording(root, Params(), progress=False)
    lines = _changed_lines(capsys.readouterr().err, root)
    assert len(lines) == 1 and "(files/size" in lines[0], lines
    # every sweep perceived again, none from the cache; the missing cloud costs only its frame
    assert again.processed == 3 and again.skipped == 0 and not again.unreadable
    assert any("intermediate_cloud0003.pcd" in w for w in again.warnings), again.warnings
    with store_for(root, readonly=True) as store:
        assert store.done_sweep_ids(PHASH) == set(first.sweep_ids)


def test_fingerprints_of_files_and_folders(tmp_path: Path) -> None:
    f = tmp_path / "r.bag"
    f.write_bytes(os.urandom(1 << 20))
    old = fingerprint(f)
    assert old.kind == "file" and old.size == 1 << 20
    with open(f, "ab") as fh:
        fh.write(b"more")
    assert compare(old, fingerprint(f), f) == "grown"
    f.write_bytes(f.read_bytes()[: 1 << 20])  # back to what it was, rewritten (a new mtime)
    assert compare(old, fingerprint(f), f) == "same"
    f.write_bytes(b"x" + f.read_bytes()[1:])
    assert compare(old, fingerprint(f), f) == "changed"
    f.write_bytes(f.read_bytes()[:1000])
    assert compare(old, fingerprint(f), f) == "changed"
    # a large file is sampled, not read: a sparse 3 GiB file, its last byte (the footer) changed
    big = tmp_path / "big.mcap"
    with open(big, "wb") as fh:
        fh.truncate(3 << 30)
    before = fingerprint(big)
    with open(big, "r+b") as fh:
        fh.seek((3 << 30) - 1)
        fh.write(b"\x01")
    assert compare(before, fingerprint(big), big) == "changed"
    # a folder: its file list with sizes and mtimes, recursively
    d = tmp_path / "bag2"
    (d / "sub").mkdir(parents=True)
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (d / "sub" / "bag2_0.db3").write_bytes(b"data")
    old = fingerprint(d)
    assert (old.kind, old.files, old.size) == ("folder", 2, 4 + len("rosbag2_bagfile_information: {}\n"))
    (d / "sub" / "bag2_0.db3-wal").write_bytes(b"transient")  # SQLite's side files do not count
    assert compare(old, fingerprint(d), d) == "same"
    st = (d / "sub" / "bag2_0.db3").stat()
    os.utime(d / "sub" / "bag2_0.db3", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert compare(old, fingerprint(d), d) == "changed"
    assert Fingerprint.from_json(old.to_json()) == old and Fingerprint.from_json("{garbled") is None


def test_recording_the_fingerprint_is_compare_and_set(tmp_path: Path) -> None:
    with SQLiteStore(tmp_path / "s.hcdb") as one, SQLiteStore(tmp_path / "s.hcdb") as two:
        assert one.recording_fingerprint() is None
        assert one.record_fingerprint("x", expect=None) == 0
        # another process saw no fingerprint as well: it finds "x" recorded and does nothing
        assert two.record_fingerprint("y", expect=None, shelve_as="t") is None
        assert two.recording_fingerprint() == "x"


def test_postgis_a_replaced_recording_is_perceived_again(
    sims, postgis_url: str, tmp_path: Path, capsys
) -> None:
    from hcviz.memory.open import open_memory

    (a, regions_a), (b, regions_b) = sims["a"], sims["b"]
    rec, other = tmp_path / "rec.mcap", tmp_path / "other.mcap"
    shutil.copy(a, rec)
    shutil.copy(a, other)
    for r in (rec, other):
        assert main(["process", str(r), "--store", postgis_url, "--out", str(tmp_path / r.stem)]) == 0
    assert _regions(tmp_path / "rec") == regions_a
    shutil.copy(b, rec)
    capsys.readouterr()
    assert main(["process", str(rec), "--store", postgis_url, "--out", str(tmp_path / "2")]) == 0
    lines = _changed_lines(capsys.readouterr().err, rec)
    assert len(lines) == 1 and "the old observations (3 sweeps) are on the shelf" in lines[0], lines
    assert (_summary(tmp_path / "2")["processed"], _summary(tmp_path / "2")["cached"]) == (3, 0)
    assert _regions(tmp_path / "2") == regions_b
    with open_memory(postgis_url, rec) as mine, open_memory(postgis_url, other) as theirs:
        assert Fingerprint.from_json(mine.recording_fingerprint()) == fingerprint(rec)
        assert theirs.done_sweep_ids(PHASH) == {0, 1, 2}  # the other recording is left alone
        assert theirs.shelved(PHASH) == set() and mine.shelved(PHASH) == set()
        assert mine.record_fingerprint("stale", expect=None) is None
    import psycopg

    with psycopg.connect(postgis_url) as c:
        tags = c.execute("SELECT params_hash FROM hcviz.shelf").fetchall()
    assert tags == [(f"{PHASH}@{fingerprint(a).tag}",)] * 3
