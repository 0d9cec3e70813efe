"""Constant and sky environments as lights: next-event estimation with MIS,
the default sky of a scene without lights, and the --env flags."""
import json

import numpy as np
import pytest
import trimesh

from app.cli import main
from app.files.imageio import read_exr
from tracer.environment import (DEFAULT_GROUND, DEFAULT_ZENITH, MAX_SELECT, MIN_SELECT, Environment,
                                selection_probability)
from tracer.integrator import Integrator
from tracer.render import render
from tracer.scene import View
from tracer.scene_file import load_scene

from scene_builders import make_scene, material, quad
from cli_checks import one_line_error

DOWN = View("top", np.array([0.0, 3.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 30.0, 16, 16)


def sphere_scene(rho=1.0, environment=(0.5, 1.0, 2.0), res=12):
    """A flat-faceted icosphere (convex: it sees only the environment) seen whole."""
    ico = trimesh.creation.icosphere(subdivisions=2)
    tris = np.asarray(ico.vertices)[np.asarray(ico.faces)]
    view = View("v", np.array([0.0, 0.0, 4.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 40.0, res, res)
    return make_scene(tris, [material(rho_d=(rho,) * 3)], [0] * len(tris), {"v": view}, environment=environment)


def plane_scene(rho=0.5):
    """A large Lambertian floor facing +y, seen straight down from above."""
    tris = quad((-50, 0, 50), (100, 0, 0), (0, 0, -100))  # normal +y
    return make_scene(tris, [material(rho_d=(rho,) * 3)], [0, 0], {"top": DOWN})


def test_white_furnace_albedo_one_sphere_under_a_constant_environment_is_exact():
    """Every pixel, on the sphere or beside it, is the environment's radiance: NEE and the BSDF
    sample split each direction by weights that sum to 1, so the estimate has no variance."""
    env = np.array([0.5, 1.0, 2.0])
    scene = sphere_scene(1.0, env)
    assert scene.env_select == 1.0
    r = render(scene, "v", spp=8, components=("D", "ID"))
    gold = r.image("gold")
    assert (r.gbuffer.material_id >= 0).mean() > 0.3
    np.testing.assert_allclose(gold, np.broadcast_to(env, gold.shape), rtol=1e-9)
    np.testing.assert_allclose(r.image("ID"), 0.0, atol=1e-12)  # convex: no indirect light
    assert r.discarded == 0


@pytest.mark.parametrize("rho", [0.3, 0.8])
def test_lambert_sphere_reflects_rho_times_the_constant_environment(rho):
    scene = sphere_scene(rho, (1.0, 1.0, 1.0))
    r = render(scene, "v", spp=4, components=("D",))
    from scipy.ndimage import minimum_filter

    inside = minimum_filter(r.gbuffer.material_id, size=3, mode="constant", cval=-1) >= 0  # no silhouette
    assert inside.sum() > 20
    np.testing.assert_allclose(r.image("D")[inside], rho, rtol=1e-9)


def test_floor_under_the_sky_gradient_matches_the_analytic_radiance():
    """L = rho / pi * integral of (G + (Z - G)(1 + cos)/2) cos over the upper hemisphere
    = rho ((Z + G) / 2 + (Z - G) / 3)."""
    scene = plane_scene(0.5)
    zenith, ground = np.array([2.0, 1.0, 0.5]), np.array([0.2, 0.4, 0.1])
    scene.set_environment(Environment.sky(zenith, ground))
    r = render(scene, "top", spp=64, components=("D",), seed=3, replicated=True)
    expected = 0.5 * ((zenith + ground) / 2 + (zenith - ground) / 3)
    mean = r.image("D").mean(axis=(0, 1))
    se = np.sqrt(r.mean_variance("D").sum(axis=(0, 1))) / r.image("D")[..., 0].size
    assert np.all(np.abs(mean - expected) <= 4 * se + 1e-12), (mean, expected, se)
    assert np.all(se < 0.01 * expected)  # the test has power


def test_light_selection_between_triangles_and_the_environment_is_unbiased():
    """The same floor lit by a lamp and a constant sky: D agrees whatever share of next-event
    estimation the environment gets."""
    floor = quad((-3, 0, 3), (6, 0, 0), (0, 0, -6))
    lamp = quad((-0.5, 2, -0.5), (1, 0, 0), (0, 0, 1))  # normal -y, facing the floor
    scene = make_scene(floor + lamp, [material(rho_d=(0.6,) * 3), material(emit=(5.0, 5.0, 5.0))],
                       [0, 0, 1, 1], {"top": View("top", np.array([0.0, 6.0, 0.01]), np.zeros(3),
                                                  np.array([0.0, 0.0, 1.0]), 30.0, 16, 16)},
                       environment=(0.3, 0.3, 0.3))
    assert MIN_SELECT <= scene.env_select <= MAX_SELECT
    means, ses = [], []
    for p in (0.1, 0.5, 0.9):
        scene.env_select = p
        scene._env_arrays = None
        r = render(scene, "top", spp=64, components=("D",), integrator=Integrator(scene), seed=1,
                   replicated=True)
        means.append(r.image("D").mean())
        ses.append(np.sqrt(r.mean_variance("D").sum()) / (16 * 16 * 3))
    for i in (1, 2):
        assert abs(means[i] - means[0]) <= 4 * np.hypot(ses[i], ses[0]), (means, ses)


def test_selection_probability_by_power():
    env = Environment.constant((1.0, 1.0, 1.0))
    assert selection_probability(env, 0.0, 1.0) == 1.0
    assert selection_probability(Environment.constant((0, 0, 0)), 5.0, 1.0) == 0.0
    assert selection_probability(env, 1e9, 1.0) == MIN_SELECT
    assert selection_probability(env, 1e-9, 1.0) == MAX_SELECT
    kitchen = load_scene("kitchen")
    assert kitchen.env.kind == "constant" and MIN_SELECT <= kitchen.env_select <= MAX_SELECT
    assert load_scene("cornell").env_select == 0.0


# ---------------------------------------------------------------- the default sky and --env
CUBE = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
        "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 4 8 7 3\nf 1 5 8 4\nf 2 3 7 6\n")


def test_default_sky_formula():
    from tracer.environment import default_sky

    sky = default_sky()
    up, down, side = sky.radiance_of(np.array([[0, 1.0, 0], [0, -1.0, 0], [1.0, 0, 0]]))
    np.testing.assert_allclose(up, DEFAULT_ZENITH)
    np.testing.assert_allclose(down, DEFAULT_GROUND)
    np.testing.assert_allclose(side, 0.5 * (DEFAULT_ZENITH + DEFAULT_GROUND))
    assert DEFAULT_ZENITH > DEFAULT_GROUND  # brighter above than below


def test_bare_mesh_without_lights_renders_under_the_default_sky_with_a_notice(tmp_path, capsys):
    obj = tmp_path / "cube.obj"
    obj.write_text(CUBE)
    scene = load_scene(obj)
    assert scene.env.default and scene.env.kind == "sky" and "light" in scene.notices
    out = tmp_path / "o"
    assert main(["render", "--scene", str(obj), "--spp", "2", "--res", "16x16", "--out", str(out)]) == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if "note:" in line]
    assert any("no lights" in line and "default sky" in line for line in notes), notes
    gold = read_exr(out / "gold.exr")
    assert np.all(np.isfinite(gold)) and gold.min() > 0  # the sky behind the cube is lit too
    s = json.loads((out / "summary.json").read_text())
    assert s["environment"]["kind"] == "sky" and s["environment"]["default"] is True


def test_env_flag_sets_a_constant_environment_and_black_is_respected(tmp_path, capsys):
    obj = tmp_path / "cube.obj"
    obj.write_text(CUBE)
    out = tmp_path / "o"
    assert main(["render", "--scene", str(obj), "--env", "0.5", "--spp", "1", "--res", "8x8", "--out", str(out)]) == 0
    assert "default sky" not in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["environment"] == {"kind": "constant", "default": False, "radiance": [0.5, 0.5, 0.5]}
    np.testing.assert_allclose(read_exr(out / "gold.exr")[0, 0], 0.5, rtol=1e-6)  # a corner sees the sky
    assert main(["render", "--scene", str(obj), "--env", "0,0,0", "--spp", "1", "--res", "8x8", "--out", str(out),
                 "--quiet"]) == 0
    assert read_exr(out / "gold.exr").max() == 0.0
    # A scene file's environment is overridden too.
    assert main(["render", "--scene", "cornell", "--env", "1,2,3", "--spp", "1", "--res", "8x8", "--out", str(out),
                 "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["environment"]["radiance"] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("argv,needle", [
    (["--env", "1,2"], "--env"),
    (["--env", "-1,2,3"], "--env"),
    (["--env", "nan"], "--env"),
    (["--env", "1", "--env-map", "x.hdr"], "not both"),
    (["--env-scale", "2"], "no environment map"),
    (["--env-rotate", "inf"], "--env-rotate"),
])
def test_bad_env_flags_are_one_line_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    assert main(["render", "--scene", "cornell", *argv, "--out", str(out), "--quiet"]) == 2
    err = one_line_error(capsys)
    assert needle in err, err
    assert not out.exists()


def test_every_command_has_the_env_flags():
    from app.cli import build_parser

    parser = build_parser()
    for command in ("render", "bench", "view"):
        args = parser.parse_args([command, "--scene", "cornell", "--env-map", "a.hdr", "--env-scale", "2",
                                  "--env-rotate", "-90", *(["--out", "o"] if command != "view" else [])])
        assert args.env_map == "a.hdr" and args.env_scale == 2.0 and args.env_rotate == -90.0
