"""Training and evaluation frames for the built-in detector, rendered by the office simulator.

Worlds (documented in docs/detector.md):

* training: ``random:SEED`` worlds with SEED >= :data:`TRAIN_SEED_BASE` (1000) only — never the
  replica office, never the evaluation seeds;
* evaluation: the held-out worlds :data:`EVAL_SEEDS` (500–504), seen from the robot's own patrol
  viewpoints (waypoints, head height 1.7 m, the "complete" pan-tilt pattern);
* tests: :data:`TEST_SEED` (777), neither trained nor evaluated on.

Domain randomisation per training scene: the renderer's seed (materials of walls, floors, tables,
chairs, people, clutter), clutter on/off, distractors and extra chair kinds (85 % of scenes:
pictures, posters, windows, screens, bookshelves, coat racks, globes, lamps, fans, toys, plants as
hard negatives; armchairs and stools; ``hcviz.sim.distractors``), procedural textures over whole
instances (70 % of frames) and camera effects (exposure, colour cast, vignetting, motion blur, JPEG), the time of day (lighting, who is there, chair layout);
cameras at waypoints (jittered), mostly on the robot's own head at its pattern's tilts so that
objects are cut by the image border as in a sweep, and free cameras (height 1.2–1.9 m, tilt
−40…+20°, negative looks down) at random floor points (see :func:`_training_pose`). Labels come from the renderer's instance
masks: an object with ``MIN_VISIBLE`` visible pixels and at most ``MAX_OCCLUDED`` occlusion is a
positive; smaller or more occluded visible objects are *ignored* (no loss either way).

No torch in this module (it runs in worker processes).
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hcviz.geometry import CameraIntrinsics, pan_tilt_camera_pose

CLASSES: tuple[str, ...] = ("chair", "person")
TRAIN_SEED_BASE = 1000
EVAL_SEEDS: tuple[int, ...] = (500, 501, 502, 503, 504)
TEST_SEED = 777
HEAD_HEIGHT = 1.7
"""Camera height of the robot's head (m), for evaluation viewpoints."""
MIN_VISIBLE = 400
"""Visible pixels (at 640 × 480) for an object to be a positive."""
MIN_IGNORE = 40
"""Visible objects smaller than MIN_VISIBLE but with at least this many pixels are ignored."""
MAX_OCCLUDED = 0.6
"""Objects more occluded than this are ignored."""
OUT_W, OUT_H = 320, 240
DATASET_VERSIONS = (4, 5)
"""The training-data generators: 4, the offices as the simulator renders them (the shipped
weights' data); 5, with distractors, extra chair kinds, procedural textures and camera effects
(``hcviz.sim.distractors``; measured in docs/detector.md, not better on simulated offices)."""
DATASET_VERSION = 4
"""The generator ``hcviz train-detector`` uses by default: the one the shipped weights came from."""
RETEXTURE_P = 0.7
"""Share of training frames whose instances get procedural textures (:func:`hcviz.sim.distractors.retexture`)."""
CALIBRATION_OFFSET = 50000
"""World-seed offset of the frames the score calibration uses (never trained on)."""


@dataclass
class FrameLabels:
    """Boxes of one frame at 320 × 240: (K, 4) u0 v0 u1 v1, class index, ignore flag, occlusion."""

    boxes: np.ndarray
    classes: np.ndarray
    ignore: np.ndarray
    occluded: np.ndarray
    visible: np.ndarray
    ids: list[str]


