"""Inference with the built-in detector: batching, BN folding, loading the shipped weights."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np
import torch
from torch import nn

from hcviz.errors import DetectorError
from hcviz.params import DEFAULT_DETECTOR_WEIGHTS, DETECTOR_FLIP_TTA
from hcviz.perception.detector.base import Detection
from hcviz.perception.detector.model import (
    BOX_CODING,
    CLASSES,
    INPUT_H,
    INPUT_W,
    CenterNetSmall,
    decode,
    flip_averaged,
    preprocess,
)

DEFAULT_WEIGHTS = DEFAULT_DETECTOR_WEIGHTS
WEIGHTS_FORMAT = "hcviz-centernet-small"


# DetectorError (hcviz.errors) is imported from here by older code: keep the name.


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every Conv2d → BatchNorm2d pair of ``nn.Sequential`` blocks into the convolution (eval only)."""
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        mods = list(seq)
        for i in range(len(mods) - 1):
            conv, bn = mods[i], mods[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                # a BatchNorm2d that tracks running statistics (the default) has them
                running_mean = cast(torch.Tensor, bn.running_mean)
                running_var = cast(torch.Tensor, bn.running_var)
                scale = bn.weight.detach() / torch.sqrt(running_var + bn.eps)
                w = conv.weight.detach() * scale[:, None, None, None]
                b = conv.bias.detach() if conv.bias is not None else torch.zeros_like(running_mean)
                b = (b - running_mean) * scale + bn.bias.detach()
                # a Conv2d's sizes are pairs (torch types them as tuples of any length)
                new = nn.Conv2d(
                    conv.in_channels,
                    conv.out_channels,
                    cast(tuple[int, int], conv.kernel_size),
                    cast(tuple[int, int], conv.stride),
                    cast("str | tuple[int, int]", conv.padding),
                    cast(tuple[int, int], conv.dilation),
                    conv.groups,
                    bias=True,
                )
                new.weight.data.copy_(w)
                cast(torch.Tensor, new.bias).data.copy_(b)  # built with bias=True
                seq[i] = new
                seq[i + 1] = nn.Identity()
    return model


class CenterNetDetector:
    """The built-in chair / person detector behind the :class:`~hcviz.perception.detector.base.Detector` protocol.

    RGB only (``depth`` is accepted and ignored). Images of any size are resized to 320 × 240;
    boxes come back in the input image's pixels. ``flip``: average the network's outputs over each
    image and its mirror image (:func:`~hcviz.perception.detector.model.flip_averaged`; twice the
    network time; off by default, see ``hcviz.params.DETECTOR_FLIP_TTA``).
    """

    def __init__(
        self,
        model: CenterNetSmall,
        classes: tuple[str, ...] = CLASSES,
        score_threshold: float = 0.05,
        batch_size: int = 17,
        threads: int | None = None,
        fold_bn: bool = True,
        score_power: dict[str, float] | None = None,
        flip: bool = DETECTOR_FLIP_TTA,
    ) -> None:
        self.flip = bool(flip)
        self.classes = tuple(classes)
        self.score_power = dict(score_power or {})
        """Score calibration per class: score ** power (monotonic: AP unchanged), fitted on training
        frames so that the pipeline's threshold (0.4) sits at the best-F1 operating point."""
        self.score_threshold = float(score_threshold)
        self.batch_size = int(batch_size)
        self.threads = threads
        model = model.eval()
        self.model = fold_batchnorm(model) if fold_bn else model

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        """Detections (score ≥ ``score_threshold``) in one RGB image."""
        return self.detect_batch([rgb])[0]

    @torch.inference_mode()
    def detect_batch(self, images: list[np.ndarray]) -> list[list[Detection]]:
        """Detections of many images, ``batch_size`` at a time through the network."""
        if self.threads:
            torch.set_num_threads(self.threads)
        out: list[list[Detection]] = []
        for k in range(0, len(images), self.batch_size):
            chunk = images[k : k + self.batch_size]
            x = preprocess(chunk)
            hm, reg = flip_averaged(self.model, x) if self.flip else self.model(x)
            # the network runs channels-last (the input is a permuted NHWC array); per-image slices
            # of channels-last maps make decode's max-pool and exp ~100x slower than dense NCHW ones
            hm, reg = hm.contiguous(), reg.contiguous()
            # boxes per image size (all images of a sweep share one)
            for j, im in enumerate(chunk):
                h, w = np.asarray(im).shape[:2]
                dets = decode(
                    hm[j : j + 1],
                    reg[j : j + 1],
                    min(self.score_threshold, 0.02),
                    scale_xy=(w / INPUT_W, h / INPUT_H),
                )[0]
                cal = [(c, s ** self.score_power.get(self.classes[c], 1.0), b) for c, s, b in dets]
                out.append(
                    [
                        Detection(self.classes[c], s, (float(b[0]), float(b[1]), float(b[2]), float(b[3])))
                        for c, s, b in cal
                        if s >= self.score_threshold
                    ]
                )
        return out


def save_weights(
    model: CenterNetSmall,
    path: Path,
    meta: dict[str, object] | None = None,
    score_power: dict[str, float] | None = None,
) -> None:
    """Write the model (float16 tensors, a few MB) with its configuration, atomically."""
    import io

    from hcviz.io_util import atomic_write_bytes

    state = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    buf = io.BytesIO()
    torch.save(
        {
            "format": WEIGHTS_FORMAT,
            "version": 2,
            "box_coding": BOX_CODING,
            "classes": list(CLASSES),
            "config": model.config,
            "state_dict": state,
            "meta": meta or {},
            "score_power": score_power or {},
        },
        buf,
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def load_model(path: Path) -> CenterNetSmall:
    """The network stored at ``path`` (clear error if missing or not ours); ``model.classes`` is set."""
    path = Path(path)
    if not path.is_file():
        raise DetectorError(f"{path}: detector weights not found (train them with `hcviz train-detector`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad file
        raise DetectorError(f"{path}: not a detector weights file ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != WEIGHTS_FORMAT:
        raise DetectorError(
            f"{path}: not an hcviz detector weights file (format {blob.get('format')!r})"
            if isinstance(blob, dict)
            else f"{path}: not an hcviz detector weights file"
        )
    if blob.get("box_coding") != BOX_CODING:
        raise DetectorError(
            f"{path}: weights of an older detector version (box coding "
            f"{blob.get('box_coding', 'size-offset')!r}, this hcviz reads {BOX_CODING!r}); "
            "retrain with `hcviz train-detector`"
        )
    model = CenterNetSmall(**blob["config"])
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in blob["state_dict"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise DetectorError(f"{path}: weights do not fit the model ({str(exc).splitlines()[0]})") from None
    model.classes = tuple(blob.get("classes", CLASSES))
    model.score_power = dict(blob.get("score_power") or {})
    return model


def load_default_detector(path: Path | None = None, **kwargs) -> CenterNetDetector:
    """The shipped detector (hcviz/assets/detector/weights.pt); DetectorError if the file is missing."""
    p = Path(path) if path is not None else DEFAULT_WEIGHTS
    model = load_model(p)
    kwargs.setdefault("score_power", model.score_power)
    return CenterNetDetector(model, classes=model.classes, **kwargs)
