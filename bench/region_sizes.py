"""Why regions are larger than the references (docs/results.md, "Presets"): per-region IoU breakdown
of the paper preset and the mean IoU of single changes. ``python bench/region_sizes.py REC [REC …]``."""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from hcviz.analysis.analyser import Analyser
from hcviz.params import Params
from hcviz.workflows.evaluate import load_truth, truth_reference_polygons
from hcviz.workflows.process import run_selection


def _with(p: Params, **kw: object) -> Params:
    return dataclasses.replace(p, reasoning=dataclasses.replace(p.reasoning, **kw))


def variants():
    """The paper preset, then one change at a time (tight shapes over the paper's other values)."""
    P = Params()
    yield "paper", P
    yield "paper tau_e=0", _with(P, tau_e=0.0)
    yield "paper tau_p=0.3", _with(P, tau_p=0.3)
    H = _with(P, shape="reach", clip_walls=True, clip_overlaps=True)
    for reach in (0.1, 0.2, 0.3, 0.5):
        for tp in (0.3, 1.0):
            yield f"reach {reach} tau_p {tp} clip", _with(H, reach=reach, tau_p=tp)
    yield "reach 0.2 tau_p 0.3 noclip", _with(P, shape="reach", reach=0.2, tau_p=0.3)
    yield "reach 0.2 tau_p 0.3 clip N=24", _with(H, reach=0.2, tau_p=0.3, unused_min_sweeps=24)
    yield "reach 0.2 tau_p 0.3 clip N=12", _with(H, reach=0.2, tau_p=0.3, unused_min_sweeps=12)


for rec in map(Path, sys.argv[1:]):
    refs = truth_reference_polygons(load_truth(rec.with_suffix(".truth.json")), "t")
    an = Analyser()
    run = run_selection(rec, _with(Params(), clip_walls=True), reference=refs, analyser=an, progress=False)
    print(f"== {rec.name}: {len(refs)} references, {len(run.sweep_ids)} sweeps")
    for name, p in variants():
        a = an.analyse(p, run.sweep_ids, refs)
        s = a.score
        ratio = [a.reasoning.regions[g].area / refs[r].area for g, r, _ in s.matches]
        print(
            f"{name:34s} gen {s.generated:3d} cov {s.reference_covered}/{s.reference} extra {s.extra:2d} "
            f"iou {s.mean_iou:.3f} area gen/ref median {np.median(ratio):.2f} "
            f"peaks w+n {a.peak_classes.within + a.peak_classes.near}/{len(a.peaks)} unused {len(a.reasoning.unused_regions)}"
        )
        if name == "paper":
            for g, r, iou in s.matches:
                reg = a.reasoning.regions[g]
                print(
                    f"   ref {r:2d} iou {iou:.2f} area gen {reg.area:5.2f} ref {refs[r].area:5.2f} chair clusters {len(reg.chair_clusters)} "
                    f"outside-ref {reg.polygon.difference(refs[r]).area:5.2f} missed {refs[r].difference(reg.polygon).area:4.2f}"
                )
