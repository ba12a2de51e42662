"""Errors every stage raises for bad input: one line that names the file and what is wrong."""

from __future__ import annotations


class HcvizError(Exception):
    """Base class: a clear, one-line, user-facing error."""


class RecordingError(HcvizError):
    """A recording cannot be read (corrupt, truncated, missing topics, unknown encoding...)."""


class WorldFileError(HcvizError):
    """A world file does not validate; the message names the field."""


class StoreError(HcvizError):
    """A memory store cannot be opened or written (not a store, newer schema, corrupt)."""


class GeoJSONError(HcvizError):
    """A GeoJSON file is not a FeatureCollection of polygons."""


class ParamsError(HcvizError, ValueError):
    """A parameter (file, CLI value or app control) does not validate; the message names the field
    as ``section.name`` and what is wrong, prefixed by the file or control it came from."""


class DetectorError(HcvizError):
    """A detector cannot be loaded: weights missing or not ours, an ONNX model of an unknown layout,
    a bad ``--detector`` spec or class map; the message names the file and what was expected."""
