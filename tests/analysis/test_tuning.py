"""The tuner (hcviz.analysis.tuning) on a synthetic office built to need a τp in a narrow range:
observations in a real SQLite store, reference regions drawn with known-good parameters."""

from __future__ import annotations

from pathlib import Path

import pytest

from hcviz.analysis.tuning import Case, cross_validate, fit, fold_indices, score_params
from hcviz.errors import HcvizError
from hcviz.memory import SQLiteStore
from hcviz.params import Params
from hcviz_testkit.tune_office import GOOD, good_reference, tau_p_window, write_office


@pytest.fixture
def offices(tmp_path: Path):
    """Three offices (other desk positions per seed); the third's references drawn with the
    paper's τp = 1 (visitor chairs inside), the others' with the known-good τp."""
    made, stores = [], []
    for seed, params in ((1, GOOD), (2, GOOD), (3, Params())):
        path = tmp_path / f"office-{seed}.hcdb"
        ids = write_office(path, seed=seed)
        store = SQLiteStore(path)
        stores.append(store)
        made.append((f"office-{seed}", store, ids, good_reference(path, ids, params)))
    yield made
    for s in stores:
        s.close()


def _cases(offices, which=(0, 1, 2)) -> list[Case]:
    return [Case(*offices[i]) for i in which]


def test_fit_recovers_tau_p_and_beats_the_defaults(offices) -> None:
    cases = _cases(offices, (0,))
    result = fit(cases, trials=120, seed=0)
    v = result.values
    lo, hi = tau_p_window(v["reasoning.tau_e"], v["reasoning.tau_e_mode"])
    assert lo <= v["reasoning.tau_p"] < hi, (v, lo, hi)
    assert not lo <= Params().reasoning.tau_p < hi, "the office is built so that the default τp is wrong"
    assert result.score.uncovered == 0
    assert result.score.mean_iou > result.defaults.mean_iou + 0.2
    assert result.score.mean_iou > 0.9
    # the fit's score is that of its parameters, recomputed on a fresh analyser
    again = score_params(_cases(offices, (0,)), result.params)
    assert again.mean_iou == pytest.approx(result.score.mean_iou)
    assert result.trials == 120 and len(result.trial_seconds) == 120
    assert 0 <= result.best_trial < 120


def test_same_seed_same_result(offices) -> None:
    a = fit(_cases(offices, (0, 1)), trials=60, seed=7)
    b = fit(_cases(offices, (0, 1)), trials=60, seed=7)
    c = fit(_cases(offices, (0, 1)), trials=60, seed=8)
    assert a.values == b.values and a.best_trial == b.best_trial
    assert a.score == b.score
    assert a.params == b.params
    assert a.history == b.history and len(a.history) == 60
    assert c.history != a.history, "another seed samples other trials"


def test_trial_zero_is_the_base_so_the_fit_never_loses_to_it(offices) -> None:
    cases = _cases(offices, (2,))  # drawn with the defaults: they are already the best
    result = fit(cases, trials=5, seed=0)
    assert result.score.rank() >= result.defaults.rank()
    assert result.defaults.mean_iou == pytest.approx(1.0)


def test_cross_validation_scores_each_office_only_with_parameters_fitted_without_it(offices) -> None:
    cases = _cases(offices)
    cv = cross_validate(cases, trials=40, seed=0)
    assert len(cv.folds) == 3
    seen: list[str] = []
    for fold in cv.folds:
        assert not set(fold.fit_names) & set(fold.scored_names)
        assert sorted(fold.fit_names + fold.scored_names) == sorted(c.name for c in cases)
        seen += fold.scored_names
        # the out-of-sample score is the held-out office under the fold's fitted parameters
        held = [c for c in _cases(offices) if c.name in fold.scored_names]
        assert score_params(held, fold.fit.params).cases == fold.out_of_sample.cases
    assert sorted(seen) == sorted(c.name for c in cases), "each office scored exactly once"
    assert [c.name for c in cv.out_of_sample.cases] == [c.name for c in cases]
    # office-3's references include the visitor chairs (τp = 1): parameters fitted on the two
    # other offices (which exclude them) cannot match it, although a fit on it alone could
    by_name = {c.name: c for c in cv.out_of_sample.cases}
    alone = fit(_cases(offices, (2,)), trials=5, seed=0).score.cases[0]
    assert by_name["office-3"].mean_iou < alone.mean_iou - 0.2


def test_fold_indices() -> None:
    assert fold_indices(3) == [[0], [1], [2]]
    assert fold_indices(5, 2) == [[0, 2, 4], [1, 3]]
    with pytest.raises(HcvizError, match="between 2"):
        fold_indices(3, 4)
    with pytest.raises(HcvizError, match="at least 2"):
        fold_indices(1)


def test_a_case_without_references_is_refused(offices) -> None:
    name, store, ids, _ = offices[0]
    with pytest.raises(HcvizError, match="office-1: no reference regions"):
        fit([Case(name, store, ids, [])], trials=3)
