"""Skipping of absent components, and the stiff and extreme cases: near-delta lobes and grazing
views, mirrors facing each other, a tiny bright light, a black scene and a view of nothing, bad
geometry and reflectances, float64 accumulation over millions of samples, non-finite samples.
Each gets a clear error or a defined result, never NaN."""
import numpy as np
import pytest

from scene_builders import box_inward, furnace_box, make_scene, material, quad
from tracer import SceneError, load_scene
from tracer import lobes as L
from tracer.estimators import make_estimator
from tracer.film import Film
from tracer.film_kernels import flush_film
from tracer.render import dedicated_pixels, probe_batches, render, render_gbuffer
from tracer.scene import View


def lit_box(wall, res=16, look=(0.3, -0.2, 1.0)):
    """A closed box with walls of material ``wall`` and a small one-sided ceiling light."""
    mats = [wall, material(emit=(10.0, 10.0, 10.0))]
    tris = box_inward((-1, -1, -1), (1, 1, 1))
    light = quad((-0.2, 0.99, -0.2), (0.4, 0, 0), (0, 0, 0.4))  # normal -y (down)
    view = View("main", np.array([0.0, 0.0, -0.9]), np.array(look, float), np.array([0.0, 1.0, 0.0]),
                70.0, res, res)
    return make_scene(tris + light, mats, [0] * len(tris) + [1, 1], {"main": view})


def assert_all_finite(result):
    for c in result.components + ("gold",):
        assert np.all(np.isfinite(result.image(c))), c
    assert result.discarded == 0


# ----------------------------------------------------------------------------- skipping
def test_diffuse_only_scene_has_no_glossy_specular_or_hybrid_buffers():
    scene = load_scene("cornell")
    r = render(scene, "main", spp=2, resolution=(32, 32))
    assert r.components == ("D", "ID")
    assert set(r.films) == {"D", "ID"}  # no IG / IS film, no full tracer (no H)
    assert set(r.stats) == {"D", "ID"}  # so no IG / IS rays were traced
    np.testing.assert_array_equal(r.image("IS"), 0.0)
    np.testing.assert_array_equal(r.image("H"), 0.0)


def test_pixels_without_the_lobe_are_exactly_zero_and_only_probed():
    scene = load_scene("cornell-glossy")
    res = (48, 48)
    r = render(scene, "main", spp=4, resolution=res, components=("IG", "IS"))
    lobes = L.material_lobes(scene.materials)
    for comp, lobe in (("IG", L.GLOSSY), ("IS", L.SPECULAR)):
        film = r.films[comp]
        pix = dedicated_pixels(r.gbuffer, lobes, lobe)
        outside = np.ones(res[0] * res[1], bool)
        outside[pix] = False
        assert 0 < pix.size < 0.5 * outside.size  # the blocks cover a minority of the image
        # Every pixel holds its 4 nominal samples; outside the mask most are untraced zeros.
        assert np.all(film.count[0] == 4)
        np.testing.assert_array_equal(r.image(comp).reshape(-1, 3)[outside], 0.0)
        probes = sum(p.size for p, *_ in probe_batches(np.flatnonzero(outside), 0, 4, 1 << 17, seed=0,
                                                       stream=make_estimator(comp, r.components).stream))
        assert 0 < probes < 0.25 * outside.sum() * 4  # about PROBE_RATE of the outside samples
        assert r.stats[comp].paths == pix.size * 4 + probes
        # Inside the mask, pixels whose visible material has the lobe do get light.
        has = (r.gbuffer.lobe_mask(lobes) & lobe) != 0
        assert r.image(comp)[has].sum() > 0


def test_component_restriction_renders_only_what_is_asked():
    scene = load_scene("cornell-glossy")
    r = render(scene, "main", spp=1, resolution=(16, 16), components=("ID",))
    assert set(r.films) == {"ID"}
    np.testing.assert_array_equal(r.image("D"), 0.0)


# ----------------------------------------------------------------------------- stiff materials
@pytest.mark.parametrize("wall", [
    material(rho_d=(0.2,) * 3, rho_g=(0.7,) * 3, glossy=L.WARD, alpha=1e-6),
    material(rho_g=(0.9,) * 3, glossy=L.PHONG, n=1e5),
    material(rho_g=(0.9,) * 3, glossy=L.PHONG, n=1.0),
    material(rho_g=(0.9,) * 3, glossy=L.PHONG, n=320.0),
    material(rho_d=(0.1,) * 3, rho_g=(0.8,) * 3, glossy=L.GGX, alpha=1e-6),
    material(rho_s=(1.0,) * 3, specular=L.DIELECTRIC, ior=1.5),
], ids=["ward-alpha-1e-6", "phong-1e5", "phong-1", "phong-320", "ggx-alpha-1e-6", "glass"])
def test_stiff_materials_give_finite_buffers(wall):
    r = render(lit_box(wall), "main", spp=4, seed=2)
    assert_all_finite(r)


def test_grazing_view_of_a_sharp_ward_floor_is_finite():
    wall = material(rho_d=(0.3,) * 3, rho_g=(0.6,) * 3, glossy=L.WARD, alpha=1e-4)
    r = render(lit_box(wall, look=(0.0, -0.999, 50.0)), "main", spp=4)
    assert_all_finite(r)


