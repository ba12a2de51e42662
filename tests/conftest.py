"""Puts the repository root on ``sys.path`` so that ``from tests.support.<module> import …`` works
however pytest is started (``python -m pytest``, ``.venv/bin/pytest``, from any folder)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[1])
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


import pytest  # noqa: E402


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
