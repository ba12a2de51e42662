"""COCO detectors exported to ONNX, run with ONNX Runtime (a core dependency of hcviz).

:class:`OnnxDetector` has the interface of the built-in detector (``classes``, ``detect``,
``detect_batch``, boxes in the input image's pixels), so perception uses it unchanged. The output
layout is recognised from the shapes of the model's input and output (never from the file name);
``G`` is the number of grid cells of strides 8, 16 and 32 at the model's input size ``H × W``
(``G = HW/64 + HW/256 + HW/1024``, 3549 at 416², 8400 at 640²):

==============  =======================  ===================================================================
layout          output                   decoding and pre-processing
==============  =======================  ===================================================================
``yolox``       ``[1, G, 5 + C]``        Megvii YOLOX (``tools/export_onnx.py``): raw grid outputs
                                         ``tx, ty, tw, th, obj, cls…`` (obj, cls after the sigmoid);
                                         ``cx = (tx + gx)·s``, ``w = exp(tw)·s`` over the strides 8/16/32,
                                         rows of stride 8 first, x fastest; score = obj·cls. Input BGR
                                         0–255, letterboxed into the top-left corner on 114.
``yolov5``      ``[1, 3G, 5 + C]``       Ultralytics YOLOv5 (and YOLOv7): three anchors per cell, boxes
                                         already decoded, ``cx, cy, w, h`` in input pixels, obj, cls;
                                         score = obj·cls. Input RGB / 255, centred letterbox on 114.
``yolov8``      ``[1, 4 + C, G]``        Ultralytics YOLOv8 / YOLO11 (``yolo export format=onnx``),
                                         channels first, ``cx, cy, w, h`` in input pixels then C class
                                         scores (no obj); a P6 model has ``G + HW/4096`` columns. Input
                                         RGB / 255, centred letterbox on 114.
``rtdetr``      ``[1, Q, 4 + C]``        Ultralytics RT-DETR: Q queries (300), boxes ``cx, cy, w, h``
                                         normalised to [0, 1], class scores (a sigmoid is applied when
                                         they are logits). Input RGB / 255 resized to the input size
                                         without letterbox. NMS-free.
``yolo-e2e``    ``[1, Q, 6]``            Ultralytics end-to-end exports (YOLOv10, YOLO26): ``x0, y0, x1, y1,
                                         score, class`` in input pixels, NMS-free; recognised only when the
                                         file's Ultralytics metadata names a class count other than 2
                                         (otherwise ``[1, Q, 6]`` is an RT-DETR of two classes).
==============  =======================  ===================================================================

How the YOLO layouts are told apart: only YOLOX has one row per grid cell (``N = G``) with the
classes in the last dimension; YOLOv5 has three anchors per cell (``N = 3G``); YOLOv8/11 puts the
``G`` cells in the *last* dimension; RT-DETR's query count is not a grid count. Input dims that
the file leaves dynamic are taken as 640 (``input_size``); output dims left dynamic are found by
running the model once on a blank image.

Then per-class non-maximum suppression (IoU ``nms_iou`` = 0.5, per hcviz kind, so that a couch
and a chair mapped to ``chair`` are one box) for the YOLO layouts, and the class map: model class
name (COCO names; the file's own ``names`` metadata when it has them) → hcviz kind. Classes not in
the map are dropped. A model that does not fit raises :class:`~hcviz.errors.DetectorError` with
one line naming the file and what was expected.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hcviz.errors import DetectorError
from hcviz.perception.detector.base import Detection

COCO_CLASSES: tuple[str, ...] = (
    "person",
    "bicycle",
    "car",
    "motorcycle",
    "airplane",
    "bus",
    "train",
    "truck",
    "boat",
    "traffic light",
    "fire hydrant",
    "stop sign",
    "parking meter",
    "bench",
    "bird",
    "cat",
    "dog",
    "horse",
    "sheep",
    "cow",
    "elephant",
    "bear",
    "zebra",
    "giraffe",
    "backpack",
    "umbrella",
    "handbag",
    "tie",
    "suitcase",
    "frisbee",
    "skis",
    "snowboard",
    "sports ball",
    "kite",
    "baseball bat",
    "baseball glove",
    "skateboard",
    "surfboard",
    "tennis racket",
    "bottle",
    "wine glass",
    "cup",
    "fork",
    "knife",
    "spoon",
    "bowl",
    "banana",
    "apple",
    "sandwich",
    "orange",
    "broccoli",
    "carrot",
    "hot dog",
    "pizza",
    "donut",
    "cake",
    "chair",
    "couch",
    "potted plant",
    "bed",
    "dining table",
    "toilet",
    "tv",
    "laptop",
    "mouse",
    "remote",
    "keyboard",
    "cell phone",
    "microwave",
    "oven",
    "toaster",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "scissors",
    "teddy bear",
    "hair drier",
    "toothbrush",
)
"""The 80 COCO classes in the order of the contiguous indices every COCO export uses."""

CLASS_ALIASES = {
    "sofa": "couch",
    "diningtable": "dining table",
    "tvmonitor": "tv",
    "motorbike": "motorcycle",
    "aeroplane": "airplane",
    "pottedplant": "potted plant",
}
"""VOC-style spellings some class lists use (e.g. YOLOX's demo ``coco_classes.txt``)."""

DEFAULT_CLASS_MAP = "person=person,chair=chair"
"""Model class → hcviz kind. ``couch=chair,bench=chair`` add seats; ``dining table=table`` gives
``table`` detections, which perception ignores (tables come from the depth)."""

OFFICE_CLASSES: tuple[str, ...] = (
    "tv",
    "laptop",
    "keyboard",
    "mouse",
    "cup",
    "bottle",
    "book",
    "couch",
    "dining table",
    "refrigerator",
    "microwave",
    "sink",
    "potted plant",
)
"""COCO classes of office objects kept (beside person and chair) when a COCO model runs: lifted to
3D and stored as observations of their own kind (:func:`office_kind`). Not used by the paper's
method; they tell regions apart by what is on and around their tables."""
OFFICE_CLASS_MAP = ",".join(f"{c}={c.replace(' ', '_')}" for c in OFFICE_CLASSES)
"""Class map of :data:`OFFICE_CLASSES` (``dining table`` → ``dining_table``): a model that lacks a
class of it simply gives no such object (unlike the main class map, whose classes must exist)."""
PROBE_CLASS_MAP = "0=object"
"""A class map every model has (its first class): for inspecting a file whatever its classes."""
NMS_IOU = 0.5
MIN_CANDIDATE_SCORE = 1e-4
"""Rows below this score are never candidates (a detector threshold of 0 would keep them all)."""
MAX_DETECTIONS = 300
DEFAULT_INPUT = 640
DECODER_VERSION = 1
"""Bumped when a decoding changes: part of the identity (and so of the perception cache key)."""
STRIDES = (8, 16, 32)
MAX_QUERIES = 1000
"""An output [1, Q, 4+C] with at most this many rows (and not a grid count) is read as RT-DETR queries."""


def parse_class_map(text: str) -> dict[str, str]:
    """``"person=person,chair=chair,couch=chair"`` → ``{"person": "person", …}`` (model class →
    hcviz kind; a model class may be written as its index, ``56=chair``). Raises ValueError."""
    out: dict[str, str] = {}
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        src, sep, dst = part.partition("=")
        src, dst = " ".join(src.split()).lower(), dst.strip().lower()
        if not sep or not src or not dst:
            raise ValueError(
                f"expected CLASS=KIND pairs separated by commas, e.g. {DEFAULT_CLASS_MAP!r} "
                f"(got {part[:40]!r})"
            )
        src = CLASS_ALIASES.get(src, src)
        if src in out and out[src] != dst:
            raise ValueError(f"class {src!r} mapped twice")
        out[src] = dst
    if not out:
        raise ValueError(f"maps no class (e.g. {DEFAULT_CLASS_MAP!r})")
    return out


def format_class_map(mapping: dict[str, str]) -> str:
    return ",".join(f"{k}={v}" for k, v in sorted(mapping.items()))


def file_digest(path: str | Path) -> str:
    """The first 16 hex digits of the file's sha256 (cached by path, mtime and size)."""
    p = Path(path)
    try:
        p.stat()
    except OSError as exc:
        raise DetectorError(f"{p}: ONNX model not found ({exc.strerror or exc})") from None
    if not p.is_file():
        raise DetectorError(f"{p}: not an ONNX model file (not a regular file)")
    from hcviz.perception.detector.models import sha256_of

    return sha256_of(p)[:16]


def office_kind(coco_name: str) -> str:
    """The observation kind of an office object's COCO class (``dining table`` → ``dining_table``)."""
    return coco_name.replace(" ", "_")


OFFICE_KINDS: frozenset[str] = frozenset(office_kind(c) for c in OFFICE_CLASSES)


def onnx_identity(
    path: str | Path, class_map: str = DEFAULT_CLASS_MAP, nms_iou: float = NMS_IOU, extra_classes: str = ""
) -> str:
    """Identity of an ONNX detector for the perception cache key, computed without loading the
    model: the file's digest (which fixes the layout the decoder recognises in it), the decoder
    version, the class map and the NMS IoU. The detector's own score threshold is not part of it:
    it only needs to be at most the pipeline's ``perception.detector_score_threshold`` (in the key),
    which decides what is kept (NMS in score order keeps the same boxes above it)."""
    settings_d: dict[str, Any] = {
        "classes": format_class_map(parse_class_map(class_map)),
        "nms_iou": float(nms_iou),
        "decoder": DECODER_VERSION,
    }
    if extra_classes:  # absent without office objects: identities made before them stay valid
        settings_d["extra"] = format_class_map(parse_class_map(extra_classes))
    settings = json.dumps(settings_d, sort_keys=True)
    return f"onnx-{file_digest(path)}-{hashlib.sha256(settings.encode()).hexdigest()[:8]}"


# --------------------------------------------------------------------------------------------
# Layout recognition (pure functions of shapes: tested without a model)


@dataclass(frozen=True)
class Layout:
    """How to feed a model and read its output."""

    name: str
    """``yolox``, ``yolov5``, ``yolov8``, ``rtdetr`` or ``yolo-e2e``."""
    input_hw: tuple[int, int]
    n_classes: int
    letterbox: str
    """``topleft`` (YOLOX), ``centre`` (Ultralytics YOLO) or ``stretch`` (RT-DETR)."""
    bgr: bool
    scale: float
    """Pixel values are multiplied by this (1 for YOLOX's 0–255, 1/255 otherwise)."""
    nms: bool


def grid_cells(h: int, w: int, strides: tuple[int, ...] = STRIDES) -> int:
    return sum((h // s) * (w // s) for s in strides)


EXPECTED = (
    "expected one output [1, G, 5+C] (YOLOX), [1, 3G, 5+C] (YOLOv5), [1, 4+C, G] (YOLOv8/11) "
    "or [1, Q ≤ 1000, 4+C] (RT-DETR), G the grid cells of strides 8/16/32 at the input size"
)


def recognise_layout(
    input_shape: tuple[int, ...], output_shape: tuple[int, ...], metadata_classes: int | None = None
) -> Layout | str:
    """The layout of a model with input ``(1, 3, H, W)`` and output ``output_shape``, or a one-line
    reason why none fits. ``metadata_classes``: the class count the file's metadata names, if any."""
    if len(input_shape) != 4 or input_shape[1] != 3:
        return f"input {list(input_shape)}: expected one image input [1, 3, H, W]"
    h, w = int(input_shape[2]), int(input_shape[3])
    if h < 32 or w < 32:
        return f"input {list(input_shape)}: expected an image input of at least 32 × 32"
    if len(output_shape) != 3 or output_shape[0] != 1:
        return f"output {list(output_shape)}: {EXPECTED}"
    _, a, b = (int(v) for v in output_shape)
    g = grid_cells(h, w)
    g6 = g + (h // 64) * (w // 64)
    if b in (g, g6) and a >= 5:
        return Layout("yolov8", (h, w), a - 4, "centre", False, 1 / 255, True)
    if a == g and b >= 6:
        return Layout("yolox", (h, w), b - 5, "topleft", True, 1.0, True)
    if a in (3 * g, 3 * g6) and b >= 6:
        return Layout("yolov5", (h, w), b - 5, "centre", False, 1 / 255, True)
    if a not in (g, g6, 3 * g, 3 * g6) and a <= MAX_QUERIES and b >= 5:
        if b == 6 and metadata_classes is not None and metadata_classes != 2:
            return Layout("yolo-e2e", (h, w), metadata_classes, "centre", False, 1 / 255, False)
        return Layout("rtdetr", (h, w), b - 4, "stretch", False, 1 / 255, False)
    return f"output {list(output_shape)} at input {h}×{w} (G = {g}): {EXPECTED}"


# --------------------------------------------------------------------------------------------
# Pre- and post-processing


@dataclass(frozen=True)
class Placement:
    """Where the image went in the network input: ``input = image · (sx, sy) + (dx, dy)``."""

    sx: float
    sy: float
    dx: float
    dy: float
    width: int
    height: int

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        """(N, 4) x0 y0 x1 y1 boxes in network pixels → the image's pixels, clipped to it."""
        out = np.empty_like(boxes, dtype=np.float64)
        out[:, [0, 2]] = (boxes[:, [0, 2]] - self.dx) / self.sx
        out[:, [1, 3]] = (boxes[:, [1, 3]] - self.dy) / self.sy
        out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, self.width)
        out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, self.height)
        return out


def letterbox(rgb: np.ndarray, layout: Layout) -> tuple[np.ndarray, Placement]:
    """The (1, 3, H, W) float32 network input of an (h, w, 3) uint8 RGB image, and its placement."""
    import cv2

    im = np.ascontiguousarray(rgb[:, :, ::-1] if layout.bgr else rgb)
    h, w = im.shape[:2]
    H, W = layout.input_hw
    if layout.letterbox == "stretch":
        canvas = cv2.resize(im, (W, H), interpolation=cv2.INTER_LINEAR)
        place = Placement(W / w, H / h, 0.0, 0.0, w, h)
    else:
        r = min(H / h, W / w)
        if layout.letterbox == "topleft":  # YOLOX preproc
            nw, nh = int(w * r), int(h * r)
            left = top = 0
        else:  # Ultralytics LetterBox(auto=False, center=True)
            nw, nh = int(round(w * r)), int(round(h * r))
            dw, dh = (W - nw) / 2, (H - nh) / 2
            top, left = int(round(dh - 0.1)), int(round(dw - 0.1))
        canvas = np.full((H, W, 3), 114, np.uint8)
        resized = im if (nw, nh) == (w, h) else cv2.resize(im, (nw, nh), interpolation=cv2.INTER_LINEAR)
        canvas[top : top + nh, left : left + nw] = resized
        place = Placement(r, r, float(left), float(top), w, h)
    x = canvas.transpose(2, 0, 1)[None].astype(np.float32)
    if layout.scale != 1.0:
        x *= np.float32(layout.scale)
    return x, place


def nms(boxes: np.ndarray, scores: np.ndarray, groups: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression within each group, best score first."""
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    off = groups.astype(np.float64)[:, None] * (float(np.abs(boxes).max()) * 2 + 1.0)
    b = boxes + off
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    area = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        iw = np.clip(np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]), 0, None)
        ih = np.clip(np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]), 0, None)
        inter = iw * ih
        ov = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
        order = rest[ov <= iou]
    return np.asarray(keep, np.int64)


def _cxcywh(b: np.ndarray) -> np.ndarray:
    return np.stack(
        [b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2], 1
    )


@functools.lru_cache(maxsize=8)
def _yolox_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    grids, strides = [], []
    for s in STRIDES:
        hs, ws = h // s, w // s
        yv, xv = np.meshgrid(np.arange(hs), np.arange(ws), indexing="ij")
        grids.append(np.stack([xv.ravel(), yv.ravel()], 1))
        strides.append(np.full((hs * ws, 1), s))
    return np.concatenate(grids).astype(np.float32), np.concatenate(strides).astype(np.float32)


def decode_raw(
    out: np.ndarray, layout: Layout, min_score: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes x0 y0 x1 y1 in network pixels, scores, model class indices) of one image's output
    (the batch dimension removed), candidates with score ≥ ``min_score``."""
    out = np.asarray(out, np.float32)
    if layout.name == "yolov8":
        rows = out.T  # (G, 4 + C)
        cls_scores = rows[:, 4:]
        cls = np.argmax(cls_scores, 1)
        score = cls_scores[np.arange(len(rows)), cls]
        keep = score >= min_score
        return _cxcywh(rows[keep, :4]), score[keep], cls[keep]
    if layout.name in ("yolox", "yolov5"):
        cls_scores = out[:, 5:]
        cls = np.argmax(cls_scores, 1)
        score = out[:, 4] * cls_scores[np.arange(len(out)), cls]
        keep = score >= min_score
        rows = out[keep]
        if layout.name == "yolox":
            grid, stride = _yolox_grid(*layout.input_hw)
            g, s = grid[keep], stride[keep]
            with np.errstate(over="ignore"):
                xywh = np.concatenate([(rows[:, :2] + g) * s, np.exp(rows[:, 2:4]) * s], 1)
        else:
            xywh = rows[:, :4]
        return _cxcywh(xywh), score[keep], cls[keep]
    if layout.name == "rtdetr":
        cls_scores = out[:, 4:]
        if cls_scores.size and (cls_scores.min() < 0.0 or cls_scores.max() > 1.0):
            cls_scores = 1.0 / (1.0 + np.exp(-cls_scores))
        cls = np.argmax(cls_scores, 1)
        score = cls_scores[np.arange(len(out)), cls]
        keep = score >= min_score
        H, W = layout.input_hw
        xywh = out[keep, :4] * np.array([W, H, W, H], np.float32)
        return _cxcywh(xywh), score[keep], cls[keep]
    if layout.name == "yolo-e2e":
        keep = out[:, 4] >= min_score
        rows = out[keep]
        return rows[:, :4].astype(np.float64), rows[:, 4], np.round(rows[:, 5]).astype(np.int64)
    raise AssertionError(layout.name)


# --------------------------------------------------------------------------------------------
# The detector


def _session(path: Path, threads: int | None):
    try:
        import onnxruntime as ort
    except ImportError:
        raise DetectorError(f"{path}: ONNX detectors need onnxruntime: pip install onnxruntime") from None
    so = ort.SessionOptions()
    if threads:
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - InvalidProtobuf, Fail, NoSuchFile…: not a usable model
        detail = " ".join(str(exc).split())
        if len(detail) > 160:
            detail = detail[:157] + "..."
        raise DetectorError(
            f"{path}: not an ONNX model that ONNX Runtime can load ({type(exc).__name__}: {detail})"
        ) from None


def _metadata_names(session) -> list[str] | None:
    """Class names from an Ultralytics export's metadata (``names``: "{0: 'person', …}")."""
    try:
        raw = session.get_modelmeta().custom_metadata_map.get("names")
        if not raw:
            return None
        names = ast.literal_eval(raw)
    except Exception:  # noqa: BLE001 - metadata is a hint only
        return None
    if isinstance(names, dict) and names and all(isinstance(k, int) for k in names):
        return [str(names.get(i, i)) for i in range(max(names) + 1)]
    if isinstance(names, (list, tuple)):
        return [str(n) for n in names]
    return None


def _dim(d: Any, default: int) -> int:
    return int(d) if isinstance(d, int) and d > 0 else default


class OnnxDetector:
    """A COCO-style detector exported to ONNX, behind the built-in detector's interface.

    Parameters are stored as given (``class_map`` as text, see :func:`parse_class_map`);
    ``classes`` are the hcviz kinds the class map gives; ``layout`` the recognised
    :class:`Layout`; ``identity`` the perception cache key's part (:func:`onnx_identity`).
    """

    def __init__(
        self,
        path: str | Path,
        class_map: str = DEFAULT_CLASS_MAP,
        score_threshold: float = 0.05,
        nms_iou: float = NMS_IOU,
        threads: int | None = None,
        input_size: int = DEFAULT_INPUT,
        extra_classes: str = "",
    ) -> None:
        self.path = Path(path)
        self.class_map = class_map
        self.extra_classes = extra_classes
        """A class map whose classes the model may lack (the office objects, :data:`OFFICE_CLASS_MAP`);
        classes of ``class_map`` it maps too are left to ``class_map``."""
        self.score_threshold = float(score_threshold)
        self.nms_iou = float(nms_iou)
        self.threads = threads
        self.input_size = int(input_size)
        try:
            mapping = parse_class_map(class_map)
        except ValueError as exc:
            raise DetectorError(f"{self.path}: class map {class_map!r}: {exc}") from None
        try:
            extra = parse_class_map(extra_classes) if extra_classes else {}
        except ValueError as exc:
            raise DetectorError(f"{self.path}: class map {extra_classes!r}: {exc}") from None
        self.identity = onnx_identity(self.path, class_map, nms_iou, extra_classes)  # missing file → one line
        self.session_ = _session(self.path, threads)
        inputs, outputs = self.session_.get_inputs(), self.session_.get_outputs()
        if len(inputs) != 1:
            raise DetectorError(
                f"{self.path}: {len(inputs)} inputs ({', '.join(i.name for i in inputs)}): "
                "expected one image input [1, 3, H, W]"
            )
        inp = inputs[0]
        if "float" not in str(inp.type):
            raise DetectorError(
                f"{self.path}: input {inp.name!r} is {inp.type}: expected float image input [1, 3, H, W]"
            )
        self.input_name = inp.name
        shape = list(inp.shape)
        if len(shape) != 4:
            raise DetectorError(
                f"{self.path}: input {inp.name!r} {shape}: expected one image input [1, 3, H, W]"
            )
        in_shape = (1, _dim(shape[1], 3), _dim(shape[2], self.input_size), _dim(shape[3], self.input_size))
        self.batch_dynamic = not (isinstance(shape[0], int) and shape[0] == 1)
        names = _metadata_names(self.session_)
        out_shapes = [list(o.shape) for o in outputs]
        if len(outputs) != 1:
            raise DetectorError(
                f"{self.path}: {len(outputs)} outputs "
                f"({', '.join(f'{o.name} {s}' for o, s in zip(outputs, out_shapes))}): {EXPECTED}"
            )
        self.output_name = outputs[0].name
        out_shape = out_shapes[0]
        if not all(isinstance(d, int) and d > 0 for d in out_shape):
            out_shape = list(self._probe(in_shape).shape)
        if out_shape[:1] != [1] and len(out_shape) == 3:
            out_shape = [1, *out_shape[1:]]
        layout = recognise_layout(in_shape, tuple(out_shape), len(names) if names else None)
        if isinstance(layout, str):
            raise DetectorError(f"{self.path}: {layout}")
        self.layout = layout
        if names and len(names) == layout.n_classes:
            model_names = [CLASS_ALIASES.get(n.lower(), n.lower()) for n in names]
        elif layout.n_classes == len(COCO_CLASSES):
            model_names = list(COCO_CLASSES)
        else:
            model_names = [str(i) for i in range(layout.n_classes)]
        self.model_classes = tuple(model_names)
        kind_of = np.full(layout.n_classes, -1, np.int64)
        kinds: list[str] = []
        for src, dst in mapping.items():
            idx = [i for i, n in enumerate(model_names) if n == src]
            if not idx and src.isdigit() and int(src) < layout.n_classes:
                idx = [int(src)]
            if not idx:
                raise DetectorError(
                    f"{self.path}: class map names {src!r}, which this model "
                    f"({layout.name}, {layout.n_classes} classes) does not have"
                )
            if dst not in kinds:
                kinds.append(dst)
            kind_of[idx] = kinds.index(dst)
        for src, dst in extra.items():  # optional classes: only those the model has, not mapped yet
            idx = [i for i, n in enumerate(model_names) if n == src and kind_of[i] < 0]
            if not idx:
                continue
            if dst not in kinds:
                kinds.append(dst)
            kind_of[idx] = kinds.index(dst)
        self.classes = tuple(kinds)
        self.kind_of_ = kind_of

    def _probe(self, in_shape: tuple[int, ...]) -> np.ndarray:
        try:
            return np.asarray(
                self.session_.run(
                    [self.session_.get_outputs()[0].name],
                    {self.session_.get_inputs()[0].name: np.zeros(in_shape, np.float32)},
                )[0]
            )
        except Exception as exc:  # noqa: BLE001
            raise DetectorError(
                f"{self.path}: the model does not run on a blank {list(in_shape)} image "
                f"({type(exc).__name__}): expected one image input [1, 3, H, W]"
            ) from None

    def __repr__(self) -> str:
        return f"OnnxDetector({str(self.path)!r}, layout={self.layout.name}, classes={self.classes})"

    def describe(self) -> str:
        """One line: file, layout, input size, class map."""
        h, w = self.layout.input_hw
        return (
            f"{self.path.name}: {self.layout.name} {w}×{h}, {self.layout.n_classes} classes, "
            f"class map {format_class_map(parse_class_map(self.class_map))}"
        )

    def detect(self, rgb: np.ndarray, depth: np.ndarray | None = None) -> list[Detection]:
        """Detections (score ≥ ``score_threshold``) in one (H, W, 3) uint8 RGB image."""
        return self.detect_batch([rgb])[0]

    def detect_batch(self, images: list[np.ndarray]) -> list[list[Detection]]:
        """Detections of many images (one forward pass each: exported models take batch 1)."""
        out = []
        for im in images:
            im = np.asarray(im)
            if im.ndim != 3 or im.shape[2] != 3:
                raise DetectorError(f"{self.path}: image {im.shape}: expected (H, W, 3) RGB")
            if im.dtype != np.uint8:
                im = np.clip(im, 0, 255).astype(np.uint8)
            x, place = letterbox(im, self.layout)
            raw = self.session_.run([self.output_name], {self.input_name: x})[0]
            out.append(self.decode(np.asarray(raw)[0], place))
        return out

    def decode(self, raw: np.ndarray, place: Placement) -> list[Detection]:
        """Detections of one image from the model's output (batch dimension removed)."""
        thr = self.score_threshold
        boxes, scores, cls = decode_raw(raw, self.layout, max(thr, MIN_CANDIDATE_SCORE))
        valid = (cls >= 0) & (cls < self.layout.n_classes)
        boxes, scores, cls = boxes[valid], scores[valid], cls[valid]
        kind = self.kind_of_[cls]
        keep = (kind >= 0) & (scores >= thr) & np.all(np.isfinite(boxes), 1)
        boxes, scores, kind = boxes[keep], scores[keep], kind[keep]
        if self.layout.nms and len(boxes):
            if len(boxes) > 4 * MAX_DETECTIONS:
                top = np.argsort(-scores, kind="stable")[: 4 * MAX_DETECTIONS]
                boxes, scores, kind = boxes[top], scores[top], kind[top]
            k = nms(boxes, scores, kind, self.nms_iou)
            boxes, scores, kind = boxes[k], scores[k], kind[k]
        order = np.argsort(-scores, kind="stable")[:MAX_DETECTIONS]
        img = place.to_image(boxes[order].astype(np.float64))
        dets = []
        for b, s, k in zip(img, scores[order], kind[order]):
            if b[2] - b[0] <= 0 or b[3] - b[1] <= 0 or not math.isfinite(float(s)):
                continue
            dets.append(
                Detection(
                    self.classes[int(k)], float(s), (float(b[0]), float(b[1]), float(b[2]), float(b[3]))
                )
            )
        return dets
