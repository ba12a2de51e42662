"""Helpers for the tests and the benchmarks (not shipped in the wheel).

* :mod:`tests.support.app_fixtures`: a real MCAP recording with its memory store pre-filled with a
  synthetic month; :class:`~tests.support.app_fixtures.ObservedSource`;
* :mod:`tests.support.browser`: driving the app in headless Chromium (Playwright);
* :mod:`tests.support.box_scenes`: tiny RGB-D scenes of boxes (perception);
* :mod:`tests.support.kth_fixture`: KTH-format rooms (PCD, XML);
* :mod:`tests.support.memory_data`: synthetic sweeps for the store; ``python -m
  tests.support.memory_data write …`` (from the repository root) for the crash test;
* :mod:`tests.support.reasoning_month`: a replica-month-sized observation batch (reasoning);
* :mod:`tests.support.recordings`: small synthetic MCAP recordings (no simulator).

Import them as ``from tests.support.<module> import …``: ``tests/conftest.py`` puts the repository
root on ``sys.path`` under pytest; a benchmark does the same in its first lines.
"""
