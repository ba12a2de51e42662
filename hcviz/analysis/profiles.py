"""When is each region used? Occupancy profiles of the final regions (no viser).

For every final region of an analysis, from the person detections in it over the analysed sweeps:

* **Observed sweeps.** A sweep *observed* a region when at least
  ``params.min_observed_fraction`` of the region's floor cells — the cells of the store's coverage
  lattice whose centres lie in the region grown by ``params.presence_margin`` — are in that sweep's
  observed floor (``Store.coverage``: the floor its depth frames saw, the mask the density map
  uses), or when a person was detected in the region in that sweep (whoever is detected there was
  seen). The floor under a table top is hidden from the camera, so a fully seen desk shows only
  part of its floor: the fraction is a low bar, not a half.
* **Presence.** A sweep has someone *present* in a region when one of its verified person
  detections has its centroid within ``params.presence_margin`` of the region's polygon.
* **Profile.** Per (weekday, hour) of the sweep's middle time, in local time
  (UTC + ``params.utc_offset_h``; weekday 0 = Monday): ``observed_sweeps``, ``present_sweeps`` and
  ``presence = present_sweeps / observed_sweeps``. A bin no sweep observed is *unknown* (NaN; an
  empty cell in ``profiles.csv``), never 0: no observation is not absence.
* **Periodic model** (in the spirit of FreMEn, Krajník et al. 2014): the presence sequence of the
  observed sweeps ``s(t_i) ∈ {0, 1}`` is analysed over the candidate periods of one week divided
  by 1…28 (weekly, daily at 1/7 and their harmonics down to 6 h, each no longer than the observed
  span, a day at least); the ``params.components`` periods with the largest spectral amplitude
  ``|γ(ω)| = |mean((s_i − p̄) e^{−iωt_i})|`` are kept (``components = -1``: the number 0 … 6
  that predicts held-out days best, 4-fold cross-validation over the days), and the model
  ``p(t) = p̄ + Σ_k a_k cos ω_k t + b_k sin ω_k t`` is fitted to the sequence by least squares
  (a small ridge keeps the components bounded where the robot never looked), then clipped to
  [0, 1]. The least-squares fit, rather than FreMEn's ``2|γ|`` amplitudes, is what irregular
  sampling needs: a robot that looks at a region mostly by day would otherwise bias every
  component.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Literal, TypedDict

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from hcviz.errors import HcvizError
from hcviz.params import ProfileParams

if TYPE_CHECKING:
    from hcviz.analysis.analyser import Analysis
    from hcviz.memory.store import Store

HOUR = 3600.0
DAY = 86400.0
WEEK = 7 * DAY
CANDIDATE_HARMONICS = 28
"""Candidate periods: one week / n for n = 1 … 28 (168 h … 6 h; the day is n = 7)."""
RIDGE = 1e-3
"""Ridge of the least-squares fit, relative to the number of samples."""
AUTO_MAX_COMPONENTS = 6
"""``components = -1`` chooses among 0 … this many components."""
AUTO_FOLDS = 4
"""Folds of days of the cross-validation that chooses the number of components."""
CSV_COLUMNS = ("region_id", "weekday", "hour", "observed_sweeps", "presence")
"""The columns of ``profiles.csv`` (DESIGN §4)."""
WEEKDAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")


def week_bins(times: np.ndarray, utc_offset_h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(weekday 0 = Monday … 6, hour 0 … 23) of epoch times in local time (UTC + offset)."""
    local = np.asarray(times, dtype=np.float64) + float(utc_offset_h) * HOUR
    days = np.floor(local / DAY)
    weekday = ((days + 3) % 7).astype(np.int64)  # 1970-01-01 was a Thursday
    hour = np.floor((local - days * DAY) / HOUR).astype(np.int64).clip(0, 23)
    return weekday, hour


