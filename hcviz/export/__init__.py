"""Results out: a run's regions, tables, chair clusters and density for the tools robotics users
look at everything else in (no viser here).

* ``foxglove``: a sidecar MCAP (``REC.hcviz.mcap``) of ``foxglove.SceneUpdate`` and
  ``nav_msgs/OccupancyGrid`` messages, on the recording's clock (:mod:`hcviz.export.foxglove`;
  needs ``hcviz[foxglove]``);
* ``rerun``: a ``.rrd`` with the same entities on a timeline (:mod:`hcviz.export.rerun`; needs
  ``hcviz[rerun]``);
* ``geojson``: regions.geojson, as ``hcviz process`` writes it;
* ``png``: a top-down figure of the map, the density and the regions (:mod:`hcviz.export.png`);
* ``nav2``: a folder with a Nav2 costmap-filter mask of the regions by kind on the recording's
  ``/map`` grid (``mask.pgm``, ``mask.yaml``) and ``regions.yaml`` (:mod:`hcviz.export.nav2`).

``hcviz export REC --format F --out PATH`` runs what ``process`` runs (cached), then
:func:`write_scene`; the app's Export panel calls :func:`export_app_state`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hcviz import outputs
from hcviz.errors import HcvizError
from hcviz.export.scene import Scene, Snapshot, build_scene

FORMATS = ("foxglove", "rerun", "geojson", "png", "nav2")
SUFFIXES = {
    "foxglove": ".hcviz.mcap",
    "rerun": ".hcviz.rrd",
    "geojson": ".regions.geojson",
    "png": ".regions.png",
    "nav2": ".nav2",
}
"""Default output beside the recording: ``REC`` + suffix (``REC.mcap`` → ``REC.hcviz.mcap``)."""

__all__ = [
    "FORMATS",
    "Scene",
    "Snapshot",
    "build_scene",
    "check_format",
    "export_app_state",
    "output_path",
    "write_scene",
]


def check_format(fmt: str) -> str:
    """The format, or one line naming the known ones."""
    f = str(fmt).strip().lower()
    if f not in FORMATS:
        raise HcvizError(f"--format: unknown format {fmt!r} (use {', '.join(FORMATS)})")
    return f


def _stem(recording: Path) -> Path:
    recording = Path(recording)
    return recording.with_suffix("") if recording.suffix in (".mcap", ".bag", ".db3") else recording


def _sidecar_ours(path: Path) -> bool:
    """A Foxglove sidecar MCAP that hcviz wrote (its ``hcviz`` metadata record)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            return any(
                m.name == "hcviz" and m.metadata.get("kind") == "hcviz-sidecar"
                for m in make_reader(fh).iter_metadata()
            )
    except Exception:  # noqa: BLE001 - not an MCAP, or a damaged one: not ours
        return False


def _rrd_ours(path: Path) -> bool:
    """A rerun .rrd that hcviz wrote (its recording id ``hcviz-export-…`` in the store info)."""
    head = outputs.head_bytes(path)
    return head.startswith(b"RRF") and b"hcviz-export-" in head


KINDS = {
    "foxglove": outputs.Output("a Foxglove sidecar MCAP", _sidecar_ours, suffixes=(".mcap",)),
    "rerun": outputs.Output("a rerun recording", _rrd_ours),
    "geojson": outputs.REGIONS,
    "png": outputs.PNG,
}
"""What each format writes, and how an export of it that hcviz wrote is told from any other file."""
_NAV2_YAML = outputs.Output(
    "a nav2 mask YAML", lambda p: outputs.head_bytes(p, 24).startswith(b"# hcviz region mask")
)
NAV2_FILES = {
    "mask.yaml": _NAV2_YAML,
    "mask.pgm": outputs.Output("a nav2 mask image", lambda p: _NAV2_YAML.ours(p.with_name("mask.yaml"))),
    "regions.yaml": outputs.Output(
        "a nav2 regions YAML", lambda p: outputs.head_bytes(p, 16).startswith(b"# hcviz regions")
    ),
}
"""What ``--format nav2`` writes into its folder."""


def output_path(recording: Path, fmt: str, out: Path | None, inputs: outputs.Inputs = ()) -> Path:
    """Where an export goes: ``out`` (a file path, or a folder to put the default name in), else
    beside the recording; checked before anything runs (:func:`hcviz.outputs.check_file`: never
    over the recording, a store, a truth file or a file that is not an export of this format
    hcviz wrote; the folder must exist and be writable). ``inputs``: the command's other input files."""
    fmt = check_format(fmt)
    default_name = _stem(Path(recording)).name + SUFFIXES[fmt]
    if out is None:
        path = _stem(Path(recording)).with_name(default_name)
    else:
        out = Path(out)
        path = out / default_name if out.is_dir() else out
    given = [(recording, "the recording"), *inputs]
    if fmt == "nav2":  # a folder of three files
        path = Path(out) if out is not None else _stem(Path(recording)).with_name(default_name)
        return outputs.check_folder(path, NAV2_FILES, inputs=given)
    return outputs.check_file(path, KINDS[fmt], inputs=given, create_folder=False)


def write_scene(scene: Scene, fmt: str, out: Path) -> dict[str, Any]:
    """Write ``scene`` in ``fmt`` at ``out``; returns what was written (``path`` and details)."""
    fmt = check_format(fmt)
    out = Path(out)
    try:
        if fmt == "foxglove":
            from hcviz.export.foxglove import write_foxglove

            return write_foxglove(scene, out)
        if fmt == "rerun":
            from hcviz.export.rerun import write_rerun

            return write_rerun(scene, out)
        if fmt == "png":
            from hcviz.export.png import write_png

            return write_png(scene, out)
        from hcviz.analysis import reasoning_to_geojson, write_geojson

        if fmt == "nav2":
            from hcviz.export.nav2 import write_nav2

            fc = reasoning_to_geojson(
                scene.final.reasoning, scene.viewpoints, scene.objects, scene.region_use
            )
            return write_nav2(fc, scene.occupancy, out)

        write_geojson(
            out,
            reasoning_to_geojson(scene.final.reasoning, scene.viewpoints, scene.objects, scene.region_use),
        )
        return {"path": str(out), "regions": len(scene.final.reasoning.regions)}
    except OSError as exc:
        raise HcvizError(f"{out}: cannot write the export ({exc.strerror or exc})") from None


def export_app_state(state: Any, fmt: str, *, over_time: bool = True) -> Path:
    """The app's Export panel: the current analysis (parameters, window) of an
    :class:`hcviz.app.state.AppState` in ``fmt``, into its export folder; returns the file."""
    fmt = check_format(fmt)
    a = state.analysis or state.recompute_now()
    rec = state.source.recording
    out_dir = Path(state.export_dir())
    out_dir.mkdir(parents=True, exist_ok=True)
    name = (_stem(Path(rec)).name if rec is not None else "hcviz") + SUFFIXES[fmt]
    occupancy = None
    try:
        occupancy = state.source.read_map() if hasattr(state.source, "read_map") else None
    except Exception:  # noqa: BLE001 - the map is only the PNG's background
        occupancy = None
    store = state.source.open_store()
    try:
        scene = build_scene(
            Path(rec) if rec is not None else Path("."),
            store,
            a.params,
            a.sweep_ids,
            state.index,
            final=a.analysis,
            over_time=over_time,
            occupancy=occupancy,
        )
    finally:
        close = getattr(store, "close", None)
        if close is not None:
            close()
    return Path(write_scene(scene, fmt, out_dir / name)["path"])
