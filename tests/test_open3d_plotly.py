"""Open3D's Dash/Plotly viewer is loaded on first use, not with Open3D (hcviz._open3d_plotly)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = """
import json, sys
import numpy as np
import hcviz, open3d as o3d
before = sorted(m for m in ("dash", "plotly") if m in sys.modules)
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((20, 3))))
fig = o3d.visualization.get_plotly_fig([cloud])
module = sys.modules["open3d.visualization.draw_plotly"]
print(json.dumps({
    "before": before,
    "figure": type(fig).__module__ + "." + type(fig).__name__,
    "points": len(fig.data[0].x),
    "module": module.__name__,
    "file": getattr(module, "__file__", None),
    "draw_plotly_is_function": callable(o3d.visualization.draw_plotly),
}))
"""


def _probe(**env: str) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env={**os.environ, **env}, capture_output=True, text=True, check=True
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_open3d_imports_without_dash_and_the_viewer_still_works() -> None:
    got = _probe(HCVIZ_OPEN3D_PLOTLY="")
    assert got["before"] == []  # neither Dash nor Plotly imported by `import open3d`
    assert got["figure"] == "plotly.graph_objs._figure.Figure"  # the real function ran on first use
    assert got["points"] == 20
    assert got["module"] == "open3d.visualization.draw_plotly"
    assert str(got["file"]).endswith("open3d/visualization/draw_plotly.py")
    assert got["draw_plotly_is_function"] is True


def test_eager_turns_the_stand_in_off() -> None:
    got = _probe(HCVIZ_OPEN3D_PLOTLY="eager")
    assert got["before"] == ["dash", "plotly"]
    assert got["figure"] == "plotly.graph_objs._figure.Figure"
