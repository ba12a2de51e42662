"""Reasoning: Algorithm 1 of the paper (chair clusters, table tracking, regions)."""

from hcviz.reasoning.algorithm1 import ReasoningResult, run_reasoning
from hcviz.reasoning.chairs import ChairCluster, cluster_chairs, dedupe_chairs
from hcviz.reasoning.regions import Region, associate, compute_regions, initial_region, initial_regions
from hcviz.reasoning.tables import TrackedTable, filter_tabletops, track_tables

__all__ = [
    "ChairCluster",
    "Region",
    "ReasoningResult",
    "TrackedTable",
    "associate",
    "cluster_chairs",
    "compute_regions",
    "dedupe_chairs",
    "filter_tabletops",
    "initial_region",
    "initial_regions",
    "run_reasoning",
    "track_tables",
]
