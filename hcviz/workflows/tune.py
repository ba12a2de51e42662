"""`hcviz tune`: parameters fitted to the reference regions of recordings.

Each recording's selected sweeps go through perception once (cached in its store, as
``hcviz process`` does); its reference regions are a ``--reference`` GeoJSON, else the truth
file's (as ``hcviz evaluate``). The search itself is :mod:`hcviz.analysis.tuning`. The result is
a parameter file (``hcviz process --params`` reads it) with a ``provenance`` block: the
recordings, references, trials, seed and the scores before (defaults) and after, in-sample,
cross-validated and on held-out recordings.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hcviz.analysis.analyser import Analyser
from hcviz.analysis.tuning import (
    DEFAULT_EXTRA_WEIGHT,
    DEFAULT_TRIALS,
    Case,
    CrossValidation,
    Fit,
    Score,
    TrialReport,
    cross_validate,
    fit,
    score_params,
    space_for,
)
from hcviz.errors import HcvizError
from hcviz.params import Params


@dataclass
class Source:
    """Where one case came from (for the provenance)."""

    recording: str
    reference: str
    """The reference file, or ``truth:PATH`` for the truth file's reference regions."""
    references: int
    sweeps: list[int]


def _references(recording: Path, reference: Path | None) -> tuple[list[Any], str]:
    from hcviz.analysis import read_regions_geojson
    from hcviz.workflows.evaluate import load_truth, truth_reference_polygons

    if reference is not None:
        notes: list[str] = []
        polys = [p for _, p in read_regions_geojson(reference, notes=notes)]
        for text in notes:
            print(f"hcviz: warning: {text}", file=sys.stderr)
        return polys, str(reference)
    truth = recording.with_suffix(".truth.json")
    if not truth.exists():
        raise HcvizError(f"{recording}: no reference regions (give --reference, or a {truth.name} beside it)")
    return truth_reference_polygons(load_truth(truth), str(truth)), f"truth:{truth}"


@contextlib.contextmanager
def open_cases(
    recordings: Sequence[Path],
    params: Params,
    *,
    references: Sequence[Path | None] | None = None,
    window: str | None = None,
    sweeps: int | None = None,
    progress: bool = True,
) -> Iterator[tuple[list[Case], list[Source]]]:
    """The cases of ``recordings`` (perception run into each store first, cached), their stores
    open while the block runs. ``references``: one GeoJSON per recording (None: the truth file's)."""
    from hcviz.workflows.process import run_selection, store_for

    refs = list(references) if references is not None else [None] * len(recordings)
    if len(refs) != len(recordings):
        raise HcvizError(
            f"tune: {len(refs)} --reference files for {len(recordings)} recordings (give one per recording, in order)"
        )
    cases: list[Case] = []
    sources: list[Source] = []
    try:
        for rec, ref in zip(recordings, refs):
            rec = Path(rec)
            polys, ref_name = _references(rec, ref)
            analyser = Analyser()
            run = run_selection(
                rec,
                params,
                window=window,
                sweeps=sweeps,
                reference=polys,
                progress=progress,
                analyser=analyser,
            )
            ids = run.analysis.sweep_ids
            cases.append(Case(str(rec), store_for(rec), ids, polys, analyser))
            sources.append(Source(str(rec), ref_name, len(polys), ids))
        yield cases, sources
    finally:
        for c in cases:
            c.store.close()


@dataclass
class TuneResult:
    """What `hcviz tune` found."""

    fit: Fit
    """Fitted on every recording given."""
    cross_validation: CrossValidation | None
    holdout_defaults: Score | None = None
    holdout_fitted: Score | None = None
    sources: list[Source] = field(default_factory=list)
    holdout_sources: list[Source] = field(default_factory=list)
    extra_weight: float = DEFAULT_EXTRA_WEIGHT

    def provenance(self) -> dict[str, Any]:
        """The parameter file's provenance block."""
        out: dict[str, Any] = {
            "tool": "hcviz tune",
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "recordings": [_source_dict(s) for s in self.sources],
            "trials": self.fit.trials,
            "seed": self.fit.seed,
            "objective": (
                f"mean IoU (one-to-one) - {self.extra_weight} x extra regions per reference region; "
                "constraint: every reference region covered"
            ),
            "space": {
                d.key: list(d.choices) if d.kind == "choice" else [d.low, d.high]
                for d in space_for(self.fit.params)
            },
            "preset": self.fit.params.preset,
            "fitted": self.fit.values,
            "scores": self.scores(),
        }
        if self.holdout_sources:
            out["holdout"] = [_source_dict(s) for s in self.holdout_sources]
        return out

    def scores(self) -> dict[str, Any]:
        """Before (defaults) and after, in-sample, cross-validated and held out."""
        out: dict[str, Any] = {
            "in_sample": {"defaults": self.fit.defaults.to_dict(), "fitted": self.fit.score.to_dict()},
        }
        if self.cross_validation is not None:
            cv = self.cross_validation
            out["cross_validation"] = {
                "defaults": cv.defaults.to_dict(),
                "fitted": cv.out_of_sample.to_dict(),
                "folds": [f.to_dict() for f in cv.folds],
            }
        if self.holdout_fitted is not None and self.holdout_defaults is not None:
            out["holdout"] = {
                "defaults": self.holdout_defaults.to_dict(),
                "fitted": self.holdout_fitted.to_dict(),
            }
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.fit.to_dict(),
            "scores": self.scores(),
            "recordings": [_source_dict(s) for s in self.sources],
        }


