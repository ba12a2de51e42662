"""Decode sensor_msgs Image / CompressedImage payloads to colour (RGB uint8) and depth (metres).

Functions raise :class:`ImageDecodeError` with a short reason; the reader adds file and topic.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


class ImageDecodeError(ValueError):
    """An image payload cannot be decoded (corrupt data, size mismatch)."""


class UnknownEncodingError(ImageDecodeError):
    """The image encoding / compressed format is not one hcviz reads."""


def _rows(data: bytes, h: int, w: int, step: int, bytes_per_px: int) -> np.ndarray:
    """(h, w*bytes_per_px) uint8 view of an Image payload, honouring row padding."""
    row = w * bytes_per_px
    step = step or row
    if step < row or len(data) < step * (h - 1) + row:
        raise ImageDecodeError(f"payload of {len(data)} bytes is too small for {w}x{h} with step {step}")
    if len(data) < step * h:  # last row not padded
        data = bytes(data) + b"\0" * (step * h - len(data))
    return np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)[:, :row]


def color_from_image(encoding: str, h: int, w: int, step: int, data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a raw sensor_msgs/Image."""
    if encoding not in _CHANNELS:
        raise UnknownEncodingError(
            f"unknown colour encoding '{encoding}' (supported: {', '.join(COLOR_ENCODINGS)})"
        )
    c = _CHANNELS[encoding]
    a = _rows(data, h, w, step, c).reshape(h, w, c)
    if encoding == "rgb8":
        return np.ascontiguousarray(a)
    if encoding == "bgr8":
        return np.ascontiguousarray(a[:, :, ::-1])
    if encoding == "rgba8":
        return np.ascontiguousarray(a[:, :, :3])
    if encoding == "bgra8":
        return np.ascontiguousarray(a[:, :, 2::-1])
    return np.repeat(a, 3, axis=2)


def _codec(fmt: str) -> str:
    f = fmt.lower()
    if "compresseddepth" in f:
        if "png" in f or f.strip().endswith("compresseddepth"):
            return "compressedDepth"
        raise UnknownEncodingError(
            f"unknown compressed format '{fmt}' (supported: jpeg, png, compressedDepth png)"
        )
    if "jpeg" in f or "jpg" in f:
        return "jpeg"
    if "png" in f:
        return "png"
    raise UnknownEncodingError(
        f"unknown compressed format '{fmt}' (supported: jpeg, png, compressedDepth png)"
    )


def color_from_compressed(fmt: str, data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a CompressedImage (JPEG or PNG; image_transport ``compressed``)."""
    if _codec(fmt) not in ("jpeg", "png"):
        raise UnknownEncodingError(f"unknown colour format '{fmt}'")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageDecodeError(f"cannot decode {len(data)}-byte '{fmt}' colour image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres (0 = missing) → float32 metres with NaN where missing."""
    d = mm.astype(np.float32)
    d *= np.float32(0.001)
    d[mm == 0] = np.nan
    return d


def depth_from_image(encoding: str, h: int, w: int, step: int, is_bigendian: int, data: bytes) -> np.ndarray:
    """(H, W) float32 metres, NaN where missing, of a raw sensor_msgs/Image (16UC1 mm, 32FC1 m)."""
    if encoding in ("16UC1", "mono16"):
        dt = np.dtype(">u2" if is_bigendian else "<u2")
        mm = _rows(data, h, w, step, 2).copy().view(dt).reshape(h, w)
        return mm_to_depth(mm.astype(np.uint16))
    if encoding == "32FC1":
        dt_f = np.dtype(">f4" if is_bigendian else "<f4")
        d = _rows(data, h, w, step, 4).copy().view(dt_f).reshape(h, w).astype(np.float32)
        d[~(np.isfinite(d) & (d > 0))] = np.nan
        return d
    raise UnknownEncodingError(
        f"unknown depth encoding '{encoding}' (supported: {', '.join(DEPTH_ENCODINGS)})"
    )


def depth_from_compressed(fmt: str, data: bytes) -> np.ndarray:
    """(H, W) float32 metres, NaN where missing, of a CompressedImage.

    Accepts image_transport ``compressed`` 16-bit PNG in mm (``"16UC1; png compressed"``) and
    ``compressed_depth_image_transport`` (``"16UC1; compressedDepth png"``: a 12-byte config
    header, then a PNG in mm; ``"32FC1; compressedDepth png"``: PNG of quantised inverse depth).
    """
    codec = _codec(fmt)
    enc = fmt.split(";")[0].strip() if ";" in fmt else "16UC1"
    if codec == "jpeg":
        raise UnknownEncodingError(f"depth cannot be a JPEG ('{fmt}')")
    quant = None
    buf = data
    if codec == "compressedDepth":
        if len(data) < 12:
            raise ImageDecodeError(f"compressedDepth payload of {len(data)} bytes has no config header")
        _, qa, qb = struct.unpack("<iff", bytes(data[:12]))
        quant = (qa, qb)
        buf = data[12:]
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageDecodeError(f"cannot decode {len(buf)}-byte '{fmt}' depth image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ImageDecodeError(
            f"depth '{fmt}' decodes to {img.dtype} {img.shape}, expected 16-bit single channel"
        )
    if enc in ("16UC1", "mono16"):
        return mm_to_depth(img)
    if enc == "32FC1" and quant is not None:
        qa, qb = quant
        v = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.float32(qa) / (v - np.float32(qb))
        d[(img == 0) | ~np.isfinite(d) | (d <= 0)] = np.nan
        return d.astype(np.float32)
    raise UnknownEncodingError(f"unknown depth encoding '{enc}' in format '{fmt}'")
