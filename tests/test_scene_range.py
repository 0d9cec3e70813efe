"""The ranges of scale, position and radiance pic renders, and one-line refusals outside them.

Inside the range a scene renders the same at any scale and position (radiance does not depend
on units); outside it, where float32 ray queries or outputs would overflow or lose the model's
shape, loading refuses in one line instead of rendering sky alone or writing inf.
"""
import numpy as np
import pytest

from app.cli import main
from scene_builders import box_inward, make_scene, material, quad
from test_env_map import write_rgbe
from tracer.environment import Environment
from tracer.errors import SceneError
from tracer.film import film_stats
from tracer.render import render
from tracer.scene import MAX_COORDINATE, MAX_OFFSET, MAX_RADIANCE, MIN_EXTENT, View
from cli_checks import one_line_error

RES = 12


def room(scale=1.0, offset=0.0, emission=5.0, lamp=0.6):
    """A closed grey box of side 2 * scale around ``offset`` (each axis), lit by a ceiling lamp of
    side ``lamp`` * scale, seen from inside."""
    mats = [material(rho_d=(0.7, 0.7, 0.7)), material(emit=(emission,) * 3)]
    h = lamp / 2
    tris = box_inward((-1, -1, -1), (1, 1, 1)) + quad((-h, 0.99, -h), (lamp, 0, 0), (0, 0, lamp))
    v = np.asarray(tris, float) * scale + offset
    view = View("main", np.array([0, 0, -0.9]) * scale + offset, np.array([0, 0, 1.0]) * scale + offset,
                np.array([0, 1.0, 0]), 70.0, RES, RES)
    return make_scene(v, mats, [0] * 12 + [1, 1], {"main": view})


def gold_mean_and_se(scene, seed):
    r = render(scene, "main", spp=32, seed=seed)
    mean = sum(r.image(c)[..., 0].mean() for c in r.components)
    var = sum(r.mean_variance(c)[..., 0].sum() for c in r.components)
    return mean, np.sqrt(var) / RES**2


@pytest.fixture(scope="module")
def unit():
    return gold_mean_and_se(room(), seed=1)


@pytest.mark.parametrize("scale,offset", [(MIN_EXTENT, 0.0), (MAX_COORDINATE / 2, 0.0),
                                          (1.0, MAX_OFFSET / 10), (1e-3, 1e-3 * MAX_OFFSET / 10)])
def test_the_same_room_at_the_edges_of_the_range_renders_the_same(unit, scale, offset):
    m0, se0 = unit
    m, se = gold_mean_and_se(room(scale, offset), seed=2)
    assert m > 0
    assert abs(m - m0) < 4 * np.hypot(se, se0), (m, m0, se, se0)


@pytest.mark.parametrize("scale,offset,needle", [
    (MAX_COORDINATE * 100, 0.0, "is beyond"),
    (1e30, 0.0, "is beyond"),
    (MIN_EXTENT / 100, 0.0, "at least"),
    (1e-3, 1e8, "from the origin"),  # a 1 mm part 1e8 units from the origin
    (1.0, MAX_OFFSET * 10, "from the origin"),
])
def test_outside_the_range_loading_refuses_in_one_line(scale, offset, needle):
    with pytest.raises(SceneError, match=needle) as info:
        room(scale, offset)
    assert len(str(info.value).splitlines()) == 1 and "geometry" in str(info.value)


def test_an_eye_beyond_the_range_is_refused():
    scene = room()
    far = View("far", np.array([0, 0, -MAX_COORDINATE * 10]), np.zeros(3), np.array([0, 1.0, 0]), 40.0, 4, 4)
    scene.views["far"] = far
    with pytest.raises(SceneError, match="beyond"):
        render(scene, "far", spp=1)


@pytest.mark.parametrize("emission", [MAX_RADIANCE * 10, 1e39, 1e300])
def test_emission_beyond_the_range_is_refused(emission):
    with pytest.raises(SceneError, match="emission .* beyond the supported range"):
        room(emission=emission)


def test_a_tiny_lamp_at_the_top_of_the_range_gives_finite_means_and_variances():
    """Radiance 1e12 from a lamp 1e-5 of the room across: every mean and variance finite, in
    the float64 film and in the float32 statistics a session shows."""
    scene = room(emission=MAX_RADIANCE, lamp=1e-5)
    r = render(scene, "main", spp=8, seed=3)
    for c in r.components:
        assert np.all(np.isfinite(r.image(c))) and np.all(np.isfinite(r.mean_variance(c)))
    for film in r.films.values():
        mean, var = film_stats(film)
        assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
    assert r.image("gold").mean() > 0


@pytest.mark.parametrize("value", [MAX_RADIANCE * 10, 1e300])
def test_environment_beyond_the_range_is_refused(value):
    scene = room()
    with pytest.raises(SceneError, match="environment: radiance .* beyond the supported range"):
        scene.set_environment(Environment.constant((value,) * 3))
    with pytest.raises(SceneError, match="environment: radiance"):
        scene.set_environment(Environment.sky((value,) * 3, (0, 0, 0)))


def test_map_scale_that_overflows_the_map_is_refused(tmp_path):
    """The product of texels and scale is checked before it is formed: 2 x 1e308 is inf."""
    path = tmp_path / "sky.hdr"
    write_rgbe(path, np.full((4, 8, 3), 2.0))
    for scale in (MAX_RADIANCE, 1e308):
        with pytest.raises(SceneError, match="brightest texel times the scale"):
            Environment.from_map(path, scale=scale, shown="sky.hdr")
    Environment.from_map(path, scale=MAX_RADIANCE / 4, shown="sky.hdr")


@pytest.mark.parametrize("argv,needle", [
    (["--env", "1e300,1e300,1e300"], "environment: radiance"),
    (["--eye", "0,0,1e30", "--look-at", "0,0,0"], "beyond"),
])
def test_cli_refuses_in_one_line_and_writes_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell", "--res", "8x8", "--spp", "1", *argv, "--out", str(out),
                 "--quiet"]) == 2
    err = one_line_error(capsys)
    assert needle in err, err
    assert not out.exists()
