"""hcviz: human-centric partitioning of indoor environments from robot RGB-D sweeps."""

__version__ = "0.1.0"
