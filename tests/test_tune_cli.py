"""`hcviz tune` end to end: real MCAP recordings with their real stores, reference GeoJSON files,
the parameter file it writes read back by `hcviz process --params` with its provenance."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hcviz.analysis import read_regions_geojson, regions_geojson_from_polygons, score_regions, write_geojson
from hcviz.app.paramfiles import params_from_bytes
from hcviz.cli import main
from hcviz.errors import ParamsError
from hcviz.params import Params, read_provenance
from hcviz_testkit.tune_office import good_reference, tau_p_window, write_office_recording


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, Path]]:
    """Two offices, each a recording (+ store) and the reference regions drawn with the good τp."""
    out = []
    folder = tmp_path_factory.mktemp("tune")
    for seed in (1, 2):
        rec = write_office_recording(folder / f"office-{seed}.mcap", seed=seed)
        polys = good_reference(rec.with_suffix(".hcdb"), list(range(8)))
        ref = folder / f"office-{seed}.reference.geojson"
        write_geojson(ref, regions_geojson_from_polygons([(f"ref{i}", p, {}) for i, p in enumerate(polys)]))
        out.append((rec, ref))
    return out


def test_tune_writes_a_parameter_file_that_process_reads(
    recordings: list[tuple[Path, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fitted.json"
    (r1, f1), (r2, f2) = recordings
    argv = ["tune", str(r1), str(r2), "--reference", str(f1), str(f2), "--out", str(out)]
    assert main([*argv, "--trials", "60", "--seed", "4", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    params = Params.from_json(out)  # the provenance block does not disturb the loader
    assert params_from_bytes(out.read_bytes(), out.name) == params  # nor the app's
    v = printed["values"]
    assert params.reasoning.tau_p == pytest.approx(v["reasoning.tau_p"])
    lo, hi = tau_p_window(v["reasoning.tau_e"], v["reasoning.tau_e_mode"])
    assert lo <= params.reasoning.tau_p < hi

    prov = read_provenance(out)
    assert prov is not None
    assert [r["recording"] for r in prov["recordings"]] == [str(r1), str(r2)]
    assert [r["reference"] for r in prov["recordings"]] == [str(f1), str(f2)]
    assert prov["trials"] == 60 and prov["seed"] == 4
    scores = prov["scores"]
    assert scores["in_sample"]["fitted"]["mean_iou"] > scores["in_sample"]["defaults"]["mean_iou"]
    folds = scores["cross_validation"]["folds"]
    assert [f["scored_on"] for f in folds] == [[str(r1)], [str(r2)]]
    assert [f["fit_on"] for f in folds] == [[str(r2)], [str(r1)]]

    # process with the fitted file: its regions match the references better than the defaults'
    ious = []
    for params_arg in ([], ["--params", str(out)]):
        dest = tmp_path / ("fitted" if params_arg else "defaults")
        assert main(["process", str(r1), *params_arg, "--out", str(dest)]) == 0
        regions = [p for _, p in read_regions_geojson(dest / "regions.geojson")]
        ious.append(score_regions(regions, [p for _, p in read_regions_geojson(f1)]).mean_iou)
    assert ious[1] > ious[0] + 0.2
    assert ious[1] == pytest.approx(scores["in_sample"]["fitted"]["cases"][0]["mean_iou"])


def test_same_seed_same_file(recordings: list[tuple[Path, Path]], tmp_path: Path) -> None:
    (r1, f1), _ = recordings
    files = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.json"
        assert main(["tune", str(r1), "--reference", str(f1), "--out", str(out), "--trials", "15"]) == 0
        data = json.loads(out.read_text())
        data["provenance"].pop("created")
        files.append(data)
    assert files[0] == files[1]


def test_one_reference_per_recording(recordings: list[tuple[Path, Path]], tmp_path: Path, capsys) -> None:
    (r1, f1), (r2, _) = recordings
    code = main(["tune", str(r1), str(r2), "--reference", str(f1), "--out", str(tmp_path / "x.json")])
    assert code == 2
    assert "1 --reference files for 2 recordings" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_a_provenance_that_is_not_an_object_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"reasoning": {"tau_p": 0.5}, "provenance": [1, 2]}))
    with pytest.raises(ParamsError, match=r"bad.json: provenance: must be an object"):
        Params.from_json(bad)
    good = tmp_path / "good.json"
    Params().to_json(good, provenance={"tool": "test"})
    assert Params.from_json(good) == Params() and read_provenance(good) == {"tool": "test"}
    Params().to_json(good)
    assert read_provenance(good) is None


def test_holdout_is_scored_not_fitted(recordings: list[tuple[Path, Path]], tmp_path: Path, capsys) -> None:
    (r1, f1), (r2, f2) = recordings
    truth = r2.with_suffix(".truth.json")  # a truth file holding only the reference regions
    polys = [p for _, p in read_regions_geojson(f2)]
    truth.write_text(json.dumps({"reference_regions": [{"polygon": list(p.exterior.coords)} for p in polys]}))
    out = tmp_path / "h.json"
    argv = [
        "tune",
        str(r1),
        "--reference",
        str(f1),
        "--holdout",
        str(r2),
        "--out",
        str(out),
        "--trials",
        "50",
    ]
    assert main([*argv, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    prov = read_provenance(out)
    assert [r["recording"] for r in prov["recordings"]] == [str(r1)]
    assert [r["recording"] for r in prov["holdout"]] == [str(r2)]
    assert prov["holdout"][0]["reference"] == f"truth:{truth}"
    held = printed["scores"]["holdout"]
    assert [c["name"] for c in held["fitted"]["cases"]] == [str(r2)]
    assert "cross_validation" not in printed["scores"], "one recording: nothing to cross-validate"
    # the held-out office needs the same τp as the fitted one: the fitted values carry over
    assert held["fitted"]["mean_iou"] > held["defaults"]["mean_iou"] + 0.2


def test_tune_under_the_hcviz_preset_searches_its_space(
    recordings: list[tuple[Path, Path]], tmp_path: Path
) -> None:
    (r1, f1), _ = recordings
    out = tmp_path / "hcviz.json"
    assert (
        main(
            [
                "tune",
                str(r1),
                "--reference",
                str(f1),
                "--preset",
                "hcviz",
                "--out",
                str(out),
                "--trials",
                "12",
            ]
        )
        == 0
    )
    params = Params.from_json(out)
    prov = read_provenance(out)
    assert params.preset == "hcviz" and prov is not None and prov["preset"] == "hcviz"
    assert "reasoning.reach" in prov["space"] and "reasoning.unused_min_sweeps" in prov["space"]
    assert "reasoning.tau_e_mode" not in prov["space"]
    assert params.reasoning.shape == "reach" and params.reasoning.reach == pytest.approx(
        prov["fitted"]["reasoning.reach"]
    )
    assert (
        prov["scores"]["in_sample"]["fitted"]["covered"] == prov["scores"]["in_sample"]["fitted"]["reference"]
    )
