"""The metric on real tracer G-buffers and the scene-based commands (pic metric --scene, pic stimuli)."""
import json

import numpy as np
import pytest

from app.cli import main
from metric import evaluate, gbuffer_indicators, load_params
from metric.calibration import parse_composite, read_indicators_csv
from metric.indicators import LUMINANCE_709
from metric.model import COMPOSITES
from tracer import load_scene
from tracer import lobes as L
from tracer.render import render_gbuffer
from cli_checks import one_line_error

RES = (24, 24)


def test_gbuffer_indicators_match_the_material_table():
    scene = load_scene("cornell-glossy")
    gb = render_gbuffer(scene, None, resolution=RES)
    x = gbuffer_indicators(gb)
    ids = gb.material_id[gb.material_id >= 0]
    counts = np.bincount(ids, minlength=scene.materials.shape[0]).astype(float)
    lum = lambda col: scene.materials[:, col:col + 3] @ LUMINANCE_709
    # Phong n = 50 < 320: low gloss; no high gloss anywhere.
    parts = np.array([counts @ lum(L.RHO_D), 0.0, counts @ lum(L.RHO_G), counts @ lum(L.RHO_S)])
    assert np.all(gb.rho_hg == 0)
    assert x.as_array() == pytest.approx(parts / parts.sum(), rel=1e-9)
    assert x.x_lg > 0 and x.x_s > 0
    result = evaluate(x, scene.metric_params)
    assert np.all(np.isfinite(result.importance)) and np.all(result.importance >= 0)


def test_view_of_nothing_gives_the_fallback():
    scene = load_scene("cornell-glossy")
    view = scene.view(None)
    away = type(view)("away", view.eye, view.eye - (view.look_at - view.eye), view.up, view.fov_deg, 8, 8)
    gb = render_gbuffer(scene, away)
    if np.any(gb.material_id >= 0):
        pytest.fail("the camera behind the box's open side should see nothing")
    x = gbuffer_indicators(gb)
    assert x.empty
    assert evaluate(x, "office").importance.tolist() == [0.0, 0.0, 0.0]


def test_pic_metric_scene(capsys, tmp_path):
    csv = tmp_path / "ind.csv"
    assert main(["metric", "--scene", "cornell-glossy", "--res", "24x24", "--json", "--indicators-csv", str(csv)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scene"] == "cornell-glossy" and doc["params"] == "office"
    (view, entry), = doc["views"].items()
    assert set(entry["quality"]) == set(COMPOSITES)
    assert read_indicators_csv(csv)[view].x_d == pytest.approx(entry["indicators"]["x_d"])
    assert main(["metric", "--scene", "cornell-glossy", "--view", "nosuch"]) == 2
    assert "nosuch" in one_line_error(capsys)


def test_pic_stimuli_writes_a_ranking_ready_set(capsys, tmp_path):
    out = tmp_path / "stim"
    assert main(["stimuli", "--scene", "cornell-glossy", "--spp", "1", "--res", "16x16", "--out", str(out),
                 "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    (view, info), = manifest["views"].items()
    assert set(info["images"]) == set(COMPOSITES)
    from PIL import Image

    for name, entry in info["images"].items():
        assert name == "gold" or parse_composite(name) is not None
        img = np.asarray(Image.open(out / entry["file"]))
        assert img.shape == (16, 16, 3) and img.dtype == np.uint8
        assert entry["albedo_scale"] >= 0 and np.isfinite(entry["contrast_after"])
    assert info["images"]["gold"]["albedo_scale"] == 0.0
    assert view in read_indicators_csv(out / "indicators.csv")
    # A ranking of these stimuli reads back through pic scale.
    rows = ["subject,set,image,rank"] + [f"s{s},{view},{n},{k + 1}" for s in range(3)
                                         for k, n in enumerate(COMPOSITES)]
    ranks = tmp_path / "ranks.csv"
    ranks.write_text("\n".join(rows) + "\n")
    assert main(["scale", "--ranks", str(ranks)]) == 0
    scale = json.loads(capsys.readouterr().out)["sets"][view]["scale"]
    assert all(np.isfinite(v) for v in scale.values())


def test_shipped_scenes_name_their_parameter_sets():
    for name in ("office", "kitchen"):
        scene = load_scene(name)
        assert load_params(scene.metric_params).name == name


def test_pic_calibrate_from_scene_indicators(capsys, tmp_path):
    rng = np.random.default_rng(0)
    scene = load_scene("office")
    views = list(scene.views)
    rows = ["subject,set,image,rank"]
    for v in views:
        a = rng.uniform(0.1, 1.0, 3)
        true_scale = np.array([a @ np.array(inc) for inc in COMPOSITES.values()])
        for s in range(15):
            ranks = np.argsort(np.argsort(true_scale + rng.normal(0, 0.7, 9))) + 1
            rows += [f"s{s},{v},{n},{r}" for n, r in zip(COMPOSITES, ranks)]
    ranks_csv = tmp_path / "ranks.csv"
    ranks_csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "office-refit.toml"
    assert main(["calibrate", "--ranks", str(ranks_csv), "--scene", "office", "--res", "16x16",
                 "--exclude", views[-1], "--c", "office", "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["views"] == views[:-1]
    refit = load_params(out)
    assert np.all(np.isfinite(refit.w)) and refit.fitted_region["r2_hat"] == (0.0, 1.0)


def test_pic_metric_cornell_gives_no_importance_to_absent_components(capsys):
    # Cornell: no glossy or specular material anywhere; eq 12 said IG 21.65, IS 6.64.
    assert main(["metric", "--scene", "cornell", "--res", "16x16", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (entry,) = doc["views"].values()
    assert entry["indicators"]["lobes"] == {"d": True, "hg": False, "lg": False, "s": False}
    assert entry["importance"] == {"ID": 0.0, "IG": 0.0, "IS": 0.0}
    assert {"absent:IG", "absent:IS", "importance_clamped:ID"} <= set(entry["flags"])
    assert entry["extrapolated"] is True
    assert main(["metric", "--scene", "cornell", "--res", "16x16"]) == 0
    table = capsys.readouterr().out
    assert "absent:IG" in table and "EXTRAPOLATED" in table
