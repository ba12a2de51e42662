"""hcviz: human-centric partitioning of indoor environments from robot RGB-D sweeps."""

__version__ = "0.1.0"

from hcviz import _open3d_plotly

_open3d_plotly.defer()  # Open3D's Dash/Plotly viewer loads on first use, not with Open3D (0.35 s)
