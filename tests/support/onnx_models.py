"""Tiny ONNX detectors for the detector tests: a model that ignores its input and outputs a fixed
tensor (exported with torch; needs the ``onnx`` package of the dev extra for metadata), and the
letterbox arithmetic and image that go with it."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

INPUT_SIZE = 320
"""The tiny models' square input (pixels)."""


class _Constant(torch.nn.Module):
    def __init__(self, out: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("out", torch.as_tensor(out, dtype=torch.float32))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.out + images.mean() * 0.0


def export_constant_model(
    path: Path,
    out: np.ndarray,
    input_shape: tuple[int, ...] = (1, 3, INPUT_SIZE, INPUT_SIZE),
    names: dict | None = None,
    input_name: str = "images",
    output_name: str = "output0",
) -> Path:
    """An ONNX model that ignores its input and outputs ``out``; ``names``: Ultralytics metadata."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            _Constant(out),
            (torch.zeros(input_shape),),
            str(path),
            input_names=[input_name],
            output_names=[output_name],
            dynamo=False,
            opset_version=17,
        )
    if names is not None:
        import onnx

        m = onnx.load(str(path))
        entry = m.metadata_props.add()
        entry.key, entry.value = "names", repr(names)
        onnx.save(m, str(path))
    return path


def letterbox_centre(box, top: float = 80.0, r: float = 1.6) -> tuple[float, float, float, float]:
    """Image box → (cx, cy, w, h) in the network input of the centred letterbox (a 200 × 100 image
    in a 320 input: r = 1.6, placed at y = 80)."""
    x0, y0, x1, y1 = box
    return ((x0 + x1) / 2 * r, (y0 + y1) / 2 * r + top, (x1 - x0) * r, (y1 - y0) * r)


def noise_image(height: int = 100, width: int = 200) -> np.ndarray:
    """A fixed random RGB image (seed 0) of the size the letterbox arithmetic above assumes."""
    return np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)
