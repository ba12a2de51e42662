"""How a region is used over time, as evidence for its label: steady (a desk) or bursty (a meeting
table), from its occupancy profile (:mod:`hcviz.analysis.profiles`; no viser).

A *slot* is one (weekday, hour) bin of the profile, in local time. For each region:

* ``observed_slots``: the slots in which at least one sweep observed the region;
* ``occupied_share``: the share of those slots in which someone was present in it (at least once);
* ``active_slots``: the observed slots in which the office was in use — someone was present in
  *some* region of the analysis in that slot. Nights and days off are left out: everything is
  empty then, and a robot that patrols around the clock would otherwise make every place look
  rarely used;
* ``burstiness`` ``B = (σ − μ) / (σ + μ)`` of the region's presence ``p_s`` (present sweeps /
  observed sweeps) over its active slots (μ the mean, σ the population standard deviation): the
  form of Goh & Barabási's burstiness coefficient ("Burstiness and memory in complex systems",
  EPL 81, 2008), here of presence per slot rather than of inter-event times. It runs from −1
  (present in every active slot to the same degree) to +1 (presence in a vanishing share of the
  slots); it is None when the region was never occupied in an active slot (μ = 0: ``use`` is
  ``unused``) or fewer than :data:`MIN_ACTIVE_SLOTS` active slots observed it;
* ``use``: ``steady`` when B < 0, ``bursty`` when B > 0, ``mixed`` at B = 0, ``unused`` or
  ``unknown`` (too few active slots, or no profile at all).

Why B = 0 divides them (an argument, not a figure fitted to any office): B < 0 exactly when the
spread of presence is below its mean. With one sweep per slot (presence 0 or 1) that is presence
in more than half of the office's active hours. A desk's owner uses it in one block from arrival to
leaving, broken only by breaks and meetings — most of the working day; a meeting table is used only
while a meeting is on, a minority of the day (a table in use most of the day is someone's
workplace). Over many weeks absences lower a desk's presence in every slot alike (office
utilisation studies find desks empty for a large part of the week), which lowers μ but keeps σ
small, so B stays negative; a meeting table's presence stays concentrated in its booked slots, so
B stays positive. :data:`MIN_ACTIVE_SLOTS` = 4: with fewer, one break or one meeting decides the
reading alone (of 4 slots one occupied reads bursty, three steady, two mixed).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from hcviz.analysis.profiles import Profiles

MIN_ACTIVE_SLOTS = 4
"""Fewer observed active slots than this: the use is ``unknown`` (see the module docstring)."""
Use = Literal["steady", "bursty", "mixed", "unused", "unknown"]


@dataclass(frozen=True)
class OccupancyEvidence:
    """One region's use over time (the module docstring defines each figure)."""

    observed_slots: int = 0
    occupied_share: float | None = None
    active_slots: int = 0
    burstiness: float | None = None
    use: Use = "unknown"

    def to_dict(self) -> dict[str, object]:
        """The ``occupancy`` entry of ``label_evidence`` (shares rounded to 3 digits)."""
        return {
            "use": self.use,
            "observed_slots": self.observed_slots,
            "occupied_share": None if self.occupied_share is None else round(self.occupied_share, 3),
            "active_slots": self.active_slots,
            "burstiness": None if self.burstiness is None else round(self.burstiness, 3),
        }


UNKNOWN = OccupancyEvidence()
"""The evidence of a region without a profile."""


def burstiness(presence: np.ndarray) -> float | None:
    """``(σ − μ) / (σ + μ)`` of the per-slot presence (None when μ = 0 or nothing is given)."""
    p = np.asarray(presence, dtype=np.float64).ravel()
    if p.size == 0:
        return None
    mu, sigma = float(p.mean()), float(p.std())
    if mu <= 0.0:
        return None
    return (sigma - mu) / (sigma + mu)


def region_occupancy(observed: np.ndarray, present: np.ndarray, active: np.ndarray) -> OccupancyEvidence:
    """The evidence of one region from its (7, 24) ``observed`` sweeps and ``present`` sweeps per
    slot and the office's (7, 24) boolean ``active`` slots."""
    observed = np.asarray(observed, dtype=np.int64)
    present = np.asarray(present, dtype=np.int64)
    seen = observed > 0
    n_seen = int(seen.sum())
    share = float((present[seen] > 0).mean()) if n_seen else None
    act = seen & np.asarray(active, bool)
    n_act = int(act.sum())
    p = present[act] / observed[act]
    b = burstiness(p) if n_act >= MIN_ACTIVE_SLOTS else None
    use: Use
    if n_act < MIN_ACTIVE_SLOTS:
        use = "unknown"
    elif b is None:
        use = "unused"
    elif b < -1e-9:
        use = "steady"
    elif b > 1e-9:
        use = "bursty"
    else:
        use = "mixed"
    return OccupancyEvidence(n_seen, share, n_act, b, use)


def active_slots(present: Mapping[str, np.ndarray] | list[np.ndarray]) -> np.ndarray:
    """(7, 24) bool: the slots in which someone was present in at least one region."""
    grids = list(present.values()) if isinstance(present, Mapping) else list(present)
    if not grids:
        return np.zeros((7, 24), bool)
    return np.asarray(np.stack([np.asarray(g) > 0 for g in grids]).sum(axis=0) > 0, dtype=bool)


def occupancy_evidence(profiles: Profiles | None) -> dict[str, OccupancyEvidence]:
    """Region id → :class:`OccupancyEvidence` of every region of ``profiles`` (empty for None)."""
    if profiles is None:
        return {}
    active = active_slots([r.present_counts for r in profiles.regions])
    return {
        str(r.region_id): region_occupancy(r.observed, r.present_counts, active) for r in profiles.regions
    }
