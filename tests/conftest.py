"""Puts the repository root on ``sys.path`` so that ``from tests.support.<module> import …`` works
however pytest is started (``python -m pytest``, ``.venv/bin/pytest``, from any folder)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[1])
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
