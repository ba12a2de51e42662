"""Perception spread over the workers of a Dask distributed cluster, writing into PostGIS.

``hcviz process REC --store postgresql://… --cluster local:N`` (a local cluster of N worker
processes on this machine) or ``--cluster tcp://HOST:8786`` (an existing scheduler whose workers
can read the recording's path and reach the database). Sweeps are independent: each is one task
that reads the sweep, runs perception and writes it in one transaction straight into the shared
PostGIS memory. A task whose worker dies is re-run by the scheduler on another worker; writing a
sweep replaces its rows (under a per-sweep lock), so a redone sweep is never doubled, and a task
first skips a sweep that is already stored. Progress is counted for the whole job.

Why Dask and not Ray: the tasks are plain Python functions over files and a database, without
shared actors or GPUs to schedule; ``distributed`` is pure Python on the scientific stack hcviz
already uses (numpy, tornado, cloudpickle), starts a local cluster in-process in seconds, re-runs
the tasks of a lost worker by itself, and a real cluster is one ``dask scheduler`` / ``dask
worker`` command per machine (or SLURM/Kubernetes through dask-jobqueue / dask-kubernetes); Ray
brings a ~100 MB native runtime with its own object store and dashboard for no gain here.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hcviz.errors import HcvizError
from hcviz.params import Params, perception_hash

__all__ = ["parse_cluster", "process_on_cluster"]

_WORKER: dict[Any, Any] = {}
_WORKER_LOCK = threading.Lock()


def parse_cluster(spec: str) -> tuple[str, int | str]:
    """``local:N`` → ("local", N); ``tcp://HOST:PORT`` (or HOST:PORT) → ("address", spec)."""
    m = re.fullmatch(r"local:(\d+)", spec.strip())
    if m:
        n = int(m.group(1))
        if not 1 <= n <= 256:
            raise HcvizError(f"--cluster: local:N needs 1 <= N <= 256, got {spec!r}")
        return "local", n
    if re.fullmatch(r"(tcp|tls|ucx)://[^\s/]+:\d+|[^\s/:]+:\d+", spec.strip()):
        return "address", spec.strip()
    raise HcvizError(f"--cluster: expected local:N or a scheduler address tcp://HOST:PORT, got {spec!r}")


def _worker_state(recording: str, params: Params, url: str, key: str, robot: str, floor: str) -> Any:
    """The reader, store and perception a worker process keeps between its tasks."""
    cache_key = (recording, perception_hash(params.perception), url, key)
    with _WORKER_LOCK:
        state = _WORKER.get(cache_key)
        if state is None:
            from hcviz.memory.postgis import PostGISStore
            from hcviz.perception.detector.plugins import load_detector_for
            from hcviz.perception.sweep import SweepPerception
            from hcviz.recording.open import open_recording

            reader = open_recording(Path(recording), topics=params.perception.topics or None)
            store = PostGISStore(url, recording=key, robot=robot, floor=floor)
            perception = SweepPerception(params.perception, load_detector_for(params.perception))
            state = _WORKER[cache_key] = (reader, store, perception, threading.Lock())
    return state


def perceive_sweep(
    recording: str, params: Params, url: str, key: str, robot: str, floor: str, sweep_id: int
) -> tuple[int, list[str], bool]:
    """One task: perception of one sweep into the memory; (sweep id, warnings, whether it ran —
    False when it was stored already, e.g. by the try before a worker died)."""
    from hcviz.workflows.process import ProcessReport, perceive_and_store

    reader, store, perception, lock = _worker_state(recording, params, url, key, robot, floor)
    phash = perception_hash(params.perception)
    with lock:
        stored = store.sweep(sweep_id)
        if stored is not None and stored.params_hash == phash and stored.status == "done":
            return sweep_id, [], False
        report = ProcessReport(total=1, processed=0, skipped=0, sweep_ids=[sweep_id])
        perceive_and_store(perception, reader.read_sweep(sweep_id), store, phash, report)
    return sweep_id, report.warnings, True


def process_on_cluster(
    recording: Path,
    params: Params,
    url: str,
    cluster: str,
    *,
    sweep_ids: Sequence[int] | None = None,
    robot: str | None = None,
    floor: str | None = None,
    progress: bool = True,
    retries: int = 2,
    on_sweep: Callable[[int, Any], None] | None = None,
) -> Any:
    """Perception of ``recording``'s sweeps (all, or ``sweep_ids``) on a Dask cluster into the
    PostGIS memory at ``url``; returns a :class:`hcviz.workflows.process.ProcessReport`. Sweeps stored
    already are skipped (shelved ones restored), as in :func:`hcviz.workflows.process.process_recording`.
    ``on_sweep(sweep_id, client)``: called as each sweep finishes (tests kill a worker there)."""
    import time

    from hcviz.memory.open import open_memory, recording_key
    from hcviz.recording.open import open_recording
    from hcviz.workflows.process import ProcessReport, check_recording, choose_detector_for

    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - the extra is not installed
        raise HcvizError("--cluster: install the 'cluster' extra (dask, distributed)") from None
    kind, arg = parse_cluster(cluster)
    started = time.perf_counter()
    params, choice = choose_detector_for(params, recording)  # the workers get the concrete spec
    index = open_recording(Path(recording), topics=params.perception.topics or None).sweep_index()
    wanted = {s.sweep_id for s in index} if sweep_ids is None else {int(s) for s in sweep_ids}
    phash = perception_hash(params.perception)
    store = open_memory(url, recording, robot=robot, floor=floor)
    try:
        check_recording(store, recording)  # a replaced recording's rows go to the shelf first
        done = store.done_sweep_ids(phash) & wanted
        shelved = (store.shelved(phash) & wanted) - done
        if shelved:
            store.check_writable()
            done |= {sid for sid in sorted(shelved) if store.restore(sid, phash)}
        store.check_writable()
        robot_, floor_ = str(getattr(store, "robot", robot)), str(getattr(store, "floor", floor))
    finally:
        store.close()
    todo = sorted(s.sweep_id for s in index if s.sweep_id in wanted and s.sweep_id not in done)
    report = ProcessReport(
        total=len(wanted), processed=0, skipped=len(done), sweep_ids=sorted(wanted), detector=choice
    )
    report.restored = len(shelved & done)
    if not todo:
        report.seconds = time.perf_counter() - started
        return report
    local = None
    if kind == "local":
        local = LocalCluster(
            n_workers=int(arg), threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
        )
        client = Client(local)
    else:
        client = Client(str(arg), timeout=30)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"perception {Path(recording).name} on {cluster}", unit="sweep")
    try:
        key = recording_key(recording)
        futures = [
            client.submit(
                perceive_sweep,
                str(Path(recording).resolve()),
                params,
                url,
                key,
                robot_,
                floor_,
                sid,
                key=f"hcviz-sweep-{phash}-{sid}",
                retries=retries,
                pure=False,
            )  # fmt: skip
            for sid in todo
        ]
        for fut in as_completed(futures):
            sid, warnings, ran = fut.result()
            report.processed += int(ran)
            report.skipped += int(not ran)
            report.warnings.extend(warnings)
            if bar is not None:
                bar.update(1)
            if on_sweep is not None:
                on_sweep(sid, client)
    finally:
        if bar is not None:
            bar.close()
        client.close()
        if local is not None:
            local.close()
    report.seconds = time.perf_counter() - started
    return report