def occupancy_grid(
    times: np.ndarray, present: np.ndarray, utc_offset_h: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(observed (7, 24) int, present (7, 24) int): sweeps per (weekday, hour) bin, and how many
    of them had someone present."""
    wd, hr = week_bins(times, utc_offset_h)
    idx = wd * 24 + hr
    observed = np.bincount(idx, minlength=7 * 24).reshape(7, 24)
    hits = np.bincount(idx, weights=np.asarray(present, dtype=np.float64), minlength=7 * 24)
    return observed.astype(np.int64), np.rint(hits).astype(np.int64).reshape(7, 24)


def presence_of(observed: np.ndarray, present: np.ndarray) -> np.ndarray:
    """present / observed, NaN where nothing was observed (unknown, not absent)."""
    observed = np.asarray(observed, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(observed > 0, np.asarray(present, dtype=np.float64) / observed, np.nan)


@dataclass(frozen=True)
class PeriodicModel:
    """``p(t) = mean + Σ_k cos_k · cos(2πt / period_k) + sin_k · sin(2πt / period_k)``, clipped to
    [0, 1] (t in epoch seconds, local time). ``mean`` is NaN for a model fitted to nothing."""

    mean: float
    periods_h: tuple[float, ...] = ()
    cos: tuple[float, ...] = ()
    sin: tuple[float, ...] = ()
    spectrum: tuple[float, ...] = ()
    """The spectral amplitude |γ| of each kept period (the selection's evidence)."""
    utc_offset_h: float = 0.0

    def predict(self, t: float | np.ndarray) -> np.ndarray:
        """Probability that someone is present at epoch time(s) ``t`` (NaN when fitted to nothing)."""
        t = np.asarray(t, dtype=np.float64) + self.utc_offset_h * HOUR
        p = np.full(t.shape, self.mean, dtype=np.float64)
        for period, a, b in zip(self.periods_h, self.cos, self.sin):
            w = 2 * np.pi / (period * HOUR)
            p = p + a * np.cos(w * t) + b * np.sin(w * t)
        return np.clip(p, 0.0, 1.0)

    def to_dict(self) -> dict[str, object]:
        return {
            "mean": None if not np.isfinite(self.mean) else round(float(self.mean), 6),
            "components": [
                {
                    "period_h": round(float(p), 4),
                    "amplitude": round(float(np.hypot(a, b)), 6),
                    "spectrum": round(float(g), 6),
                }
                for p, a, b, g in zip(self.periods_h, self.cos, self.sin, self.spectrum)
            ],
        }


def candidate_periods(span_s: float) -> np.ndarray:
    """Candidate periods (s): a week / 1 … 28, those no longer than ``span_s`` (a day at least)."""
    periods = WEEK / np.arange(1, CANDIDATE_HARMONICS + 1)
    return periods[periods <= max(float(span_s), DAY) * (1 + 1e-9)]


def choose_components(t: np.ndarray, s: np.ndarray, most: int = AUTO_MAX_COMPONENTS) -> int:
    """The number of components (0 … ``most``) that predicts held-out days best: the days of the
    sequence in :data:`AUTO_FOLDS` folds (day index modulo the folds), each fold predicted by the
    model fitted to the others; the least mean squared error wins, ties go to fewer components.
    0 when the sequence spans fewer than two days."""
    days = np.floor(t / DAY).astype(np.int64)
    n_folds = min(AUTO_FOLDS, len(np.unique(days)))
    if n_folds < 2:
        return 0
    fold = days % n_folds
    errors = np.zeros((most + 1, len(t)))
    for k in range(most + 1):
        for f in range(n_folds):
            train, test = fold != f, fold == f
            model = fit_periodic(t[train], s[train], k)
            errors[k, test] = (model.predict(t[test]) - s[test]) ** 2
    return int(np.argmin(np.round(errors.mean(axis=1), 12)))


def fit_periodic(
    times: np.ndarray,
    states: np.ndarray,
    components: int,
    utc_offset_h: float = 0.0,
    *,
    ridge: float = RIDGE,
    method: Literal["lstsq", "fremen"] = "lstsq",
) -> PeriodicModel:
    """The FreMEn-style model of a presence sequence (see the module docstring): the
    ``components`` strongest candidate periods by spectral amplitude (``-1``: as many as
    :func:`choose_components` picks), fitted by ridge least squares (``method="fremen"``: FreMEn's
    own amplitudes 2γ instead)."""
    t = np.asarray(times, dtype=np.float64).ravel() + float(utc_offset_h) * HOUR
    s = np.asarray(states, dtype=np.float64).ravel()
    if t.shape != s.shape:
        raise ValueError(f"fit_periodic: {t.size} times but {s.size} states")
    if t.size == 0:
        return PeriodicModel(float("nan"), utc_offset_h=float(utc_offset_h))
    if components < 0:
        components = choose_components(t, s) if np.ptp(s) > 0 else 0
    mean = float(s.mean())
    periods = candidate_periods(float(t.max() - t.min()))
    if components <= 0 or periods.size == 0 or np.ptp(s) == 0:
        return PeriodicModel(mean, utc_offset_h=float(utc_offset_h))
    w = 2 * np.pi / periods
    phase = np.outer(t, w)  # (n, P)
    gamma = np.abs(((s - mean)[:, None] * np.exp(-1j * phase)).mean(axis=0))
    keep = np.argsort(-gamma, kind="stable")[: int(components)]
    keep = keep[gamma[keep] > 1e-12]
    if keep.size == 0:
        return PeriodicModel(mean, utc_offset_h=float(utc_offset_h))
    k = keep.size
    if method == "fremen":  # the classic FreMEn amplitudes: 2 γ
        g = ((s - mean)[:, None] * np.exp(-1j * phase[:, keep])).mean(axis=0)
        coef = np.concatenate([[mean], 2 * g.real, -2 * g.imag])
    else:
        design = np.column_stack([np.ones_like(t), np.cos(phase[:, keep]), np.sin(phase[:, keep])])
        reg = ridge * t.size * np.eye(design.shape[1])
        reg[0, 0] = 0.0  # the mean is not shrunk
        coef = np.linalg.solve(design.T @ design + reg, design.T @ s)
    return PeriodicModel(
        mean=float(coef[0]),
        periods_h=tuple(float(p / HOUR) for p in periods[keep]),
        cos=tuple(float(c) for c in coef[1 : 1 + k]),
        sin=tuple(float(c) for c in coef[1 + k :]),
        spectrum=tuple(float(g) for g in gamma[keep]),
        utc_offset_h=float(utc_offset_h),
    )


class PresenceAt(TypedDict):
    """:meth:`RegionProfile.at`: what is known of a region at one time."""

    region_id: int
    time: str
    """ISO 8601, UTC."""
    weekday: int
    weekday_name: str
    hour: int
    predicted: float | None
    observed_sweeps: int
    present_sweeps: int
    presence: float | None


@dataclass
class RegionProfile:
    """One region's occupancy: its observed sweeps and their presence, binned, and its model."""

    region_id: int
    sweep_ids: np.ndarray
    """The sweeps that observed the region (see the module docstring), by time."""
    times: np.ndarray
    """Their middle times (epoch s)."""
    present: np.ndarray
    """Whether someone was present in the region in each of them."""
    observed: np.ndarray
    """(7, 24) observed sweeps per (weekday, hour)."""
    present_counts: np.ndarray
    """(7, 24) of those, the sweeps with someone present."""
    model: PeriodicModel
    detections: int = 0
    """Person detections in the region over the window."""

    @property
    def presence(self) -> np.ndarray:
        """(7, 24) presence fraction, NaN where unobserved."""
        return presence_of(self.observed, self.present_counts)

    @property
    def by_hour(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observed (24,), present (24,), presence (24,)) over all weekdays."""
        o, p = self.observed.sum(axis=0), self.present_counts.sum(axis=0)
        return o, p, presence_of(o, p)

    @property
    def by_weekday(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observed (7,), present (7,), presence (7,)) over all hours."""
        o, p = self.observed.sum(axis=1), self.present_counts.sum(axis=1)
        return o, p, presence_of(o, p)

    def model_by_hour(self) -> np.ndarray:
        """(24,) the model's mean prediction at each hour of day, every quarter hour of the
        observed span's days (NaN when nothing was observed)."""
        if not len(self.times):
            return np.full(24, np.nan)
        start = np.floor(float(self.times.min()) / DAY) * DAY
        days = max(int(np.ceil((float(self.times.max()) - start) / DAY)), 1)
        t = start + np.arange(days * 24 * 4) * HOUR / 4
        _wd, hr = week_bins(t, self.model.utc_offset_h)
        p = self.model.predict(t)
        return np.array([p[hr == h].mean() if (hr == h).any() else np.nan for h in range(24)])

    def at(self, t: float) -> PresenceAt:
        """What is known at epoch time ``t``: the model's probability, and the observed presence of
        its (weekday, hour) bin with the counts (``presence`` None where unobserved)."""
        wd, hr = week_bins(np.array([t]), self.model.utc_offset_h)
        w, h = int(wd[0]), int(hr[0])
        obs, pres = int(self.observed[w, h]), int(self.present_counts[w, h])
        p = float(self.model.predict(t))
        return {
            "region_id": self.region_id,
            "time": datetime.fromtimestamp(t, UTC).isoformat(),
            "weekday": w,
            "weekday_name": WEEKDAYS[w],
            "hour": h,
            "predicted": None if not np.isfinite(p) else round(p, 4),
            "observed_sweeps": obs,
            "present_sweeps": pres,
            "presence": round(pres / obs, 4) if obs else None,
        }

    def summary(self) -> dict[str, object]:
        o, _p, hourly = self.by_hour
        known = np.isfinite(hourly)
        peak = int(np.nanargmax(hourly)) if known.any() else None
        return {
            "id": self.region_id,
            "observed_sweeps": int(self.observed.sum()),
            "present_sweeps": int(self.present_counts.sum()),
            "person_detections": int(self.detections),
            "presence": round(float(self.present.mean()), 4) if len(self.present) else None,
            "observed_hours": int((o > 0).sum()),
            "observed_weekday_hours": int((self.observed > 0).sum()),
            "peak_hour": peak,
            "model": self.model.to_dict(),
            "observed_sweeps_by_weekday_hour": self.observed.tolist(),
            "present_sweeps_by_weekday_hour": self.present_counts.tolist(),
        }


@dataclass
class Profiles:
    """The occupancy profiles of an analysis' final regions."""

    regions: list[RegionProfile]
    params: ProfileParams
    sweeps: int
    """Sweeps analysed."""
    rule: str = field(default="", repr=False)

    def region(self, region_id: int | str) -> RegionProfile:
        """The profile of a region by id; HcvizError (one line, the known ids) otherwise."""
        for r in self.regions:
            if str(r.region_id) == str(region_id).strip():
                return r
        known = ", ".join(str(r.region_id) for r in self.regions) or "none"
        raise HcvizError(f"--region: no region {region_id!r} (regions: {known})")

    def csv_rows(self) -> list[tuple[int, int, int, int, str]]:
        """(region_id, weekday, hour, observed_sweeps, presence) for every region and bin; presence
        "" where unobserved."""
        rows = []
        for r in self.regions:
            pres = r.presence
            for w in range(7):
                for h in range(24):
                    o = int(r.observed[w, h])
                    rows.append((r.region_id, w, h, o, f"{pres[w, h]:.4f}" if o else ""))
        return rows

    def to_csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        writer.writerows(self.csv_rows())
        return buf.getvalue()

    def summary(self) -> dict[str, object]:
        """The ``profiles`` section of ``summary.json``."""
        p = self.params
        return {
            "sweeps": self.sweeps,
            "rule": self.rule,
            "params": {
                "presence_margin": p.presence_margin,
                "min_observed_fraction": p.min_observed_fraction,
                "components": p.components,
                "utc_offset_h": p.utc_offset_h,
            },
            "regions": [r.summary() for r in self.regions],
        }


OBSERVATION_RULE = (
    "a sweep observed a region when >= {frac:g} of the region's floor cells (grown by {m:g} m) were in "
    "its observed floor, or it detected a person there; presence: a person centroid within {m:g} m"
)


def grown_polygons(polygons: Sequence[Polygon], margin: float) -> list[Polygon]:
    """The polygons grown by ``margin`` metres (prepared for point tests)."""
    out = [p.buffer(margin) if margin > 0 else p for p in polygons]
    for g in out:
        shapely.prepare(g)
    return out


def region_cells(polygon: BaseGeometry, res: float) -> np.ndarray:
    """int64 keys of the lattice cells (``floor(xy / res)``) whose centres lie in ``polygon`` (the
    centroid's cell when none does)."""
    x0, y0, x1, y1 = polygon.bounds
    ix = np.arange(np.floor(x0 / res), np.floor(x1 / res) + 1)
    iy = np.arange(np.floor(y0 / res), np.floor(y1 / res) + 1)
    gx, gy = np.meshgrid(ix, iy)
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    inside = shapely.contains_xy(polygon, (cells[:, 0] + 0.5) * res, (cells[:, 1] + 0.5) * res)
    cells = cells[inside]
    if len(cells) == 0:
        c = polygon.centroid
        cells = np.array([[np.floor(c.x / res), np.floor(c.y / res)]])
    return cell_keys(cells.astype(np.int64))


def cell_keys(cells: np.ndarray) -> np.ndarray:
    """One sortable int64 per (ix, iy) cell (as ``hcviz.memory.store.unique_cells`` orders them)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return (cells[:, 0] << 32) | (cells[:, 1] + 2**31)


def observed_fractions(
    store: Store,
    sweep_ids: Sequence[int],
    grown: Sequence[BaseGeometry],
    seen_cells: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """(S, R): the fraction of each region's floor cells each sweep's observed floor holds.

    One membership test per sweep over the union of the regions' cells, then one mean per region
    (the same fractions as a test per sweep and region: counts of the same cells).
    ``seen_cells``: a cache of each sweep's observed cell keys (filled as they are read; a caller
    that analyses the same sweeps again, the app, keeps it)."""
    res = store.coverage_res
    out = np.zeros((len(sweep_ids), len(grown)))
    if not len(grown) or not len(sweep_ids):
        return out
    keys = [region_cells(g, res) for g in grown]
    union = np.unique(np.concatenate(keys))
    where = [np.searchsorted(union, k) for k in keys]
    hits = np.zeros((len(sweep_ids), len(union)), bool)
    for i, sid in enumerate(sweep_ids):
        seen = None if seen_cells is None else seen_cells.get(int(sid))
        if seen is None:
            cells, _ = store.coverage(sweep_ids=[int(sid)])
            seen = cell_keys(cells)  # sorted and unique: the store returns them so
            if seen_cells is not None:
                seen_cells[int(sid)] = seen
        if len(seen):
            hits[i] = np.isin(union, seen, assume_unique=True)
    for j, w in enumerate(where):
        out[:, j] = hits[:, w].mean(axis=1)
    return out


def presence_matrix(
    grown: Sequence[BaseGeometry], sweep_ids: Sequence[int], person_sweeps: np.ndarray, person_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(present (S, R) bool, detections per region (R,)) of person centroids in the grown regions."""
    col = {int(s): i for i, s in enumerate(sweep_ids)}
    present = np.zeros((len(sweep_ids), len(grown)), bool)
    counts = np.zeros(len(grown), np.int64)
    rows = np.array([col.get(int(s), -1) for s in person_sweeps], np.int64)
    for j, g in enumerate(grown):
        inside = (
            shapely.contains_xy(g, person_xy[:, 0], person_xy[:, 1]) if len(person_xy) else np.zeros(0, bool)
        )
        inside &= rows >= 0
        counts[j] = int(inside.sum())
        present[rows[inside], j] = True
    return present, counts


def profiles_from_matrices(
    region_ids: Sequence[int],
    times: np.ndarray,
    sweep_ids: Sequence[int],
    observed: np.ndarray,
    present: np.ndarray,
    params: ProfileParams,
    detections: Sequence[int] | np.ndarray | None = None,
) -> Profiles:
    """Profiles from per-sweep, per-region ``observed`` and ``present`` (S, R) booleans (a sweep
    with someone present counts as observed)."""
    times = np.asarray(times, dtype=np.float64)
    sids = np.asarray(sweep_ids, dtype=np.int64)
    observed = np.asarray(observed, bool) | np.asarray(present, bool)
    order = np.argsort(times, kind="stable")
    out = []
    for j, rid in enumerate(region_ids):
        m = order[observed[order, j]]
        t, s = times[m], np.asarray(present, bool)[m, j]
        o, p = occupancy_grid(t, s, params.utc_offset_h)
        out.append(
            RegionProfile(
                region_id=int(rid),
                sweep_ids=sids[m],
                times=t,
                present=s,
                observed=o,
                present_counts=p,
                model=fit_periodic(t, s, params.components, params.utc_offset_h),
                detections=0 if detections is None else int(detections[j]),
            )
        )
    rule = OBSERVATION_RULE.format(frac=params.min_observed_fraction, m=params.presence_margin)
    return Profiles(out, params, len(sids), rule)


def region_profiles(
    store: Store,
    analysis: Analysis,
    params: ProfileParams | None = None,
    seen_cells: dict[int, np.ndarray] | None = None,
) -> Profiles:
    """The occupancy profile of every final region of ``analysis`` over its sweeps, from the
    store's sweep times and observed floor and the analysis' verified person detections
    (``seen_cells``: :func:`observed_fractions`' cache of the sweeps' observed floor)."""
    params = params or ProfileParams()
    regions = list(analysis.reasoning.regions)
    wanted = set(int(s) for s in analysis.sweep_ids)
    records = [r for r in store.sweeps() if r.sweep_id in wanted]
    sweep_ids = [r.sweep_id for r in records]
    times = np.array([(r.start_t + r.end_t) / 2 for r in records], dtype=np.float64)
    grown = grown_polygons([r.polygon for r in regions], params.presence_margin)
    obs = analysis.observations
    kinds = obs.kind.astype(str) if len(obs) else np.zeros(0, str)
    people = kinds == "person"
    present, counts = presence_matrix(grown, sweep_ids, obs.sweep_id[people], obs.xyz[people, :2])
    fractions = (
        observed_fractions(store, sweep_ids, grown, seen_cells) if regions else np.zeros((len(sweep_ids), 0))
    )
    seen = fractions >= params.min_observed_fraction
    if params.min_observed_fraction <= 0:
        seen = fractions > 0
    return profiles_from_matrices([r.id for r in regions], times, sweep_ids, seen, present, params, counts)


def parse_at(value: str) -> float:
    """``--at``: an ISO 8601 time (UTC when it names no zone) → epoch seconds; one-line error."""
    text = str(value).strip()
    try:
        dt = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise HcvizError(f"--at: {value!r} is not an ISO 8601 time (e.g. 2026-03-04T10:30)") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


def true_presence(polygons: Sequence[Polygon], people_xy: Sequence[np.ndarray]) -> np.ndarray:
    """(S, R) whether a true person (``people_xy[s]``: (N, 2)) stood in each polygon at each sweep."""
    out = np.zeros((len(people_xy), len(polygons)), bool)
    for j, poly in enumerate(polygons):
        shapely.prepare(poly)
        for i, xy in enumerate(people_xy):
            xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
            out[i, j] = bool(len(xy)) and bool(shapely.contains_xy(poly, xy[:, 0], xy[:, 1]).any())
    return out


class ProfileError(TypedDict):
    """:func:`profile_error`'s figures for one region (``truth``: the true presence grid)."""

    observed_bins: int
    truth_bins: int
    mae_observed: float | None
    mae_model_observed: float | None
    mae_model_all: float | None
    truth: np.ndarray


def profile_error(profile: RegionProfile, truth_times: np.ndarray, truth_present: np.ndarray) -> ProfileError:
    """A region's profile against its true occupancy (sweep times and whether someone truly was
    there, at every sweep, seen or not): mean absolute error of the observed presence and of the
    model over the (weekday, hour) bins the robot observed, the model also over every bin the
    truth has."""
    to, tp = occupancy_grid(truth_times, truth_present, profile.model.utc_offset_h)
    truth = presence_of(to, tp)
    got = profile.presence
    both = np.isfinite(truth) & np.isfinite(got)
    wd, hr = np.nonzero(np.isfinite(truth))
    # the model at the middle of each bin, on the truth's own dates
    tt = np.asarray(truth_times, dtype=np.float64)
    twd, thr = week_bins(tt, profile.model.utc_offset_h)
    pred = np.full((7, 24), np.nan)
    if np.isfinite(profile.model.mean):
        for w, h in zip(wd.tolist(), hr.tolist()):
            sel = tt[(twd == w) & (thr == h)]
            pred[w, h] = float(profile.model.predict(sel).mean())
    pm = np.isfinite(pred) & np.isfinite(truth)
    return {
        "observed_bins": int(both.sum()),
        "truth_bins": int(np.isfinite(truth).sum()),
        "mae_observed": float(np.abs(got - truth)[both].mean()) if both.any() else None,
        "mae_model_observed": float(np.abs(pred - truth)[both & pm].mean()) if (both & pm).any() else None,
        "mae_model_all": float(np.abs(pred - truth)[pm].mean()) if pm.any() else None,
        "truth": truth,
    }
