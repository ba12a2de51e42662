"""Many recordings, one memory: perception of each into the shared (PostGIS) memory, then the
regions of each floor from every robot's observations of it (``process REC REC … --store
postgresql://…``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hcviz.analysis.analyser import Analyser, Analysis
from hcviz.params import Params, with_topics
from hcviz.workflows.floor import FloorReader
from hcviz.workflows.process import ProcessReport, choose_detector_for, process_recording
from hcviz.workflows.viewpoints import run_viewpoints

__all__ = ["FloorResult", "expand_recordings", "process_fleet"]


def expand_recordings(paths: Sequence[Path]) -> list[Path]:
    """The recordings a ``process`` command names: each path, or the ``*.mcap`` files of a folder
    that is not itself a recording (no rosbag2 ``metadata.yaml``, no KTH ``room.xml`` inside; a
    folder with none of these stays itself, and opening it says why it is not a recording)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.rglob("room.xml")):
            found = sorted(p.glob("*.mcap"))
            # a folder of no recordings is given to the reader, which says what it is not
            out.extend(found or [p])
        else:
            out.append(p)
    return out


@dataclass
class FloorResult:
    """The regions of one floor from every robot's and recording's observations in the memory."""

    floor: str
    recordings: list[tuple[str, str, str]]
    """(recording, robot, floor) of the memory's recordings on this floor."""
    analysis: Analysis
    profiles: Any = None
    """The regions' occupancy profiles (``hcviz.analysis.profiles.Profiles``)."""
    viewpoints: Any = None
    """Where to watch each region from (``ViewpointResult``; None without a map)."""


def process_fleet(
    recordings: Sequence[Path],
    params: Params,
    url: str,
    *,
    robot: str | None = None,
    floor: str | None = None,
    progress: bool = True,
    detector: Any = None,
    topics: str | None = None,
) -> tuple[list[ProcessReport], list[FloorResult]]:
    """Perception of every recording into the PostGIS memory at ``url`` (rows keyed by the
    recording, ``robot`` — default ``robot`` — and ``floor`` — default the recording's map frame),
    then the regions of each floor touched from all observations of that floor in the memory
    (every robot and recording stored there, made with these perception parameters)."""
    from hcviz.memory.open import open_memory
    from hcviz.memory.postgis import DEFAULT_FLOOR, PostGISStore
    from hcviz.recording.open import open_recording

    params = with_topics(params, topics)
    if recordings:  # one detector for the fleet (a floor's regions read one perception's rows)
        params, _choice = choose_detector_for(params, recordings[0])
    reports: list[ProcessReport] = []
    floors: list[str] = []
    for rec in recordings:
        reader = open_recording(Path(rec), topics=params.perception.topics or None)
        rec_floor = floor or str(getattr(reader, "map_frame", "") or DEFAULT_FLOOR)
        store = open_memory(url, rec, robot=robot, floor=rec_floor)
        try:
            reports.append(
                process_recording(
                    Path(rec), params, progress=progress, detector=detector, reader=reader, store=store
                )
            )
            stored_floor = getattr(store, "floor", rec_floor)
        finally:
            store.close()
        if stored_floor not in floors:
            floors.append(stored_floor)
    from hcviz.analysis.profiles import region_profiles

    results = []
    for f in floors:
        with PostGISStore(url, floor=f, readonly=True) as view:
            analysis = Analyser(view).analyse(params)
            profiles = region_profiles(view, analysis, params.profiles)
            result = FloorResult(f, view.recordings(), analysis, profiles)
        floor_reader = FloorReader(url, f, topics=params.perception.topics or None)
        index = floor_reader.sweep_index()
        result.viewpoints = run_viewpoints(floor_reader, index, floor_reader.read_map(), analysis, params)
        results.append(result)
    return reports, results
