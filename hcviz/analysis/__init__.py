"""Analysis: people density and peaks, scoring regions against references, region GeoJSON."""

from hcviz.analysis.density import (
    DensityMap,
    Grid,
    PeakClasses,
    classify_peaks,
    density_coverage,
    density_map,
    density_map_naive,
    find_peaks,
    observed_mask_from_cells,
)
from hcviz.analysis.geojson import (
    parse_regions,
    read_regions_geojson,
    reasoning_to_geojson,
    references_to_geojson,
    regions_geojson_from_polygons,
    write_geojson,
)
from hcviz.analysis.scoring import RegionScore, overlap_matrix, score_regions

__all__ = [
    "DensityMap",
    "Grid",
    "PeakClasses",
    "RegionScore",
    "classify_peaks",
    "density_coverage",
    "density_map",
    "density_map_naive",
    "find_peaks",
    "observed_mask_from_cells",
    "overlap_matrix",
    "parse_regions",
    "read_regions_geojson",
    "reasoning_to_geojson",
    "references_to_geojson",
    "regions_geojson_from_polygons",
    "score_regions",
    "write_geojson",
]
