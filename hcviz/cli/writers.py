"""A run's result files: DIR/regions.geojson, DIR/profiles.csv and DIR/summary.json."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def write_outputs(out: Path, recording: Any, params: Any, run: Any) -> None:
    """DIR/regions.geojson, DIR/profiles.csv and DIR/summary.json of a run (:func:`write_region_files`)."""
    report = run.report
    params = getattr(run, "params", None) or params  # the detector made concrete for the recording
    head = {
        "recording": str(recording),
        "selected_sweeps": run.sweep_ids,
        "processed": report.processed,
        "cached": report.skipped,
        "error": report.error,
        "unreadable_sweeps": report.unreadable,
        "detector": _detector_summary(getattr(report, "detector", None), params),
    }
    write_region_files(
        out, head, params, run.analysis, getattr(run, "viewpoints", None), getattr(run, "profiles", None)
    )


def _detector_summary(choice: Any, params: Any) -> dict[str, Any]:
    """``summary.json``'s ``detector``: the spec that ran, as asked, why, and its identity."""
    from hcviz.perception.detector.plugins import detector_identity_for, extra_classes_for

    pp = params.perception
    spec = pp.detector
    out = choice.to_dict() if choice is not None else {"spec": spec, "requested": spec, "reason": "as asked"}
    out["identity"] = detector_identity_for(spec, pp.detector_classes, extra_classes_for(pp))
    return out


def write_region_files(
    out: Path, head: dict[str, Any], params: Any, analysis: Any, viewpoints: Any, profiles: Any
) -> None:
    """DIR/regions.geojson (each region with its best viewpoints), DIR/profiles.csv (when
    ``profiles``) and DIR/summary.json (``head``, the analysis' summary, the profiles' and
    viewpoints' summaries, the parameters), each written atomically."""
    from hcviz.analysis import reasoning_to_geojson, write_geojson
    from hcviz.io_util import atomic_write_text, dumps_json

    out.mkdir(parents=True, exist_ok=True)
    # each region's best viewpoints (an empty list per region when the recording has no map)
    vps = (viewpoints.by_region() if viewpoints is not None else {}) if params.viewpoints.enabled else None
    from hcviz.analysis.objects import objects_by_region, office_objects
    from hcviz.analysis.occupancy import occupancy_evidence

    objects = objects_by_region(office_objects(analysis.observations), analysis.reasoning.regions)
    fc = reasoning_to_geojson(analysis.reasoning, vps, objects, occupancy_evidence(profiles))
    write_geojson(out / "regions.geojson", fc)
    if profiles is not None:
        atomic_write_text(out / "profiles.csv", profiles.to_csv())
    summary = {
        **head,
        **analysis.summary,
        "objects": {
            "in_regions": sum(len(v) for k, v in objects.items() if k),
            "outside_regions": [o.to_dict() for o in objects[""]],
        },
        **({"profiles": profiles.summary()} if profiles is not None else {}),
        "params": params.to_dict(),
    }
    if viewpoints is not None:
        vp = viewpoints.to_dict()
        summary["viewpoints"] = {k: vp[k] for k in ("cover", "covered_fraction", "notes")}
    atomic_write_text(out / "summary.json", dumps_json(summary, indent=2))
