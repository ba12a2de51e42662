"""What a recording says about where it came from: the ``hcviz`` metadata record of an MCAP.

hcviz's writer (:class:`~hcviz.recording.writer.RecordingWriter`) puts one ``hcviz`` metadata
record at the start of every file; the office simulator's says ``source: simulator``. The record is
read from the summary when the file has one, else by reading records from the start (a file still
being written has no summary yet). Nothing here trusts a file's name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

SCAN_RECORDS = 4096
"""Records read from the start of a file without a summary before giving up on the metadata."""


def hcviz_metadata(path: str | os.PathLike[str]) -> dict[str, str] | None:
    """The ``hcviz`` metadata record of an MCAP file (None for anything else: a folder, a bag, a
    URL, another writer's MCAP, an unreadable file). Never raises."""
    try:
        p = Path(path)
        if not p.is_file():
            return None
        with p.open("rb") as fh:
            if fh.read(8) != b"\x89MCAP0\r\n":
                return None
            fh.seek(0)
            from mcap.reader import make_reader

            try:
                reader = make_reader(fh)
                summary = reader.get_summary()
            except Exception:  # noqa: BLE001 - no summary yet (growing) or damaged: scan the start
                summary = None
            if summary is not None:
                fh.seek(0)
                for record in make_reader(fh).iter_metadata():
                    if record.name == "hcviz":
                        return dict(record.metadata)
                return None
            fh.seek(0)
            return _scan_start(fh)
    except Exception:  # noqa: BLE001 - provenance is a hint: unreadable means 'unknown'
        return None


def _scan_start(fh: BinaryIO) -> dict[str, str] | None:
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    try:
        for i, record in enumerate(StreamReader(fh, skip_magic=False).records):
            if isinstance(record, Metadata) and record.name == "hcviz":
                return dict(record.metadata)
            if i >= SCAN_RECORDS:
                break
    except Exception:  # noqa: BLE001 - a file that ends mid-record (still being written)
        return None
    return None


def written_by_simulator(path: str | os.PathLike[str]) -> bool:
    """Whether a recording is one of hcviz's office simulator: its ``hcviz`` record says
    ``source: simulator`` (or, written before that entry existed, it is hcviz's own recording format
    with the simulator's encodings and no source). A ROS bag, a rosbag2 folder, another writer's
    MCAP, KTH rooms, a stream recorded by ``record-stream`` and photos are not."""
    from hcviz.recording.writer import SIMULATOR_SOURCE

    meta = hcviz_metadata(path)
    if not meta:
        return False
    if "source" in meta:
        return meta["source"] == SIMULATOR_SOURCE
    return meta.get("format") == "hcviz-recording" and "color_encoding" in meta