def labels_from_render(renderer, result, scale: float = OUT_W / 640.0) -> FrameLabels:
    """Boxes of the chairs and people in a render (from the instance mask), scaled to 320 × 240."""
    ents = renderer.boxes(result, MIN_IGNORE, occlusion=True)
    boxes, cls, ign, occ, vis, ids = [], [], [], [], [], []
    for e in ents:
        u0, v0, u1, v1 = e["box"]
        boxes.append([u0 * scale, v0 * scale, (u1 + 1) * scale, (v1 + 1) * scale])
        cls.append(CLASSES.index(e["kind"]))
        o = float(e.get("occluded", 0.0))
        ign.append(e["visible_pixels"] < MIN_VISIBLE or o > MAX_OCCLUDED)
        occ.append(o)
        vis.append(int(e["visible_pixels"]))
        ids.append(str(e["id"]))
    return FrameLabels(
        np.asarray(boxes, np.float32).reshape(-1, 4),
        np.asarray(cls, np.int64),
        np.asarray(ign, bool),
        np.asarray(occ, np.float32),
        np.asarray(vis, np.int64),
        ids,
    )


def _free_points(world, rng: np.random.Generator, n: int, state) -> list[tuple[float, float]]:
    """Random floor points inside rooms, clear of walls, tables, surfaces, chairs and people."""
    from shapely.geometry import Point, Polygon
    from shapely.ops import unary_union

    rooms = [Polygon(r.polygon).buffer(-0.35) for r in world.rooms]
    rooms = [r for r in rooms if not r.is_empty]
    if not rooms:
        return []
    blocked = unary_union(
        [Polygon(t.polygon).buffer(0.35) for t in world.tables]
        + [Polygon(s.polygon).buffer(0.35) for s in world.surfaces]
        + [Point(c.x, c.y).buffer(0.45) for c in state.chairs]
        + [Point(p.x, p.y).buffer(0.45) for p in state.people]
    )
    area = np.array([r.area for r in rooms])
    out: list[tuple[float, float]] = []
    for _ in range(n * 30):
        if len(out) >= n:
            break
        r = rooms[int(rng.choice(len(rooms), p=area / area.sum()))]
        x0, y0, x1, y1 = r.bounds
        p = Point(rng.uniform(x0, x1), rng.uniform(y0, y1))
        if r.contains(p) and not blocked.contains(p):
            out.append((p.x, p.y))
    return out


def _scene_time(rng: np.random.Generator) -> float:
    from hcviz.sim.patrol import start_epoch

    day = int(rng.integers(0, 28))
    hour = float(rng.uniform(8.5, 17.5)) if rng.random() < 0.85 else float(rng.uniform(0, 24))
    return start_epoch("2026-03-02") + day * 86400.0 + hour * 3600.0


ROBOT_TILTS_DEG = (-30.0, 0.0, 30.0)
ROBOT_TILT_P = (0.45, 0.4, 0.15)


def _training_pose(
    rng: np.random.Generator,
    x: float,
    y: float,
    people: list[tuple[float, float]],
    chairs: list[tuple[float, float]],
    robot_like: bool,
) -> np.ndarray:
    """A camera pose (map → optical) for a training frame at (x, y).

    ``robot_like``: the robot's own head (``hcviz.sim.simulate.RobotModel``, pan axis height
    jittered ±0.1 m) at the tilts of its pan-tilt patterns (−30, 0, +30° ± 5°), panned anywhere
    or roughly towards an object (so objects are often cut by the image border, as in a sweep).
    Otherwise a free camera: height 1.2–1.9 m, tilt −40…+20°, aimed at a person (60 %), a chair
    (25 %) or anywhere.
    """
    u = rng.random()
    pool = people if (people and u < 0.6) else chairs if (chairs and u < 0.85) else []
    if robot_like:
        from hcviz.sim.simulate import RobotModel, planar_pose

        robot = RobotModel(pan_height=float(1.65 + rng.uniform(-0.1, 0.1)))
        tilt = float(rng.choice(ROBOT_TILTS_DEG, p=ROBOT_TILT_P) + rng.normal(0, 5.0))
        if pool and rng.random() < 0.6:
            tx, ty = pool[int(rng.integers(0, len(pool)))]
            pan = float(np.degrees(np.arctan2(ty - y, tx - x)) + rng.normal(0, 25.0))
        else:
            pan = float(rng.uniform(-180.0, 180.0))
        T: np.ndarray = planar_pose(x, y, 0.0) @ robot.T_base_camera(pan, tilt)
        return T
    if pool:
        tx, ty = pool[int(rng.integers(0, len(pool)))]
        pan = float(np.arctan2(ty - y, tx - x) + rng.normal(0, np.radians(15)))
    else:
        pan = float(rng.uniform(-np.pi, np.pi))
    tilt_deg = float(rng.uniform(-40.0, 20.0))
    height = float(rng.uniform(1.2, 1.9))
    return pan_tilt_camera_pose(x, y, height, pan, np.radians(-tilt_deg))


