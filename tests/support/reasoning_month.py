"""A synthetic, replica-month-sized observation batch for benchmarks and tests (no rendering).

It mimics what perception stores over a month of patrols in a paper-like office: ~15 tables and a
safebox seen from the waypoints within range, each seen as a jittered, partly visible rectangle;
rejected plane candidates (floor, chair seats, shelves, tilted planes); ~17 chairs drifting over
the days, detected with duplicates from overlapping frames and a few false positives; people.
``tiles`` places that many copies of the office side by side (a bigger building, same density).
"""

from __future__ import annotations

import numpy as np

from hcviz.observations import ObservationBatch

_TABLES = [  # (cx, cy, w, d, yaw, height)
    (2.0, 2.0, 1.6, 0.8, 0.0, 0.73),
    (2.0, 4.0, 1.6, 0.8, 0.0, 0.73),
    (5.0, 2.0, 1.6, 0.8, 0.0, 0.73),
    (5.0, 4.0, 1.6, 0.8, 0.0, 0.73),
    (9.0, 3.0, 2.4, 1.2, 0.0, 0.74),
    (13.0, 2.0, 1.4, 0.7, 1.57, 0.72),
    (13.0, 5.0, 1.4, 0.7, 1.57, 0.72),
    (17.0, 3.0, 1.6, 0.8, 0.3, 0.73),
    (2.0, 9.0, 1.6, 0.8, 0.0, 0.73),
    (5.5, 9.0, 1.6, 0.8, 0.0, 0.73),
    (9.0, 9.5, 3.0, 1.2, 0.0, 0.74),
    (13.0, 9.0, 1.2, 0.6, 0.0, 0.90),
    (16.5, 8.5, 1.6, 0.8, -0.2, 0.73),
    (19.0, 11.0, 1.6, 0.8, 0.0, 0.73),
    (6.0, 12.5, 1.2, 1.2, 0.0, 0.75),
    (11.0, 12.5, 0.7, 0.5, 0.0, 0.95),  # the safebox: flat, table height, small but above min_area
]
_CHAIRS = [
    (2.0, 1.3),
    (2.0, 4.7),
    (5.0, 1.3),
    (5.0, 4.7),
    (8.3, 2.1),
    (9.7, 2.1),
    (8.3, 3.9),
    (9.7, 3.9),
    (13.6, 2.0),
    (13.6, 5.0),
    (17.2, 2.3),
    (2.0, 9.7),
    (5.5, 9.7),
    (8.5, 10.4),
    (9.5, 10.4),
    (16.6, 9.3),
    (6.0, 13.4),
]
WAYPOINTS = [
    (3.5, 3.0),
    (9.0, 5.0),
    (15.0, 3.5),
    (3.5, 10.5),
    (9.0, 11.5),
    (16.0, 10.0),
    (19.0, 6.0),
    (6.0, 6.5),
    (12.0, 7.0),
    (18.0, 13.0),
]
SIZE = (22.0, 15.0)


def _rect(cx: float, cy: float, w: float, d: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[-w / 2, -d / 2], [w / 2, -d / 2], [w / 2, d / 2], [-w / 2, d / 2]])
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


class _Builder:
    def __init__(self) -> None:
        self.rows: dict[str, list] = {
            k: [] for k in ("kind", "sweep", "t", "xyz", "score", "area", "angle", "n")
        }
        self.polys: list[np.ndarray] = []

    def add(
        self,
        kind: str,
        sweep: int,
        t: float,
        xyz,
        score: float,
        poly: np.ndarray,
        area: float,
        angle: float = 0.0,
        n: int = 0,
    ) -> None:
        r = self.rows
        r["kind"].append(kind)
        r["sweep"].append(sweep)
        r["t"].append(t)
        r["xyz"].append(xyz)
        r["score"].append(score)
        r["area"].append(area)
        r["angle"].append(angle)
        r["n"].append(n)
        self.polys.append(poly)

    def batch(self) -> ObservationBatch:
        r = self.rows
        n = len(r["kind"])
        lengths = np.array([len(p) for p in self.polys], np.int64)
        return ObservationBatch(
            id=np.arange(n, dtype=np.int64),
            kind=np.array(r["kind"], dtype=object),
            sweep_id=np.array(r["sweep"], np.int64),
            t=np.array(r["t"], float),
            xyz=np.array(r["xyz"], float).reshape(-1, 3),
            score=np.array(r["score"], float),
            area=np.array(r["area"], float),
            angle_deg=np.array(r["angle"], float),
            n_points=np.array(r["n"], np.int64),
            poly_coords=np.concatenate(self.polys) if n else np.zeros((0, 2)),
            poly_offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            waypoint=np.array([f"wp{s % len(WAYPOINTS)}" for s in r["sweep"]], dtype=object),
        )


def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)


