"""hcviz.blas: numpy's BLAS on one thread while a sweep is perceived, then as before."""

from __future__ import annotations

import threading

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from hcviz.blas import one_blas_thread


def _blas_threads() -> list[int]:
    return [int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_thread_inside_the_previous_setting_after() -> None:
    with threadpool_limits(2, user_api="blas"):
        assert set(_blas_threads()) == {2}
        with one_blas_thread():
            assert set(_blas_threads()) == {1}
            with one_blas_thread():  # nested: still one, and the inner exit restores nothing
                pass
            assert set(_blas_threads()) == {1}
        assert set(_blas_threads()) == {2}


def test_a_perception_thread_gets_one_thread_and_gives_the_setting_back() -> None:
    seen: list[list[int]] = []

    def perceive() -> None:
        with one_blas_thread():
            seen.append(_blas_threads())

    with threadpool_limits(2, user_api="blas"):
        pass  # the main thread's limit is given up: another thread may control the pool
    for _ in range(2):  # a second thread after the first: its limit takes effect as well
        t = threading.Thread(target=perceive)
        t.start()
        t.join()
        seen.append(_blas_threads())
    assert [set(s) for s in seen] == [{1}, {2}, {1}, {2}]


def test_an_error_inside_still_restores() -> None:
    with threadpool_limits(2, user_api="blas"):
        try:
            with one_blas_thread():
                raise RuntimeError("boom")
        except RuntimeError:
            pass
        assert set(_blas_threads()) == {2}


def test_the_products_perception_uses_are_bit_for_bit_the_same_on_one_thread() -> None:
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(400_000, 3)).astype(np.float32) * 7.0
    rot = rng.normal(size=(3, 3)).astype(np.float32)
    normal = rng.normal(size=3)
    with threadpool_limits(2, user_api="blas"):
        many = (pts @ rot.T + rot[0], pts.astype(np.float64) @ normal)
    with one_blas_thread():
        one = (pts @ rot.T + rot[0], pts.astype(np.float64) @ normal)
    assert all(np.array_equal(a, b) for a, b in zip(many, one))


def test_an_in_process_simulation_gives_the_blas_setting_back(tmp_path) -> None:
    """simulate(workers=1) renders in this process on one BLAS thread; afterwards the setting is
    as before and a perception thread can limit it again (threadpoolctl lets one thread at a time
    control OpenBLAS: the simulator's limit, never released, made every later one a no-op)."""
    from hcviz.sim.simulate import simulate

    with threadpool_limits(2, user_api="blas"):
        pass
    before = _blas_threads()
    simulate(
        "replica", 1, tmp_path / "r.mcap", max_sweeps=1, progress=False, workers=1, width=160, height=120
    )
    assert set(_blas_threads()) == set(before)
    seen: list[list[int]] = []

    def perceive() -> None:
        with one_blas_thread():
            seen.append(_blas_threads())

    t = threading.Thread(target=perceive)
    t.start()
    t.join()
    assert [set(s) for s in seen] == [{1}]