def render_training_chunk(
    world_seed: int, chunk: int, n_frames: int, frames_per_scene: int = 12, version: int = DATASET_VERSION
) -> tuple[np.ndarray, list[FrameLabels]]:
    """``n_frames`` training frames of world ``random:world_seed`` (deterministic in its arguments),
    made by generator ``version`` (:data:`DATASET_VERSIONS`).

    Returns (N, 240, 320, 3) uint8 images (rendered at 640 × 480, resized with area filtering) and
    their labels. Frames without any chair or person are kept with probability 0.25.
    """
    if world_seed < TRAIN_SEED_BASE:
        raise ValueError(f"training worlds must have seeds >= {TRAIN_SEED_BASE}, got {world_seed}")
    if version not in DATASET_VERSIONS:
        raise ValueError(f"training data version must be one of {DATASET_VERSIONS}, got {version}")
    widened = version >= 5
    from hcviz.sim.distractors import camera_effects, retexture
    from hcviz.sim.dynamics import scene_at
    from hcviz.sim.render import OfficeRenderer
    from hcviz.sim.worldfile import load_world

    world = load_world(f"random:{world_seed}")
    intr = CameraIntrinsics.xtion()
    rng = np.random.default_rng([world_seed, chunk, version])
    images: list[np.ndarray] = []
    labels: list[FrameLabels] = []
    attempts = 0
    while len(images) < n_frames and attempts < n_frames * 8:
        mat_seed = int(rng.integers(0, 2**31))
        clutter = bool(rng.random() < 0.8)
        variety = widened and bool(rng.random() < 0.85)
        renderer = OfficeRenderer(world, intr, seed=mat_seed, clutter=clutter, variety=variety)
        # people are the rarer class: most scenes take the busiest of three random times
        states = [scene_at(world, _scene_time(rng), world_seed) for _ in range(3)]
        state = max(states, key=lambda st: len(st.people)) if rng.random() < 0.7 else states[0]
        renderer.set_state(state)
        n_wp = frames_per_scene // 2
        spots = [
            (w.x + rng.normal(0, 0.25), w.y + rng.normal(0, 0.25))
            for w in (world.waypoints[int(i)] for i in rng.integers(0, len(world.waypoints), n_wp))
        ]
        spots += _free_points(world, rng, frames_per_scene - n_wp, state)
        chairs = [(c.x, c.y) for c in state.chairs]
        people = [(p.x, p.y) for p in state.people]
        for k, (x, y) in enumerate(spots):
            if len(images) >= n_frames:
                break
            attempts += 1
            t = _training_pose(rng, x, y, people, chairs, robot_like=k < n_wp and rng.random() < 0.75)
            res = renderer.render(t, rng=np.random.default_rng(rng.integers(0, 2**31)))
            lab = labels_from_render(renderer, res)
            if len(lab.boxes) == 0 and rng.random() > 0.25:
                continue
            color = res.color
            if widened:
                if rng.random() < RETEXTURE_P:
                    color = retexture(color, res.instance, res.labels, rng)
                color = camera_effects(color, rng)
            images.append(cv2.resize(color, (OUT_W, OUT_H), interpolation=cv2.INTER_AREA))
            labels.append(lab)
    return np.stack(images) if images else np.zeros((0, OUT_H, OUT_W, 3), np.uint8), labels


