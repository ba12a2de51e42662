"""Data shipped inside the package (so that a wheel carries it): the built-in detector's weights
and their metrics. ``hcviz train-detector`` writes here by default."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

DETECTOR_DIR = Path(str(files("hcviz.assets") / "detector"))
"""The folder of the shipped detector: ``weights.pt`` and ``metrics.json``."""
