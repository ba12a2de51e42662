"""Occupancy profiles: a desk used 8:30–17:00 on weekdays, in a real store behind a real recording,
profiled through the analyser and through `hcviz process` / `hcviz query`."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from hcviz.analysis.analyser import Analyser
from hcviz.analysis.profiles import CSV_COLUMNS, fit_periodic, region_profiles
from hcviz.cli import main
from hcviz.memory import SQLiteStore
from hcviz.params import Params
from hcviz_testkit.profile_data import ARRIVE, LEAVE, T0, UNOBSERVED_HOURS, desk_recording, truly_present

DAY, HOUR = 86400.0, 3600.0
WORK_HOURS = range(int(np.ceil(ARRIVE)), int(LEAVE))  # whole hours inside 8:30–17:00
NIGHT_HOURS = (0, 1, 2, 3, 4, 20, 21, 22, 23)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return desk_recording(tmp_path_factory.mktemp("profiles") / "desk.mcap", days=14)


@pytest.fixture(scope="module")
def profile(recording: Path):
    with SQLiteStore.beside(recording, readonly=True) as store:
        analysis = Analyser().analyse(Params(), store=store)
        profiles = region_profiles(store, analysis, Params().profiles)
    assert len(profiles.regions) == 1, "the desk and its chair make one region"
    return profiles.regions[0]


def test_desk_profile_peaks_in_working_hours_and_is_zero_at_night(profile) -> None:
    pres = profile.presence
    weekdays, weekend = pres[:5], pres[5:]
    assert np.all(weekdays[:, list(WORK_HOURS)] >= 0.99), weekdays[:, list(WORK_HOURS)]
    assert np.all(weekdays[:, list(NIGHT_HOURS)] == 0.0)
    assert np.all(weekend[np.isfinite(weekend)] == 0.0)
    _o, _p, hourly = profile.by_hour
    assert int(np.nanargmax(hourly)) in WORK_HOURS
    # two weeks, one sweep an hour: each observed (weekday, hour) bin holds two sweeps
    observed_hours = [h for h in range(24) if h not in UNOBSERVED_HOURS]
    assert np.all(profile.observed[:, observed_hours] == 2)
    # the far person detection in every sweep is in no region
    assert profile.present.sum() == sum(truly_present(t) for t in profile.times)


def test_unobserved_hours_are_unknown_not_zero(profile) -> None:
    hours = list(UNOBSERVED_HOURS)
    assert np.all(profile.observed[:, hours] == 0)
    assert np.all(np.isnan(profile.presence[:, hours]))
    assert np.all(np.isnan(profile.by_hour[2][hours]))
    answer = profile.at(T0 + 2 * DAY + 5.5 * HOUR)  # a Wednesday 05:30
    assert answer["observed_sweeps"] == 0 and answer["presence"] is None


def test_model_of_the_desk_is_high_at_work_and_low_at_night(profile) -> None:
    wednesday, saturday = T0 + 2 * DAY, T0 + 5 * DAY
    assert profile.model.predict(wednesday + 11 * HOUR) > 0.5
    assert profile.model.predict(wednesday + 3 * HOUR) < 0.2
    assert 24.0 in profile.model.periods_h, profile.model.periods_h
    # components chosen on held-out days: the week shows, Saturday is quiet
    auto = fit_periodic(profile.times, profile.present, -1)
    assert len(auto.periods_h) > 1 and 168.0 in auto.periods_h, auto.periods_h
    assert auto.predict(wednesday + 11 * HOUR) > 0.8 > 0.5 > auto.predict(saturday + 11 * HOUR)
    assert auto.predict(wednesday + 3 * HOUR) < 0.1


def test_fremen_model_of_a_pure_daily_pattern() -> None:
    rng = np.random.default_rng(1)
    t = T0 + np.sort(rng.uniform(0, 10 * DAY, 400))
    hour = (t - T0) % DAY / HOUR
    states = (hour >= 9) & (hour < 17)
    model = fit_periodic(t, states, components=3)
    assert model.periods_h[0] == 24.0, "the daily period is the strongest"
    day = T0 + 12 * DAY  # a day after the data
    assert model.predict(day + 11 * HOUR) > 0.8
    assert model.predict(day + 3 * HOUR) < 0.1
    assert np.all((model.predict(t) >= 0) & (model.predict(t) <= 1))
    classic = fit_periodic(t, states, components=3, method="fremen")  # FreMEn's own 2γ amplitudes
    assert classic.periods_h == model.periods_h
    assert classic.predict(day + 11 * HOUR) > 0.7 and classic.predict(day + 3 * HOUR) < 0.25
    # on irregular samples the least-squares fit is nearer the truth (0 at night)
    assert model.predict(day + 3 * HOUR) < classic.predict(day + 3 * HOUR)
    flat = fit_periodic(t, np.ones_like(t), components=3)
    assert flat.periods_h == () and float(flat.predict(day)) == 1.0
    assert np.isnan(fit_periodic(np.zeros(0), np.zeros(0), 3).predict(day))


def test_process_writes_profiles_csv_and_query_answers(recording: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["process", str(recording), "--out", str(out)]) == 0
    with (out / "profiles.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    region = json.loads((out / "regions.geojson").read_text())["features"][0]["properties"]["id"]
    body = [dict(zip(rows[0], r)) for r in rows[1:]]
    assert len(body) == 7 * 24
    for r in body:
        observed = int(r["observed_sweeps"])
        assert (r["presence"] == "") == (observed == 0)
        assert (observed == 0) == (int(r["hour"]) in UNOBSERVED_HOURS)
    at = {(int(r["weekday"]), int(r["hour"])): r["presence"] for r in body}
    assert float(at[(2, 11)]) == 1.0 and float(at[(2, 3)]) == 0.0 and at[(2, 5)] == ""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["profiles"]["regions"][0]["id"] == region
    assert summary["profiles"]["regions"][0]["peak_hour"] in WORK_HOURS
    counts = np.array(summary["profiles"]["regions"][0]["observed_sweeps_by_weekday_hour"])
    present = np.array(summary["profiles"]["regions"][0]["present_sweeps_by_weekday_hour"])
    assert counts.shape == (7, 24) and counts[2, 11] == 2 and present[2, 11] == 2 and present[5, 11] == 0
    assert [int(r["observed_sweeps"]) for r in body] == counts.ravel().tolist()

    capsys.readouterr()
    assert main(["query", str(recording), "--region", str(region), "--at", "2026-03-04T10:30", "--json"]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["weekday"] == 2 and answer["hour"] == 10
    assert answer["observed_sweeps"] == 2 and answer["present_sweeps"] == 2 and answer["presence"] == 1.0
    assert answer["predicted"] > 0.5
    assert main(["query", str(recording), "--region", str(region), "--at", "2026-03-07T03:00"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.count("\n") == 0 and "Sat 03h" in line and "0 of 2" in line


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--region", "99", "--at", "2026-03-04T10:30"], "--region: no region '99' (regions: "),
        (["--region", "0", "--at", "next tuesday"], "--at: 'next tuesday' is not an ISO 8601 time"),
    ],
)
def test_query_errors_are_one_line(recording: Path, capsys, args: list[str], message: str) -> None:
    capsys.readouterr()
    assert main(["query", str(recording), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err, err


def test_profile_error_against_the_known_truth(profile) -> None:
    from hcviz.analysis.profiles import profile_error
    from hcviz_testkit.profile_data import desk_sweeps

    times = np.array([r.start_t + 10.0 for r, _, _ in desk_sweeps(14)])
    truth = np.array([truly_present(t) for t in times])
    err = profile_error(profile, times, truth)
    assert err["truth_bins"] == 7 * 24 and err["observed_bins"] == 7 * (24 - len(UNOBSERVED_HOURS))
    assert err["mae_observed"] == 0.0  # every detection right, every observed bin exact
    assert 0.0 < err["mae_model_all"] < 0.25
    wrong = profile_error(profile, times, ~truth)  # the opposite truth: the error shows it
    assert wrong["mae_observed"] == 1.0


def test_true_occupancy_reads_people_per_sweep() -> None:
    from shapely.geometry import box

    from hcviz.workflows.evaluate import true_occupancy

    truth = {
        "sweeps": [{"sweep_id": 1, "start_t": 20.0}, {"sweep_id": 0, "start_t": 10.0, "scene_t": 10.5}],
        "people_per_sweep": {"0": [{"x": 0.5, "y": 0.5}], "1": [{"x": 5.0, "y": 5.0}]},
    }
    times, present = true_occupancy(truth, [box(0, 0, 1, 1), box(4, 4, 6, 6)])
    assert times.tolist() == [10.5, 20.0]
    assert present.tolist() == [[True, False], [False, True]]


def test_observed_fractions_are_each_sweeps_share_of_each_regions_cells(recording: Path) -> None:
    """The one membership test per sweep gives, for every sweep and region, the share of the
    region's cells in that sweep's observed floor (the definition, computed pair by pair here);
    the cache of the sweeps' cells gives the same again."""
    from shapely.geometry import box

    from hcviz.analysis.profiles import cell_keys, grown_polygons, observed_fractions, region_cells

    with SQLiteStore.beside(recording, readonly=True) as store:
        analysis = Analyser().analyse(Params(), store=store)
        polygons = [r.polygon for r in analysis.reasoning.regions]
        x0, y0, x1, y1 = polygons[0].bounds
        polygons += [
            box(x0 - 1.0, y0 - 1.0, x1, y1),
            box(x1 + 50, y1 + 50, x1 + 51, y1 + 51),
        ]  # overlapping, unseen
        grown = grown_polygons(polygons, 0.3)
        sweep_ids = [r.sweep_id for r in store.sweeps()]
        want = np.zeros((len(sweep_ids), len(grown)))
        for i, sid in enumerate(sweep_ids):
            seen = cell_keys(store.coverage(sweep_ids=[sid])[0])
            for j, g in enumerate(grown):
                want[i, j] = np.isin(region_cells(g, store.coverage_res), seen).mean()
        cache: dict[int, np.ndarray] = {}
        got = observed_fractions(store, sweep_ids, grown, cache)
        again = observed_fractions(store, sweep_ids, grown, cache)
    assert want[:, 0].max() > 0.5 and want[:, -1].max() == 0.0  # the desk seen, the far box never
    assert np.array_equal(got, want) and np.array_equal(again, want)
    assert set(cache) == set(sweep_ids)