def _chunk_task(args: tuple[int, int, int, str, int]) -> str:
    world_seed, chunk, n, path, version = args
    if not Path(path).exists():
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        imgs, labs = render_training_chunk(world_seed, chunk, n, version=version)
        save_chunk(Path(path), imgs, labs)
    return path


def save_chunk(path: Path, images: np.ndarray, labels: list[FrameLabels]) -> None:
    """Write a chunk of frames (npz, atomically)."""
    n = [len(lab.boxes) for lab in labels]

    def cat(name: str, dt, shape: tuple[int, ...]) -> np.ndarray:
        if labels and sum(n):
            return np.concatenate([getattr(lab, name) for lab in labels]).astype(dt)
        return np.zeros(shape, dt)

    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        images=images,
        counts=np.asarray(n, np.int64),
        boxes=cat("boxes", np.float32, (0, 4)),
        classes=cat("classes", np.int64, (0,)),
        ignore=cat("ignore", bool, (0,)),
        occluded=cat("occluded", np.float32, (0,)),
        visible=cat("visible", np.int64, (0,)),
    )
    os.replace(tmp, path)


def load_chunk(path: Path) -> tuple[np.ndarray, list[FrameLabels]]:
    """Read a chunk written by :func:`save_chunk`."""
    z = np.load(path)
    off = np.concatenate([[0], np.cumsum(z["counts"])])
    labs = [
        FrameLabels(
            z["boxes"][a:b], z["classes"][a:b], z["ignore"][a:b], z["occluded"][a:b], z["visible"][a:b], []
        )
        for a, b in zip(off[:-1], off[1:])
    ]
    return z["images"], labs


def build_training_set(
    cache_dir: Path,
    n_frames: int,
    seed: int = 0,
    workers: int = 2,
    chunk_frames: int = 48,
    progress=None,
    world_offset: int = 0,
    version: int = DATASET_VERSION,
) -> tuple[np.ndarray, list[FrameLabels]]:
    """Render (or load from ``cache_dir``) ``n_frames`` training frames of generator ``version``,
    ``chunk_frames`` per world.

    Chunk ``i`` comes from world ``random:(1000 + seed * 100000 + world_offset + i)`` (the score
    calibration uses ``world_offset`` = CALIBRATION_OFFSET); chunks are cached by name,
    so an interrupted build resumes. Deterministic in (n_frames, seed, chunk_frames).
    """
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    n_chunks = -(-n_frames // chunk_frames)
    tasks = []
    for i in range(n_chunks):
        ws = TRAIN_SEED_BASE + seed * 100000 + world_offset + i
        n = min(chunk_frames, n_frames - i * chunk_frames)
        tag = hashlib.sha1(f"{version}-{ws}-{n}".encode()).hexdigest()[:8]
        tasks.append((ws, 0, n, str(cache_dir / f"chunk_{ws}_{n}_{tag}.npz"), version))
    paths: list[str] = []
    if workers <= 1:
        for k, task in enumerate(tasks):
            paths.append(_chunk_task(task))
            if progress:
                progress(k + 1, len(tasks))
    else:
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        ) as pool:
            for k, p in enumerate(pool.map(_chunk_task, tasks)):
                paths.append(p)
                if progress:
                    progress(k + 1, len(tasks))
    images, labels = [], []
    for p in paths:
        im, lab = load_chunk(Path(p))
        images.append(im)
        labels.extend(lab)
    return np.concatenate(images), labels


# ------------------------------------------------------------------------------------ evaluation


@dataclass
class EvalFrame:
    """One evaluation frame: the 640 × 480 render, its labels (at 640 × 480) and its pose."""

    color: np.ndarray
    depth: np.ndarray
    labels: FrameLabels
    T_map_camera: np.ndarray
    sweep_key: tuple[int, int]
    chair_positions: dict[str, tuple[float, float]]
    """True (x, y) of the chairs visible in this frame."""


