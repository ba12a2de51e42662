"""Fixtures of every test. The helpers shared with the benchmarks are the package ``hcviz_testkit``
(tests/support, installed editable by ``make setup``): ``from hcviz_testkit.<module> import …``."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def _isolated_model_cache(tmp_path_factory: pytest.TempPathFactory):
    """Every test sees an empty model cache of its own (``HCVIZ_CACHE_DIR``) and no mirror, so that
    ``--detector auto`` never depends on what the machine's user pulled into ``~/.cache/hcviz``.
    Tests that pull a model set their own cache folder."""
    import os

    saved = {k: os.environ.get(k) for k in ("HCVIZ_CACHE_DIR", "HCVIZ_MODEL_MIRROR")}
    os.environ["HCVIZ_CACHE_DIR"] = str(tmp_path_factory.mktemp("hcviz-cache"))
    os.environ.pop("HCVIZ_MODEL_MIRROR", None)
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
