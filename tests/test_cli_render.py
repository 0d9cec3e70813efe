"""`pic render` end to end: outputs, summary, bare-OBJ form and bad input."""
import json

import numpy as np
import pytest

from app.cli import main
from app.files.imageio import read_exr
from cli_checks import one_line_error


def _render_cornell_glossy(out, *extra):
    """`pic render` of cornell-glossy at 2 spp, 24x16, into ``out``; returns its summary.json."""
    assert main(["render", "--scene", "cornell-glossy", "--spp", "2", "--res", "24x16", "--out", str(out),
                 *extra, "--quiet"]) == 0
    return json.loads((out / "summary.json").read_text())


def _assert_gold_is_sum_of_components(out):
    gold = read_exr(out / "gold.exr")
    parts = sum(read_exr(out / f"{c}.exr") for c in ("D", "ID", "IG", "IS", "H"))
    np.testing.assert_allclose(gold, parts, rtol=1e-5, atol=1e-6)  # float32 storage
    return gold


def test_render_writes_components_gold_silver_gbuffer_and_summary(tmp_path):
    out = tmp_path / "cg"
    s = _render_cornell_glossy(out, "--seed", "3")
    for name in ("D", "ID", "IG", "IS", "H", "gold", "silver"):
        assert (out / f"{name}.exr").is_file() and (out / f"{name}.png").is_file()
    for name in ("rho_d", "rho_hg", "rho_lg", "rho_s", "normal", "depth"):
        assert (out / "gbuffer" / f"{name}.exr").is_file()
    assert _assert_gold_is_sum_of_components(out).shape == (16, 24, 3)
    assert s["components"] == ["D", "ID", "IG", "IS", "H"]
    assert s["resolution"] == [24, 16] and s["seed"] == 3
    # The default: one shared camera path per sample serves every component.
    assert s["sampling"] == "shared" and list(s["estimators"]) == ["full"]
    full = s["estimators"]["full"]
    assert full["serves"] == ["D", "ID", "IG", "IS", "H"] and full["spp"] == 2 and full["rays"] > 0
    assert full["survival"] == {c: 1.0 for c in ("D", "ID", "IG", "IS", "H")}
    assert s["discarded_samples"] == 0 and s["rays_per_second"] > 0


def test_render_separate_runs_one_estimator_per_component(tmp_path):
    s = _render_cornell_glossy(tmp_path / "cg", "--sampling", "separate")
    assert s["sampling"] == "separate" and set(s["estimators"]) == {"D", "ID", "IG", "IS", "full"}
    assert s["estimators"]["ID"]["spp"] == 2 and s["estimators"]["ID"]["rays"] > 0
    assert s["estimators"]["full"]["serves"] == ["H"]


def test_render_shared_primary_shares_the_camera_rays(tmp_path):
    out = tmp_path / "cg"
    s = _render_cornell_glossy(out, "--sampling", "shared-primary")
    assert s["sampling"] == "shared-primary" and set(s["estimators"]) == {"D", "ID", "IG", "IS", "full"}
    est = s["estimators"]
    # One camera ray per pixel sample, counted with D; the others trace from its hit.
    assert est["D"]["rays"] >= 24 * 16 * 2 and est["D"]["paths"] == 24 * 16 * 2
    assert est["IS"]["paths"] < 24 * 16 * 2  # only from hits on a specular material
    assert all(e["seconds"] is None for e in est.values()) and s["seconds"] > 0  # one clock for all
    _assert_gold_is_sum_of_components(out)


def test_render_sampler_choice_is_used_and_recorded(tmp_path):
    a = _render_cornell_glossy(tmp_path / "a")
    b = _render_cornell_glossy(tmp_path / "b", "--sampler", "independent")
    assert a["sampler"] == "sobol" and b["sampler"] == "independent"
    assert not np.array_equal(read_exr(tmp_path / "a" / "gold.exr"), read_exr(tmp_path / "b" / "gold.exr"))
    _assert_gold_is_sum_of_components(tmp_path / "b")


