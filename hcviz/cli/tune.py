"""`hcviz tune`: parameters fitted to the reference regions of recordings
(:mod:`hcviz.workflows.tune`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import tyro
from tyro.conf import Positional

from hcviz.cli.common import (
    check_ranges,
    check_selection,
    input_files,
    load_params,
)


def tune(
    recordings: Positional[list[Path]],
    out: Path,
    trials: int = 200,
    seed: int = 0,
    reference: list[Path] | None = None,
    params: Path | None = None,
    preset: Literal["paper", "hcviz"] | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    folds: int | None = None,
    holdout: list[Path] | None = None,
    extra_weight: float = 0.1,
    report_every: int | None = None,
    json_: Annotated[bool, tyro.conf.arg(name="json")] = False,
    detector: str | None = None,
) -> None:
    """Fit τe (and its reading), τp, DBSCAN ε and min samples, τd and the table rules to the
    reference regions of one or more recordings; write PARAMS.json (`process --params` reads it)
    with its provenance. Objective: mean IoU (one-to-one matching) minus a penalty per extra
    region, every reference region covered as a constraint; optuna's TPE sampler, seeded.
    Perception runs once per recording (cached in its store); each trial re-runs only the
    reasoning. With several recordings, k-fold cross-validation across them (leave-one-out by
    default) gives out-of-sample scores beside the in-sample ones.

    Args:
        recordings: The recordings to fit on.
        out: The parameter file to write (JSON).
        trials: Trials of the search (per fold, and for the final fit).
        seed: Seed of the sampler (same seed, same result).
        reference: Reference regions (GeoJSON), one per recording in order; default: each
            recording's truth file.
        params: Start from this parameter file (its perception and unsearched values are kept).
        preset: `paper` (the paper's method, bit for bit; the default) or `hcviz` (tighter, usage-pruned regions, docs/results.md); replaces the params file's `preset`, whose sections apply over its values.
        window: T0,T1 — ISO 8601 times or seconds from the recording's start.
        sweeps: N sweeps chosen the paper's way, per recording.
        folds: Cross-validation folds (default: one per recording, leave-one-out).
        holdout: Recordings scored with the defaults and the fitted values, never fitted on
            (reference regions from their truth files).
        extra_weight: Objective penalty per extra region, per reference region.
        report_every: Print the best score every N trials (default: trials / 10).
        json_: Print one JSON object (the scores and the fitted values).
        detector: `auto` (default: the built-in model for hcviz's simulator recordings, the best pulled COCO model for real data), `builtin`, a pulled model's NAME or `onnx:PATH`.
    """
    from hcviz.io_util import dumps_json
    from hcviz.outputs import PARAMS, check_file
    from hcviz.workflows.tune import format_result, open_cases, progress_printer, tune_cases

    base = load_params(params, detector, preset=preset)
    check_selection(window, sweeps)
    check_ranges(trials=trials, seed=seed, folds=folds, extra_weight=extra_weight, report_every=report_every)
    given = input_files(
        recording=recordings, reference=reference, holdout_recording=holdout, parameter_file=params
    )
    check_file(out, PARAMS, inputs=given)
    every = report_every or max(1, trials // 10)
    with open_cases(recordings, base, references=reference, window=window, sweeps=sweeps) as (cases, sources):
        with open_cases(holdout or [], base, window=window, sweeps=sweeps) as (held, held_sources):
            result = tune_cases(
                cases,
                base=base,
                trials=trials,
                seed=seed,
                folds=folds,
                extra_weight=extra_weight,
                holdout=held,
                progress=progress_printer(every),
            )
    result.sources, result.holdout_sources = sources, held_sources
    result.fit.params.to_json(out, provenance=result.provenance())
    if json_:
        print(dumps_json({**result.to_dict(), "out": str(out)}, indent=2))
    else:
        print(format_result(result))
        print(f"parameters written to {out}")


# --------------------------------------------------------------------------------------------
# hcviz models: pretrained COCO detectors by name