def eval_sweeps(world_seed: int, n_sweeps: int = 3, pattern: str = "complete"):
    """The evaluation sweeps of world ``random:world_seed``: (world, [(PlannedSweep, SceneState)]).

    Among the patrol sweeps of the first three days, the ``n_sweeps`` with the most chairs and
    people (people count twice) within 4 m of the waypoint, at distinct waypoints where possible.
    """
    from hcviz.sim.dynamics import scene_at
    from hcviz.sim.patrol import patrol_schedule
    from hcviz.sim.worldfile import load_world

    world = load_world(f"random:{world_seed}")
    sched = patrol_schedule(world, 3, world_seed, pattern=pattern)

    def near(ps, st) -> int:
        wx, wy = ps.waypoint.x, ps.waypoint.y
        n_c = sum(1 for c in st.chairs if (c.x - wx) ** 2 + (c.y - wy) ** 2 <= 16.0)
        n_p = sum(1 for p in st.people if (p.x - wx) ** 2 + (p.y - wy) ** 2 <= 16.0)
        return n_c + 2 * n_p

    scored = sorted(
        (
            (-near(ps, st), ps.sweep_id, ps, st)
            for ps in sched
            for st in [scene_at(world, ps.start_t, world_seed)]
        ),
        key=lambda s: (s[0], s[1]),
    )
    chosen, seen = [], set()
    for _, _, ps, st in scored:
        if ps.waypoint.id not in seen:
            chosen.append((ps, st))
            seen.add(ps.waypoint.id)
        if len(chosen) >= n_sweeps:
            break
    for _, _, ps, st in scored:  # fewer waypoints than sweeps asked: repeat waypoints
        if len(chosen) >= n_sweeps:
            break
        if all(ps.sweep_id != c[0].sweep_id for c in chosen):
            chosen.append((ps, st))
    return world, chosen


def patrol_eval_frames(
    world_seed: int, rank: int, n_sweeps: int = 3, frame_step: int = 1, pattern: str = "complete"
):
    """Yield the :class:`EvalFrame` of evaluation sweep ``rank`` of world ``random:world_seed``:
    every ``frame_step``-th frame of its pan-tilt pattern, from the robot's pose at the waypoint
    (``hcviz.sim.simulate.RobotModel``: camera 1.70 m above the floor at tilt 0)."""
    from hcviz.sim.render import OfficeRenderer

    world, chosen = eval_sweeps(world_seed, n_sweeps, pattern)
    if rank >= len(chosen):
        return
    ps, st = chosen[rank]
    from hcviz.sim.dynamics import day_index
    from hcviz.sim.simulate import RobotModel, planar_pose, robot_poses

    robot = RobotModel()
    true, pub, _ = robot_poses(
        robot, world_seed, ps.sweep_id, ps.waypoint.x, ps.waypoint.y, day_index(ps.start_t)
    )
    renderer = OfficeRenderer(world, CameraIntrinsics.xtion(), seed=world_seed, clutter=True)
    renderer.set_state(st)
    chairs = {c.id: (c.x, c.y) for c in st.chairs}
    for i, (pan, tilt) in enumerate(ps.frames):
        if i % frame_step:
            continue
        t_true = planar_pose(*true) @ robot.T_base_camera(pan, tilt)
        res = renderer.render(t_true, rng=np.random.default_rng([world_seed, ps.sweep_id, i]))
        lab = labels_from_render(renderer, res, scale=1.0)
        vis_chairs = {cid: chairs[cid] for cid, k in zip(lab.ids, lab.classes) if k == 0 and cid in chairs}
        # lifting uses the published (AMCL-like, slightly wrong) pose, as perception would
        t_pub = planar_pose(*pub) @ robot.T_base_camera(pan, tilt)
        yield EvalFrame(res.color, res.depth, lab, t_pub, (world_seed, ps.sweep_id), vis_chairs)