def test_render_component_restriction(tmp_path):
    out = tmp_path / "c"
    assert main(["render", "--scene", "cornell", "--spp", "1", "--res", "8x8", "--out", str(out),
                 "--component", "D", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert list(s["estimators"]) == ["full"] and s["estimators"]["full"]["records"] == ["D"]
    assert main(["render", "--scene", "cornell", "--spp", "1", "--res", "8x8", "--out", str(out),
                 "--component", "D", "--sampling", "separate", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert list(s["estimators"]) == ["D"]


def test_samples_per_component(tmp_path):
    out = tmp_path / "s"
    assert main(["render", "--scene", "cornell-glossy", "--spp", "2,IG=3,H=1", "--res", "8x8", "--out", str(out),
                 "--sampling", "separate", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    spp = {name: e["spp"] for name, e in s["estimators"].items()}
    assert spp == {"D": 2, "ID": 2, "IG": 3, "IS": 2, "full": 1}
    assert s["estimators"]["full"]["paths"] == 64 and s["estimators"]["D"]["paths"] == 128
    # Shared: as many camera paths as the largest spp, each class surviving with spp_c / N.
    assert main(["render", "--scene", "cornell-glossy", "--spp", "2,IG=3,H=1", "--res", "8x8", "--out", str(out),
                 "--quiet"]) == 0
    full = json.loads((out / "summary.json").read_text())["estimators"]["full"]
    assert full["spp"] == 3 and full["paths"] == 3 * 64
    assert full["survival"] == pytest.approx({"D": 2 / 3, "ID": 2 / 3, "IG": 1.0, "IS": 2 / 3, "H": 1 / 3}, abs=1e-6)


def test_bare_obj_with_camera_flags(tmp_path):
    obj = tmp_path / "room.obj"
    mtl = tmp_path / "room.mtl"
    mtl.write_text("newmtl wall\nKd 0.5 0.5 0.5\nnewmtl lamp\nKd 0 0 0\nKe 5 5 5\n")
    obj.write_text("mtllib room.mtl\n"
                   "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
                   "v -0.2 -0.2 2\nv -0.2 0.2 2\nv 0.2 0.2 2\nv 0.2 -0.2 2\n"
                   "usemtl wall\nf 1 2 3\nf 1 3 4\nusemtl lamp\nf 5 6 7\nf 5 7 8\n")
    out = tmp_path / "o"
    rc = main(["render", "--scene", str(obj), "--eye", "0,0,1.5", "--look-at", "0,0,0", "--up", "0,1,0",
               "--fov", "60", "--res", "12x12", "--spp", "4", "--out", str(out), "--quiet"])
    assert rc == 0
    d = read_exr(out / "D.exr")
    assert d.shape == (12, 12, 3) and d[6, 6].min() > 0


@pytest.mark.parametrize("argv,needle", [
    (["--scene", "no-such-scene"], "no-such-scene"),
    (["--scene", "cornell", "--view", "nope"], "nope"),
    (["--scene", "cornell", "--res", "axb"], "--res"),
    (["--scene", "cornell", "--component", "XX"], "XX"),
    (["--scene", "cornell", "--spp", "0"], "--spp"),
    (["--scene", "cornell", "--spp", "ID=x"], "--spp"),
    (["--scene", "cornell", "--spp", "QQ=3"], "QQ"),
    (["--scene", "cornell", "--max-bounces", "-1"], "--max-bounces"),
    (["--scene", "cornell", "--exposure", "nan"], "--exposure"),
    (["--scene", "cornell", "--seed", "-1"], "--seed"),
])
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    assert main(["render", *argv, "--out", str(out), "--quiet"]) == 2
    assert needle in one_line_error(capsys)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]


def test_malformed_scene_file_names_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[materials.wall\nrho_d = [0.5, 0.5]\n")
    out = tmp_path / "out"
    assert main(["render", "--scene", str(bad), "--out", str(out), "--quiet"]) == 2
    assert "bad.toml" in one_line_error(capsys)
    assert not out.exists()


def test_an_earlier_pic_output_is_updated_and_a_users_file_kept(tmp_path):
    out = tmp_path / "o"
    args = ["render", "--scene", "cornell", "--spp", "1", "--res", "8x8", "--out", str(out), "--quiet"]
    assert main(args) == 0
    (out / "notes.txt").write_text("the user's")
    assert main(args) == 0
    assert (out / "notes.txt").read_text() == "the user's" and (out / "gold.exr").exists()
    assert not [p for p in tmp_path.iterdir() if p.name != "o"]  # no staging or .old leftovers
