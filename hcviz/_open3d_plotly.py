"""Open3D without its eager Plotly/Dash import.

``import open3d`` runs ``open3d.visualization``, which imports ``open3d.visualization.draw_plotly``,
which imports Dash and Plotly: about 0.35 s of CPU in every process that touches Open3D (the CLI,
the app's perception process, each simulator worker), for a web viewer hcviz never uses.

:func:`defer` puts a stand-in for that one submodule in ``sys.modules`` before Open3D is imported.
It carries the three names ``open3d.visualization`` imports from it; calling any of them (or reading
any other attribute) loads the real module from Open3D's own file then and forwards to it, so a
user who does call ``o3d.visualization.draw_plotly`` gets exactly Open3D's function, only later.
Nothing else of Open3D changes. ``HCVIZ_OPEN3D_PLOTLY=eager`` turns the stand-in off.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys
import types
from typing import Any

MODULE = "open3d.visualization.draw_plotly"
NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _real() -> types.ModuleType:
    """The real ``draw_plotly`` module, loaded from Open3D's file (once)."""
    current = sys.modules.get(MODULE)
    if current is not None and not getattr(current, "__hcviz_deferred__", False):
        return current
    import open3d.visualization as vis

    spec = importlib.machinery.PathFinder.find_spec(MODULE, list(vis.__path__))
    if spec is None or spec.loader is None:
        raise ImportError(f"{MODULE} not found in {list(vis.__path__)}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[MODULE] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules[MODULE] = _STAND_IN
        raise
    return module


class _Deferred(types.ModuleType):
    __hcviz_deferred__ = True

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(_real(), name)


def _forwarder(name: str) -> Any:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(_real(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"Open3D's ``{name}`` (its module is loaded on the first call)."
    return call


_STAND_IN = _Deferred(MODULE, "Stand-in until first use (hcviz._open3d_plotly).")
for _name in NAMES:
    setattr(_STAND_IN, _name, _forwarder(_name))


def defer() -> None:
    """Install the stand-in, unless Open3D is already imported or ``HCVIZ_OPEN3D_PLOTLY=eager``."""
    if os.environ.get("HCVIZ_OPEN3D_PLOTLY", "").lower() == "eager":
        return
    if "open3d" in sys.modules or MODULE in sys.modules:
        return
    sys.modules[MODULE] = _STAND_IN