def _source_dict(s: Source) -> dict[str, Any]:
    return {
        "recording": s.recording,
        "reference": s.reference,
        "references": s.references,
        "sweeps": s.sweeps,
    }


def tune_cases(
    cases: Sequence[Case],
    *,
    base: Params,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    folds: int | None = None,
    extra_weight: float = DEFAULT_EXTRA_WEIGHT,
    holdout: Sequence[Case] = (),
    progress: Callable[[str, TrialReport], None] | None = None,
) -> TuneResult:
    """Cross-validate (with two or more cases), then fit on every case and score the held-out ones."""

    def on(stage: str) -> Callable[[TrialReport], None]:
        return lambda r: progress(stage, r) if progress is not None else None

    cv = None
    if len(cases) >= 2:
        cv = cross_validate(
            cases,
            folds=folds,
            base=base,
            trials=trials,
            seed=seed,
            extra_weight=extra_weight,
            progress=lambda f, k, r: on(f"fold {f + 1}/{k}")(r),
        )
    fitted = fit(cases, base=base, trials=trials, seed=seed, extra_weight=extra_weight, progress=on("all"))
    result = TuneResult(fitted, cv, extra_weight=extra_weight)
    if holdout:
        result.holdout_defaults = score_params(holdout, base, extra_weight)
        result.holdout_fitted = score_params(holdout, fitted.params, extra_weight)
    return result


def progress_printer(every: int, stream: Any = None) -> Callable[[str, TrialReport], None]:
    """Print one line per ``every`` trials (and the last) with the best score so far."""

    def show(stage: str, r: TrialReport) -> None:
        if r.trial % every and r.trial != r.trials:
            return
        b = r.best
        print(
            f"tune {stage}: trial {r.trial}/{r.trials}  best: mean IoU {b.mean_iou:.3f}, "
            f"{b.covered}/{b.reference} covered, {b.extra} extra, objective {b.objective:.3f}  "
            f"({r.trial_seconds * 1e3:.1f} ms/trial)",
            file=stream or sys.stderr,
            flush=True,
        )

    return show


def format_result(result: TuneResult) -> str:
    """The before/after table `hcviz tune` prints."""

    def row(what: str, s: Score) -> str:
        return f"{what:<34} {s.mean_iou:8.3f} {s.covered:4d}/{s.reference:<4d} {s.coverage:8.2f} {s.extra:6d}"

    lines = [f"{'':<34} {'mean IoU':>8} {'covered':>9} {'coverage':>8} {'extra':>6}"]
    f = result.fit
    lines += [row("in-sample, defaults", f.defaults), row("in-sample, fitted", f.score)]
    if result.cross_validation is not None:
        cv = result.cross_validation
        lines += [
            row(f"cross-validated ({len(cv.folds)} folds), defaults", cv.defaults),
            row(f"cross-validated ({len(cv.folds)} folds), fitted", cv.out_of_sample),
        ]
    if result.holdout_fitted is not None and result.holdout_defaults is not None:
        lines += [
            row("held out, defaults", result.holdout_defaults),
            row("held out, fitted", result.holdout_fitted),
        ]
    lines.append("fitted: " + ", ".join(f"{k}={_short(v)}" for k, v in f.values.items()))
    ts = sorted(f.trial_seconds)
    if ts:
        lines.append(
            f"{f.trials} trials, best #{f.best_trial}; {ts[len(ts) // 2] * 1e3:.1f} ms per trial (median)"
        )
    return "\n".join(lines)


def _short(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)
