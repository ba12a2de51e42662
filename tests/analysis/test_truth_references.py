"""The truth file's reference regions, read once for `hcviz evaluate` and the app."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hcviz.analysis.truth_references import read_truth_references, truth_path
from hcviz.errors import HcvizError


def test_read_beside_the_recording_or_none(tmp_path: Path) -> None:
    rec = tmp_path / "office.mcap"
    assert truth_path(rec) == tmp_path / "office.truth.json"
    assert read_truth_references(rec) is None  # a real recording: no truth
    square = [[0, 0], [2, 0], [2, 1], [0, 1]]
    truth_path(rec).write_text(json.dumps({"reference_regions": [{"id": "ref_t1", "polygon": square}]}))
    (ref,) = read_truth_references(rec)
    assert (ref.id, ref.label, ref.polygon.area) == ("ref_t1", "ref_t1", pytest.approx(2.0))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "office.truth.json: not a JSON truth file"),
        ("[1, 2]", "office.truth.json: not a JSON truth file (not an object)"),
        (
            '{"reference_regions": [{"id": "r1"}]}',
            "office.truth.json: reference_regions[0].polygon: is missing",
        ),
        (
            '{"reference_regions": [{"id": "r2", "polygon": [[0, 0], [1, 1], [2, 2]]}]}',
            "office.truth.json: reference region r2: polygon has no area",
        ),
    ],
)
def test_a_bad_truth_file_is_one_line_naming_it(tmp_path: Path, content: str, message: str) -> None:
    rec = tmp_path / "office.mcap"
    truth_path(rec).write_text(content)
    with pytest.raises(HcvizError, match=re.escape(message)) as err:
        read_truth_references(rec)
    assert "\n" not in str(err.value)
