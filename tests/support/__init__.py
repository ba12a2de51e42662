"""``hcviz_testkit``: the builders the tests and the benchmarks share (this folder; not in the
hcviz wheel).

* :mod:`hcviz_testkit.app_fixtures`: a real MCAP recording with its memory store pre-filled with a
  synthetic month; :class:`~hcviz_testkit.app_fixtures.ObservedSource`;
* :mod:`hcviz_testkit.browser`: driving the app in headless Chromium (Playwright);
* :mod:`hcviz_testkit.box_scenes`: tiny RGB-D scenes of boxes (perception);
* :mod:`hcviz_testkit.comparisons`: bit-for-bit comparisons of observations and stored rows;
* :mod:`hcviz_testkit.kth_fixture`: KTH-format rooms (PCD, XML);
* :mod:`hcviz_testkit.memory_data`: synthetic sweeps for the store; ``python -m
  hcviz_testkit.memory_data write …`` for the crash test;
* :mod:`hcviz_testkit.onnx_models`: tiny ONNX detectors that output a fixed tensor;
* :mod:`hcviz_testkit.postgres`: a PostgreSQL + PostGIS server of the tests' own;
* :mod:`hcviz_testkit.reasoning_month`: a replica-month-sized observation batch (reasoning);
* :mod:`hcviz_testkit.recordings`: small synthetic MCAP recordings (no simulator).

It is a distribution of its own (``pyproject.toml`` here: ``hcviz-testkit``, the package
``hcviz_testkit`` mapped onto this folder), installed editable beside hcviz by ``make setup``
(``pip install --no-deps -e tests/support``). Tests and benchmarks import
``from hcviz_testkit.<module> import …`` from anywhere, with no ``sys.path`` lines.
"""
