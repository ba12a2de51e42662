"""Side-by-side table tracking: :func:`track_groups`, :func:`~hcviz.reasoning.tables.track_rows` on
many independent groups of candidates at once, one vectorised step for all groups (a table-rule move
re-tracks the touched components this way; :class:`hcviz.reasoning.incremental.TableTracking`)."""

from __future__ import annotations

import numpy as np
import shapely

from hcviz.reasoning._geom import concat_ranges, points_in_rings
from hcviz.reasoning.tables import TableRows, Track, track_rows


def _boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether boxes ``a[i]`` and ``b[i]`` (N, 4) overlap or touch (the tracking's box test)."""
    typed: np.ndarray = (
        (a[:, 0] <= b[:, 2]) & (a[:, 2] >= b[:, 0]) & (a[:, 1] <= b[:, 3]) & (a[:, 3] >= b[:, 1])
    )
    return typed


def track_groups(table_rows: TableRows, rows: np.ndarray, group: np.ndarray) -> list[Track]:
    """:func:`track_rows` on ``rows``, each group of rows (``group[i]`` is ``rows[i]``'s) tracked
    side by side, one vectorised step for all groups at a time.

    Exact for any grouping: within a group the steps are those of :func:`track_rows`, in its
    order; a group whose tracks would merge is tracked by :func:`track_rows` instead; and when
    two groups' tables end up with overlapping boxes (the groups might have met) all rows are
    tracked by :func:`track_rows`. Otherwise no step of one group ever saw another's rows or
    tracks in :func:`track_rows` either (a track's box lies in its table's box, an observation's
    in its table's), so the result is the same. Fast when groups are many and small (a rule
    move re-tracking many components of one or two tables each)."""
    m = len(rows)
    if m == 0:
        return []
    t_rows = table_rows.t[rows]
    if (t_rows[1:] >= t_rows[:-1]).all():  # already in time order (a stable sort keeps it)
        o = np.arange(m)
    else:
        o = np.argsort(t_rows, kind="stable")
    order = rows[o]
    grp = np.asarray(group, np.int64)[o]
    if grp.min() >= 0 and grp.max() <= 4 * m:  # small labels: numbered 0.. by a count
        present = np.bincount(grp) > 0
        g = (np.cumsum(present) - 1)[grp]
    else:
        g = np.unique(grp, return_inverse=True)[1].reshape(-1)
    n_g = int(g.max()) + 1
    cen = table_rows.cen[order]
    box = table_rows.box[order]
    coords = table_rows.coords
    vstart = table_rows.start[order]
    vlen = table_rows.length[order]

    def vertices(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The vertices of the observations at ``pos``, and each vertex's index into ``pos``."""
        idx, which = concat_ranges(vstart[pos], vstart[pos] + vlen[pos])
        return coords[idx], which

    def hulls_of(pts: np.ndarray, which: np.ndarray, k: np.ndarray) -> None:
        """Tracks ``k`` get the hulls of their points (``which``: index into ``k``), as ``table_hull``."""
        h = shapely.convex_hull(shapely.linestrings(pts, indices=which))
        shapely.prepare(h)
        hulls[k] = h
        tcen[k] = shapely.get_coordinates(shapely.centroid(h))
        tbox[k] = shapely.bounds(h)

    # each group's positions, in time order (a stable sort: radix for 16-bit labels)
    by_g = np.argsort(g.astype(np.int16) if n_g < 2**15 else g, kind="stable")
    gcut = np.searchsorted(g[by_g], np.arange(n_g + 1))
    owner = np.full(m, -1, np.int64)
    hulls = np.empty(m, dtype=object)
    tcen = np.zeros((m, 2))
    tbox = np.zeros((m, 4))
    tgroup = np.zeros(m, np.int64)
    n_tracks = 0
    active = np.full(n_g, -1, np.int64)  # the track each group is growing
    finished = np.zeros(n_g, bool)  # every observation of the group is in a track
    fallback = np.zeros(n_g, bool)  # tracks of the group would merge: track_rows tracks it
    while True:
        # a seed for each group that grows no track: its earliest unassigned observation
        need = np.flatnonzero((active < 0) & ~finished & ~fallback)
        if len(need):
            key = np.where(owner[by_g] < 0, by_g, m)
            first = np.minimum.reduceat(key, gcut[:-1])[need]
            finished[need[first >= m]] = True
            sg, sp = need[first < m], first[first < m]
            ids = np.arange(n_tracks, n_tracks + len(sg))
            n_tracks += len(sg)
            owner[sp] = ids
            tgroup[ids] = sg
            active[sg] = ids
            if len(ids):
                pts, which = vertices(sp)
                hulls_of(pts, which, ids)
        act = np.flatnonzero(active >= 0)
        if len(act) == 0:
            break
        k = active[act]
        # 1. each growing track against the unassigned observations of its group
        slot, which = concat_ranges(gcut[act], gcut[act + 1])
        pk, pj = k[which], by_g[slot]
        keep = owner[pj] < 0
        pk, pj = pk[keep], pj[keep]
        keep = _boxes_overlap(box[pj], tbox[pk])
        pk, pj = pk[keep], pj[keep]
        if len(pj):
            hit = shapely.intersects_xy(hulls[pk], cen[pj, 0], cen[pj, 1])
            open_ = np.flatnonzero(~hit)  # the other half of the rule, where it still decides
            if len(open_):
                q, r = pk[open_], pj[open_]
                vpts, _ = vertices(r)
                hit[open_] = points_in_rings(tcen[q, 0], tcen[q, 1], vpts, vlen[r])
            pk, pj = pk[hit], pj[hit]
        grew = np.zeros(n_tracks, bool)
        grew[pk] = True
        active[act[~grew[k]]] = -1  # found none: the track is complete
        if len(pj) == 0:
            continue
        owner[pj] = pk
        # the pairs come in one run per track, each run in time order; per track, its hull's
        # coordinates and then the joining observations' vertices, as track_rows hulls them
        run = np.flatnonzero(np.r_[True, pk[1:] != pk[:-1]])
        gk = pk[run]
        nh = shapely.get_num_coordinates(hulls[gk])
        nv = np.add.reduceat(vlen[pj], run)
        block = np.cumsum(nh + nv) - (nh + nv)
        pts = np.empty((int((nh + nv).sum()), 2))
        hpos, _ = concat_ranges(block, block + nh)
        pts[hpos] = shapely.get_coordinates(hulls[gk])
        vpos, _ = concat_ranges(block + nh, block + nh + nv)
        vidx, _ = concat_ranges(vstart[pj], vstart[pj] + vlen[pj])
        pts[vpos] = coords[vidx]
        hulls_of(pts, np.repeat(np.arange(len(gk)), nh + nv), gk)
        # 2. a grown track against the other tracks of its group: a merge leaves it to track_rows
        trk = np.arange(n_tracks)
        tg = tgroup[:n_tracks]
        t_by = trk[np.argsort(tg, kind="stable")]
        tcut = np.searchsorted(tg[t_by], np.arange(n_g + 1))
        gg = tgroup[gk]
        slot, which = concat_ranges(tcut[gg], tcut[gg + 1])
        a, b = gk[which], t_by[slot]
        keep = (a != b) & _boxes_overlap(tbox[a], tbox[b])
        a, b = a[keep], b[keep]
        if len(a):
            hit = shapely.intersects_xy(hulls[a], tcen[b, 0], tcen[b, 1]) | shapely.intersects_xy(
                hulls[b], tcen[a, 0], tcen[a, 1]
            )
            bad = np.unique(tgroup[a[hit]])
            fallback[bad] = True
            active[bad] = -1

    # the tables: the side-by-side tracks, and track_rows' on the groups left to it
    fb = fallback[g]
    side = np.flatnonzero(~fallback[tgroup[:n_tracks]])
    pos = np.flatnonzero(~fb)
    rt = owner[pos]
    s = np.argsort(rt, kind="stable")
    pos, rt = pos[s], rt[s]
    cut = np.searchsorted(rt, side)
    cut = np.append(cut, len(pos))
    z, t = table_rows.z[order], table_rows.t[order]
    members = order[pos]
    members.flags.writeable = False  # shared by the tracks' views
    zs = z[pos]
    if len(side):  # min and max per track (every track has members): exact in any grouping
        lo_t, hi_t = (
            np.minimum.reduceat(t[pos], cut[:-1]).tolist(),
            np.maximum.reduceat(t[pos], cut[:-1]).tolist(),
        )
    else:
        lo_t = hi_t = []
    tracks = [
        Track(
            polygon=hulls[k], members=members[a:b], height=float(zs[a:b].mean()), first_seen=f, last_seen=la
        )
        for k, a, b, f, la in zip(side.tolist(), cut[:-1].tolist(), cut[1:].tolist(), lo_t, hi_t)
    ]
    first = pos[cut[:-1]].tolist()  # each side-by-side table's earliest member
    boxes = [tbox[side]]
    label = [tgroup[side]]
    if fb.any():
        rest = track_rows(table_rows, order[fb])
        rank = np.empty(m, np.int64)
        rank[o] = np.arange(m)  # rows[i] is at position rank[i]
        srt = np.argsort(rows, kind="stable")
        firsts = np.array([tr.members[0] for tr in rest], np.int64)
        first += rank[srt[np.searchsorted(rows[srt], firsts)]].tolist()
        tracks += rest
        boxes.append(np.array([tr.polygon.bounds for tr in rest], float).reshape(-1, 4))
        label.append(np.full(len(rest), n_g))  # one group: track_rows saw them together
    bx, lab = np.concatenate(boxes), np.concatenate(label)
    if len(bx) > 1:
        geoms: np.ndarray = np.asarray(shapely.box(*bx.T), dtype=object)
        i, j = shapely.STRtree(geoms).query(geoms)  # envelope candidates, then the exact box test
        met = (lab[i] != lab[j]) & _boxes_overlap(bx[i], bx[j])
        if met.any():
            return track_rows(table_rows, rows)
    return [tracks[i] for i in np.argsort(np.asarray(first, np.int64), kind="stable").tolist()]
