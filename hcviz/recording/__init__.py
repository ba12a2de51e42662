"""ROS 2 / MCAP recordings: message definitions, writer, streaming reader → Sweep / Frame.

``from hcviz.recording import RecordingReader, RecordingWriter`` (imported lazily, so that
``hcviz.recording.types`` stays light).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hcviz.recording.reader import RecordingReader, RecordingTopics
    from hcviz.recording.tf import TFBuffer
    from hcviz.recording.writer import RecordingWriter

_LAZY = {
    "RecordingReader": "hcviz.recording.reader",
    "RecordingTopics": "hcviz.recording.reader",
    "RecordingWriter": "hcviz.recording.writer",
    "TFBuffer": "hcviz.recording.tf",
}

__all__ = ["RecordingReader", "RecordingTopics", "RecordingWriter", "TFBuffer"]  # the names of _LAZY


def __getattr__(name: str) -> object:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'hcviz.recording' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(mod), name)