def test_two_mirrors_facing_each_other_stop_at_the_depth_cutoff():
    mats = [material(rho_s=(0.95,) * 3, specular=L.MIRROR), material(emit=(1.0, 1.0, 1.0), two_sided=True)]
    tris = quad((-10, -10, 0), (20, 0, 0), (0, 20, 0)) + quad((-10, -10, 1), (0, 20, 0), (20, 0, 0))
    tris += quad((-0.05, -0.05, 0.5), (0.1, 0, 0), (0, 0.1, 0))  # a small light between them
    view = View("main", np.array([0.3, 0.0, 0.5]), np.array([0.3, 0.05, 0.0]), np.array([0.0, 1.0, 0.0]),
                40.0, 8, 8)
    scene = make_scene(tris, mats, [0, 0, 0, 0, 1, 1], {"main": view})
    for mb in (1, 4, 8):
        r = render(scene, "main", spp=2, max_bounces=mb)
        assert_all_finite(r)
        paths = 64 * 2
        for st in r.stats.values():
            assert st.rays <= st.paths * (mb + 2)  # camera ray + one per scattering vertex
        assert r.stats["D"].paths == paths


def test_tiny_bright_light_gives_finite_values():
    mats = [material(rho_d=(0.5,) * 3), material(emit=(1e9,) * 3)]
    tris = box_inward((-1, -1, -1), (1, 1, 1)) + quad((0, 0.999, 0), (1e-4, 0, 0), (0, 0, 1e-4))
    view = View("main", np.array([0.0, 0.0, -0.9]), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
                90.0, 8, 8)
    scene = make_scene(tris, mats, [0] * 12 + [1, 1], {"main": view})
    r = render(scene, "main", spp=8)
    assert_all_finite(r)
    assert r.image("D").max() > 0


def test_black_scene_and_a_view_of_nothing_are_zero():
    scene = furnace_box(0.5, 0.0, res=8)  # no emitter anywhere
    r = render(scene, "main", spp=2)
    for c in r.components:
        np.testing.assert_array_equal(r.image(c), 0.0)
    mats = [material(rho_d=(0.5,) * 3), material(emit=(1.0,) * 3)]
    scene = make_scene(quad((0, 0, 5), (1, 0, 0), (0, 1, 0)) + quad((0, 0, 6), (0, 1, 0), (1, 0, 0)),
                       mats, [0, 0, 1, 1],
                       {"away": View("away", np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]),
                                     45.0, 8, 8)})
    r = render(scene, "away", spp=2)
    np.testing.assert_array_equal(r.image("gold"), 0.0)
    gb = render_gbuffer(scene, "away")
    assert np.all(gb.material_id == -1) and np.all(np.isinf(gb.depth))


def test_empty_resolution_is_a_clear_error():
    scene = furnace_box(0.5, 0.5, res=8)
    with pytest.raises(SceneError, match="resolution"):
        render(scene, "main", spp=1, resolution=(0, 0))


# ----------------------------------------------------------------------------- bad geometry
def test_nan_vertices_and_degenerate_triangles_are_refused_by_the_scene():
    tris = np.array(box_inward((-1, -1, -1), (1, 1, 1)), float)
    bad = tris.copy()
    bad[3, 1, 2] = np.nan
    with pytest.raises(SceneError, match="non-finite"):
        make_scene(bad, [material(rho_d=(0.5,) * 3)], [0] * 12, {})
    degenerate = tris.copy()
    degenerate[2, 2] = degenerate[2, 0]
    with pytest.raises(SceneError, match="degenerate"):
        make_scene(degenerate, [material(rho_d=(0.5,) * 3)], [0] * 12, {})


def test_reflectance_above_one_is_refused_by_the_scene():
    tris = box_inward((-1, -1, -1), (1, 1, 1))
    with pytest.raises(SceneError, match="m0"):
        make_scene(tris, [material(rho_d=(0.7,) * 3, rho_g=(0.5,) * 3, glossy=L.WARD)], [0] * 12, {})
    with pytest.raises(SceneError, match="m0"):
        make_scene(tris, [material(rho_d=(-0.1, 0.5, 0.5))], [0] * 12, {})


# ----------------------------------------------------------------------------- accumulation
def test_ten_million_samples_accumulate_accurately_in_float64():
    n = 10_000_000
    value = 0.1
    acc = np.full((n, 5, 3), value)
    acc[:, 1:] = 0.0
    film = Film.empty(("D",), 1, 1)
    slots = np.array([0, -1, -1, -1, -1], np.int32)
    flush_film(film, np.zeros(n, np.int64), acc, slots)
    assert film.count[0, 0] == n
    assert abs(film.mean("D")[0, 0, 0] - value) < n * np.finfo(float).eps * value  # naive float64 bound
    assert film.variance("D")[0, 0, 0] < 1e-9 * value**2
    # The same running sum in float32 is visibly wrong, so this test can tell the difference.
    s32 = np.cumsum(np.full(n, value, np.float32), dtype=np.float32)[-1]  # sequential float32 sum
    assert abs(float(s32) / n - value) > 1e-3 * value


def test_non_finite_samples_are_discarded_and_counted():
    acc = np.zeros((4, 5, 3))
    acc[:, 0] = 1.0
    acc[1, 0, 2] = np.nan
    acc[2, 0, 0] = np.inf
    film = Film.empty(("D",), 2, 1)
    slots = np.array([0, -1, -1, -1, -1], np.int32)
    d = flush_film(film, np.array([0, 0, 1, 1]), acc, slots)
    assert d == 2
    assert np.all(np.isfinite(film.sum))
    np.testing.assert_allclose(film.mean("D")[0, :, 0], [0.5, 0.5])  # a dropped sample counts as 0


def test_renders_are_reproducible_and_seeds_matter():
    scene = furnace_box(0.5, 0.5, res=8)
    a = render(scene, "main", spp=4, seed=7)
    b = render(scene, "main", spp=4, seed=7)
    c = render(scene, "main", spp=4, seed=8)
    np.testing.assert_array_equal(a.image("gold"), b.image("gold"))
    assert not np.array_equal(a.image("gold"), c.image("gold"))
