"""Parameters fitted to reference regions (`hcviz tune`, the app's "Fit to my references").

A *case* is one recording's stored observations (a window or subset of its sweeps) with the
reference regions drawn for it. Perception has already run into the store; every trial of the
search runs only the reasoning stages of a cached :class:`~hcviz.analysis.analyser.Analyser`
(tables, chairs, regions, score: the query, the verification and the density stay cached), so a
trial costs milliseconds.

The search (:func:`fit`) is an optuna study with a seeded TPE sampler over :data:`SPACE` (τe and
its reading, τp, DBSCAN ε and min samples, τd, the table rules; under the hcviz preset
:data:`HCVIZ_SPACE`), the defaults enqueued as trial 0.
Its objective (:func:`score_params`) is, over the cases:

* **mean IoU** of the one-to-one matching of :func:`hcviz.analysis.scoring.score_regions`
  (mean over the cases of each case's mean IoU over its matched pairs),
* minus ``extra_weight`` × the extra regions per reference region (mean over the cases),

under the **constraint** that every reference region is covered (optuna's ``constraints_func``:
the number of uncovered references must be 0). The best trial is the feasible one with the highest
objective; when no trial covers every reference, the one with the fewest uncovered, then the
highest objective.

:func:`cross_validate` guards against fitting noise: k folds over the cases (leave-one-out by
default), each fitted on the other folds and scored on its own, so that every case gets an
out-of-sample score from parameters that never saw it.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from shapely.geometry import Polygon

from hcviz.analysis.analyser import Analyser, Analysis
from hcviz.analysis.scoring import RegionScore
from hcviz.errors import HcvizError
from hcviz.memory.store import Store
from hcviz.params import Params, ParamValue

DEFAULT_TRIALS = 200
DEFAULT_EXTRA_WEIGHT = 0.1
"""Objective penalty per extra region, per reference region of the case."""


@dataclass(frozen=True)
class Dim:
    """One searched parameter: ``section.name`` and its range (or choices)."""

    key: str
    low: float = 0.0
    high: float = 1.0
    kind: str = "float"
    """``float``, ``int`` or ``choice``."""
    choices: tuple[str, ...] = ()

    @property
    def section(self) -> str:
        return self.key.split(".")[0]

    @property
    def name(self) -> str:
        return self.key.split(".")[1]


SPACE: tuple[Dim, ...] = (
    Dim("reasoning.tau_e_mode", kind="choice", choices=("scale", "buffer")),
    Dim("reasoning.tau_e", 0.0, 0.5),
    Dim("reasoning.tau_p", 0.0, 2.5),
    Dim("reasoning.dbscan_eps", 0.2, 1.5),
    Dim("reasoning.dbscan_min_samples", 1, 8, kind="int"),
    Dim("reasoning.tau_d", 0.1, 1.0),
    Dim("table_rules.max_normal_angle_deg", 3.0, 30.0),
    Dim("table_rules.min_height", 0.3, 0.8),
    Dim("table_rules.max_height", 0.85, 1.5),
    Dim("table_rules.min_area", 0.05, 1.0),
)
"""What the search varies, and over which ranges (the paper's defaults lie inside each)."""
HCVIZ_SPACE: tuple[Dim, ...] = (
    Dim("reasoning.reach", 0.0, 1.0),
    *(d for d in SPACE if d.key != "reasoning.tau_e_mode"),
    Dim("reasoning.unused_min_sweeps", 0, 48, kind="int"),
)
"""The search under ``--preset hcviz``: the tight shape's margin and the usage evidence instead of
τe's reading (τe still sets the initial regions the association measures τp between)."""


def space_for(base: Params) -> tuple[Dim, ...]:
    """The space searched from ``base``: :data:`HCVIZ_SPACE` for the hcviz preset, else :data:`SPACE`."""
    return HCVIZ_SPACE if base.preset == "hcviz" else SPACE


def params_with(base: Params, values: Mapping[str, ParamValue]) -> Params:
    """``base`` with ``{"section.name": value}`` replaced (validated by the dataclasses)."""
    sections: dict[str, dict[str, ParamValue]] = {}
    for key, value in values.items():
        section, name = key.split(".")
        sections.setdefault(section, {})[name] = value
    return dataclasses.replace(
        base, **{s: dataclasses.replace(getattr(base, s), **kv) for s, kv in sections.items()}
    )


def space_values(params: Params, space: Sequence[Dim] = SPACE) -> dict[str, ParamValue]:
    """The searched parameters' values in ``params``."""
    return {d.key: getattr(getattr(params, d.section), d.name) for d in space}


@dataclass
class Case:
    """One recording's (or window's) stored observations and its reference regions.

    ``store`` must be usable from the thread that scores the case (SQLite connections are
    per thread); it is read only on the first analysis, later trials hit the analyser's caches.
    """

    name: str
    store: Store
    sweep_ids: list[int]
    reference: list[Polygon]
    analyser: Analyser = field(default_factory=Analyser, repr=False)

    def analyse(self, params: Params) -> Analysis:
        """The analysis of this case under ``params`` (reasoning re-runs, the rest is cached)."""
        return self.analyser.analyse(params, self.sweep_ids, self.reference, store=self.store)


@dataclass(frozen=True)
class CaseScore:
    """One case scored under one parameter set."""

    name: str
    mean_iou: float
    reference: int
    covered: int
    generated: int
    extra: int

    @property
    def coverage(self) -> float:
        return self.covered / self.reference if self.reference else 1.0

    def to_dict(self) -> dict[str, object]:
        return {**dataclasses.asdict(self), "coverage": self.coverage}


@dataclass(frozen=True)
class Score:
    """Cases scored under one parameter set, and the search's objective over them."""

    cases: tuple[CaseScore, ...]
    extra_weight: float = DEFAULT_EXTRA_WEIGHT

    @property
    def mean_iou(self) -> float:
        return float(np.mean([c.mean_iou for c in self.cases])) if self.cases else 0.0

    @property
    def reference(self) -> int:
        return sum(c.reference for c in self.cases)

    @property
    def covered(self) -> int:
        return sum(c.covered for c in self.cases)

    @property
    def uncovered(self) -> int:
        return self.reference - self.covered

    @property
    def extra(self) -> int:
        return sum(c.extra for c in self.cases)

    @property
    def coverage(self) -> float:
        """Covered reference regions over all reference regions (pooled over the cases)."""
        return self.covered / self.reference if self.reference else 1.0

    @property
    def objective(self) -> float:
        """Mean IoU minus ``extra_weight`` × the mean extra regions per reference region."""
        if not self.cases:
            return 0.0
        extra = np.mean([c.extra / max(c.reference, 1) for c in self.cases])
        return float(self.mean_iou - self.extra_weight * extra)

    def rank(self) -> tuple[int, float]:
        """Higher is better: every reference covered first, then the objective."""
        return (-self.uncovered, self.objective)

    def to_dict(self) -> dict[str, object]:
        return {
            "mean_iou": self.mean_iou,
            "coverage": self.coverage,
            "reference": self.reference,
            "covered": self.covered,
            "extra": self.extra,
            "objective": self.objective,
            "cases": [c.to_dict() for c in self.cases],
        }


def score_case(case: Case, params: Params) -> CaseScore:
    """``case`` under ``params``: its regions matched one-to-one to its references."""
    a = case.analyse(params)
    s = cast("RegionScore", a.score)  # a case has references: always scored
    return CaseScore(
        name=case.name,
        mean_iou=float(s.mean_iou),
        reference=int(s.reference),
        covered=int(s.reference_covered),
        generated=int(s.generated),
        extra=int(s.extra),
    )


def score_params(cases: Sequence[Case], params: Params, extra_weight: float = DEFAULT_EXTRA_WEIGHT) -> Score:
    """Every case under ``params``, with the objective the search maximises."""
    return Score(tuple(score_case(c, params) for c in cases), extra_weight)


@dataclass(frozen=True)
class TrialReport:
    """Progress of a search, after each trial."""

    trial: int
    """Trials done (1-based)."""
    trials: int
    best: Score
    best_values: dict[str, ParamValue]
    trial_seconds: float
    """Seconds the last trial's scoring took (the cached reasoning of every case)."""


Progress = Callable[[TrialReport], None]


@dataclass
class Fit:
    """The result of one search."""

    params: Params
    """The best trial's parameters (``base`` with the searched ones replaced)."""
    values: dict[str, ParamValue]
    """The searched parameters' fitted values."""
    score: Score
    """The fitted parameters on the cases they were fitted on (in-sample)."""
    defaults: Score
    """``base`` on the same cases."""
    trials: int
    seed: int
    best_trial: int
    trial_seconds: list[float] = field(repr=False, default_factory=list)
    """Per trial: the seconds its scoring took (optuna's sampling excluded)."""
    seconds: float = 0.0
    """Wall time of the whole search (sampling included)."""
    history: list[float] = field(repr=False, default_factory=list)
    """Per trial: its objective, in order."""

    def to_dict(self) -> dict[str, object]:
        ts = np.asarray(self.trial_seconds)
        return {
            "values": self.values,
            "in_sample": self.score.to_dict(),
            "defaults": self.defaults.to_dict(),
            "trials": self.trials,
            "seed": self.seed,
            "best_trial": self.best_trial,
            "seconds": self.seconds,
            "trial_ms": {
                "median": float(np.median(ts) * 1e3) if len(ts) else None,
                "max": float(ts.max() * 1e3) if len(ts) else None,
            },
        }


def _suggest(trial: Any, space: Sequence[Dim]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for d in space:
        if d.kind == "choice":
            out[d.key] = trial.suggest_categorical(d.key, list(d.choices))
        elif d.kind == "int":
            out[d.key] = trial.suggest_int(d.key, int(d.low), int(d.high))
        else:
            out[d.key] = trial.suggest_float(d.key, float(d.low), float(d.high))
    return out


def _start_values(base: Params, space: Sequence[Dim]) -> dict[str, Any]:
    """``base``'s values, clipped into the space (trial 0 of every search)."""
    out: dict[str, Any] = {}
    for key, value in space_values(base, space).items():
        d = next(x for x in space if x.key == key)
        if d.kind == "choice":
            out[key] = value if value in d.choices else d.choices[0]
        else:
            out[key] = type(value)(min(max(value, d.low), d.high))
    return out


def one_factor_design(
    start: Mapping[str, ParamValue], space: Sequence[Dim], points: int = 5
) -> list[dict[str, ParamValue]]:
    """Trials that each move one parameter of ``start`` to one of ``points`` values spread over its
    range (every choice, every integer up to ``points`` + 2 of them): enqueued after ``start``, they
    give the sampler each parameter's effect near the start before it models the good region."""
    out: list[dict[str, ParamValue]] = []
    for d in space:
        if d.kind == "choice":
            values: list[ParamValue] = list(d.choices)
        elif d.kind == "int":
            values = [
                int(v)
                for v in np.unique(
                    np.round(np.linspace(d.low, d.high, min(points + 2, int(d.high - d.low) + 1)))
                )
            ]
        else:
            values = [float(d.low + (d.high - d.low) * (i + 0.5) / points) for i in range(points)]
        out += [{**start, d.key: v} for v in values if v != start[d.key]]
    return out


def fit(
    cases: Sequence[Case],
    *,
    base: Params | None = None,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    extra_weight: float = DEFAULT_EXTRA_WEIGHT,
    space: Sequence[Dim] | None = None,
    progress: Progress | None = None,
    stop: Callable[[], bool] | None = None,
) -> Fit:
    """Search ``space`` for the parameters that best fit the cases' reference regions.

    ``base``: the parameters the search starts from (trial 0) and that keep every unsearched
    field (default: the paper's). The next trials move one parameter of ``base`` at a time
    (:func:`one_factor_design`, about 45 trials); the rest are the TPE sampler's (multivariate).
    Reproducible: same cases, base, trials and seed → same result.
    ``progress`` is called after every trial; ``stop()`` returning True ends the search early.
    """
    try:
        import optuna
    except ImportError:
        raise HcvizError("tune: needs optuna (pip install 'hcviz[tune]')") from None

    if not cases:
        raise HcvizError("tune: no recording to fit on")
    if trials < 1:
        raise HcvizError(f"tune: --trials must be >= 1 (got {trials})")
    for c in cases:
        if not c.reference:
            raise HcvizError(f"{c.name}: no reference regions to fit to")
    base = base or Params()
    space = space_for(base) if space is None else space
    defaults = score_params(cases, base, extra_weight)
    scores: dict[int, Score] = {}
    trial_seconds: list[float] = []
    best: list[Any] = [None]  # (rank, number, score, values)

    def objective(trial: Any) -> float:
        values = _suggest(trial, space)
        t = time.perf_counter()
        s = score_params(cases, params_with(base, values), extra_weight)
        trial_seconds.append(time.perf_counter() - t)
        scores[trial.number] = s
        trial.set_constraint("uncovered", float(s.uncovered))  # feasible when 0: every reference covered
        key = s.rank()
        if best[0] is None or key > best[0][0]:
            best[0] = (key, trial.number, s, values)
        if progress is not None:
            progress(TrialReport(len(scores), trials, best[0][2], best[0][3], trial_seconds[-1]))
        return s.objective

    def stopper(study: Any, _trial: Any) -> None:
        if stop is not None and stop():
            study.stop()

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    started = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True)
        study = optuna.create_study(direction="maximize", sampler=sampler)
        start = _start_values(base, space)
        for values in [start, *one_factor_design(start, space)][:trials]:
            study.enqueue_trial(values)
        study.optimize(objective, n_trials=trials, callbacks=[stopper], gc_after_trial=False)
    _, number, score, values = best[0]
    return Fit(
        params=params_with(base, values),
        values=values,
        score=score,
        defaults=defaults,
        trials=len(scores),
        seed=seed,
        best_trial=number,
        trial_seconds=trial_seconds,
        seconds=time.perf_counter() - started,
        history=[scores[i].objective for i in sorted(scores)],
    )


def fold_indices(n: int, folds: int | None = None) -> list[list[int]]:
    """The held-out case indices of each fold: ``folds`` folds over ``n`` cases (leave-one-out
    when None), case ``i`` in fold ``i % folds``."""
    k = n if folds is None else int(folds)
    if n < 2:
        raise HcvizError("tune: cross-validation needs at least 2 recordings")
    if not 2 <= k <= n:
        raise HcvizError(f"tune: --folds must be between 2 and the number of recordings ({n}), got {k}")
    return [list(range(i, n, k)) for i in range(k)]


@dataclass
class Fold:
    """One fold: fitted on ``fit_names``, scored on ``scored_names`` (never among them)."""

    fit_names: list[str]
    scored_names: list[str]
    fit: Fit
    out_of_sample: Score
    defaults: Score
    """The base parameters on the scored cases."""

    def to_dict(self) -> dict[str, object]:
        return {
            "fit_on": self.fit_names,
            "scored_on": self.scored_names,
            "values": self.fit.values,
            "in_sample": self.fit.score.to_dict(),
            "out_of_sample": self.out_of_sample.to_dict(),
            "defaults_out_of_sample": self.defaults.to_dict(),
        }


@dataclass
class CrossValidation:
    """k-fold cross-validation across cases."""

    folds: list[Fold]
    out_of_sample: Score
    """Every case scored by the fold that held it out (each case exactly once)."""
    defaults: Score
    """The base parameters on the same cases."""

    def to_dict(self) -> dict[str, object]:
        return {
            "folds": [f.to_dict() for f in self.folds],
            "out_of_sample": self.out_of_sample.to_dict(),
            "defaults": self.defaults.to_dict(),
        }


def cross_validate(
    cases: Sequence[Case],
    *,
    folds: int | None = None,
    base: Params | None = None,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    extra_weight: float = DEFAULT_EXTRA_WEIGHT,
    space: Sequence[Dim] | None = None,
    progress: Callable[[int, int, TrialReport], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> CrossValidation:
    """Fit on all folds but one, score on that one, for every fold (seed ``seed + 1 + fold``).

    ``progress(fold, folds, report)`` is called after every trial of every fold."""
    base = base or Params()
    held = fold_indices(len(cases), folds)
    out: list[Fold] = []
    per_case: dict[int, CaseScore] = {}
    per_case_defaults: dict[int, CaseScore] = {}
    for f, test in enumerate(held):
        train = [i for i in range(len(cases)) if i not in test]

        def on_trial(report: TrialReport, f: int = f) -> None:
            if progress is not None:
                progress(f, len(held), report)

        fitted = fit(
            [cases[i] for i in train],
            base=base,
            trials=trials,
            seed=seed + 1 + f,
            extra_weight=extra_weight,
            space=space,
            progress=on_trial,
            stop=stop,
        )
        scored = score_params([cases[i] for i in test], fitted.params, extra_weight)
        scored_defaults = score_params([cases[i] for i in test], base, extra_weight)
        per_case.update(zip(test, scored.cases))
        per_case_defaults.update(zip(test, scored_defaults.cases))
        out.append(
            Fold(
                fit_names=[cases[i].name for i in train],
                scored_names=[cases[i].name for i in test],
                fit=fitted,
                out_of_sample=scored,
                defaults=scored_defaults,
            )
        )
    order = sorted(per_case)
    return CrossValidation(
        folds=out,
        out_of_sample=Score(tuple(per_case[i] for i in order), extra_weight),
        defaults=Score(tuple(per_case_defaults[i] for i in order), extra_weight),
    )