def synthetic_month(
    *,
    sweeps: int = 720,
    tiles: int = 1,
    seed: int = 0,
    people_per_sweep: float = 1.6,
    view_range: float = 5.0,
) -> ObservationBatch:
    """A month of stored observations (tabletop candidates, chairs, people) for ``tiles`` offices."""
    rng = np.random.default_rng(seed)
    b = _Builder()
    day = 86400.0
    for tile in range(tiles):
        off = np.array([(tile % 10) * (SIZE[0] + 3.0), (tile // 10) * (SIZE[1] + 3.0)])
        drift = rng.normal(0, 0.08, (len(_CHAIRS), 2))
        for s in range(sweeps):
            sweep = tile * sweeps + s
            wp = np.array(WAYPOINTS[s % len(WAYPOINTS)]) + off
            t0 = 1.7e9 + (s / sweeps) * 30 * day + rng.uniform(0, 600)
            if s % 24 == 0:
                drift = drift * 0.5 + rng.normal(0, 0.1, drift.shape)
            # tabletops within range, partly seen
            for cx, cy, w, d, yaw, h in _TABLES:
                c = np.array([cx, cy]) + off
                if np.linalg.norm(c - wp) > view_range or rng.random() > 0.85:
                    continue
                fw, fd = rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.0)
                sx, sy = (1 - fw) * w / 2 * rng.choice([-1, 1]), (1 - fd) * d / 2 * rng.choice([-1, 1])
                cs, sn = np.cos(yaw), np.sin(yaw)
                cc = c + np.array([sx * cs - sy * sn, sx * sn + sy * cs])
                poly = _rect(cc[0], cc[1], w * fw, d * fd, yaw) + rng.normal(0, 0.02, (4, 2))
                b.add(
                    "tabletop",
                    sweep,
                    t0 + rng.uniform(0, 60),
                    [cc[0], cc[1], h + rng.normal(0, 0.01)],
                    1.0,
                    poly,
                    _shoelace(poly),
                    abs(rng.normal(0, 2.0)),
                    int(rng.integers(200, 3000)),
                )
            # rejected candidates: floor patches, chair seats, shelves, tilted planes
            for _ in range(int(rng.poisson(7.0))):
                kind = rng.integers(0, 4)
                p = wp + rng.uniform(-view_range, view_range, 2)
                if kind == 0:
                    z, wd, ang = rng.normal(0.0, 0.01), rng.uniform(1.0, 3.0, 2), abs(rng.normal(0, 1))
                elif kind == 1:
                    z, wd, ang = rng.uniform(0.42, 0.5), rng.uniform(0.3, 0.5, 2), abs(rng.normal(0, 4))
                elif kind == 2:
                    z, wd, ang = rng.uniform(1.2, 2.0), rng.uniform(0.3, 1.0, 2), abs(rng.normal(0, 2))
                else:
                    z, wd, ang = rng.uniform(0.6, 1.1), rng.uniform(0.5, 1.0, 2), rng.uniform(18, 30)
                poly = _rect(p[0], p[1], wd[0], wd[1], rng.uniform(0, np.pi))
                b.add(
                    "tabletop",
                    sweep,
                    t0 + rng.uniform(0, 60),
                    [p[0], p[1], z],
                    1.0,
                    poly,
                    float(wd[0] * wd[1]),
                    float(ang),
                    int(rng.integers(150, 5000)),
                )
            # chairs: detected when in range, duplicates from overlapping frames
            for ci, (x, y) in enumerate(_CHAIRS):
                c = np.array([x, y]) + off + drift[ci]
                if np.linalg.norm(c - wp) > view_range or rng.random() > 0.45:
                    continue
                for _ in range(1 + int(rng.random() < 0.3)):
                    q = c + rng.normal(0, 0.08, 2)
                    b.add(
                        "chair",
                        sweep,
                        t0 + rng.uniform(0, 60),
                        [q[0], q[1], 0.45],
                        rng.uniform(0.4, 0.99),
                        _rect(q[0], q[1], 0.5, 0.5, rng.uniform(0, np.pi)),
                        0.25,
                    )
            if rng.random() < 0.1:  # a false positive somewhere
                q = wp + rng.uniform(-view_range, view_range, 2)
                b.add(
                    "chair",
                    sweep,
                    t0,
                    [q[0], q[1], 0.45],
                    rng.uniform(0.4, 0.6),
                    _rect(q[0], q[1], 0.4, 0.4, 0),
                    0.16,
                )
            for _ in range(int(rng.poisson(people_per_sweep))):
                ci = rng.integers(0, len(_CHAIRS))
                q = np.array(_CHAIRS[ci]) + off + rng.normal(0, 0.4, 2)
                b.add(
                    "person",
                    sweep,
                    t0 + rng.uniform(0, 60),
                    [q[0], q[1], 1.0],
                    rng.uniform(0.5, 1.0),
                    _rect(q[0], q[1], 0.4, 0.4, 0),
                    0.16,
                )
    return b.batch()


def tile_batch(
    batch: ObservationBatch,
    copies: int,
    spacing: tuple[float, float] = (SIZE[0] + 3.0, SIZE[1] + 3.0),
    per_row: int = 10,
) -> ObservationBatch:
    """``copies`` copies of a batch side by side (new ids and sweep ids), vectorised."""
    n, v = len(batch), len(batch.poly_coords)
    k = np.arange(copies)
    shift = np.column_stack([(k % per_row) * spacing[0], (k // per_row) * spacing[1]])
    xyz = np.concatenate([batch.xyz + np.append(s, 0.0) for s in shift])
    coords = np.concatenate([batch.poly_coords + s for s in shift])
    offsets = np.concatenate([batch.poly_offsets[:-1] + i * v for i in k] + [[copies * v]]).astype(np.int64)
    nsweep = int(batch.sweep_id.max()) + 1 if n else 0
    return ObservationBatch(
        id=np.arange(n * copies, dtype=np.int64),
        kind=np.tile(batch.kind, copies),
        sweep_id=np.concatenate([batch.sweep_id + i * nsweep for i in k]),
        t=np.tile(batch.t, copies),
        xyz=xyz,
        score=np.tile(batch.score, copies),
        area=np.tile(batch.area, copies),
        angle_deg=np.tile(batch.angle_deg, copies),
        n_points=np.tile(batch.n_points, copies),
        poly_coords=coords,
        poly_offsets=offsets,
        waypoint=None if batch.waypoint is None else np.tile(batch.waypoint, copies),
    )
