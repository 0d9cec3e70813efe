"""Embree called from the kernels (``tracer.embree_native``) and the megakernel loop.

The megakernel follows each path to its end in one thread and the wavefront loop runs one
stage at a time over the whole batch; both run the same shading code in the same order per
path, so their films must agree bit for bit, as must the ray and class counts.  The native
Embree queries must return exactly what embreex returns for the same rays.
"""
import numpy as np
import pytest

from tracer.bvh import Bvh
from tracer.camera import camera_basis
from tracer.environment import Environment
from tracer.estimators import make_estimator, scene_components
from tracer.film import Film
from tracer.integrator import ClassCounts, Integrator
from tracer.scene_file import load_scene

from scene_builders import box_inward, make_scene, material, quad
from tracer.scene import View

pytestmark = pytest.mark.skipif(not load_scene("cornell").bvh.native, reason="Embree not callable natively here")


def _random_rays(tri, n, seed):
    rng = np.random.default_rng(seed)
    pts = tri.reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    o = (lo + (hi - lo) * (0.05 + 0.9 * rng.random((n, 3)))).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    return o, d


@pytest.mark.parametrize("robust", [False, True])
@pytest.mark.parametrize("name", ["cornell", "kitchen"])
def test_native_queries_equal_embreex(name, robust):
    tri = load_scene(name).tri_vertices
    native, wrapped = Bvh(tri, native=True, robust=robust), Bvh(tri, native=False, robust=robust)
    assert native.native is not None and wrapped.native is None
    n = 20000
    o, d = _random_rays(tri, n, 1)
    got = [np.zeros(n, np.float32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    ref = [np.zeros(n, np.float32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    native.intersect(o, d, *got)
    wrapped.intersect(o, d, *ref)
    hit = ref[1] >= 0
    assert 0.2 < hit.mean() <= 1.0
    np.testing.assert_array_equal(got[1], ref[1])
    for g, r in zip((got[0], got[2], got[3]), (ref[0], ref[2], ref[3])):
        np.testing.assert_array_equal(g[hit], r[hit])
    # Shadow rays to half of each hit distance (unblocked) and beyond it (blocked), and to misses.
    tmax = np.where(hit, ref[0] * np.where(np.arange(n) % 2 == 0, 0.5, 1.5), 1e30).astype(np.float32)
    kept = tmax.copy()
    b_native, b_wrapped = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
    native.occluded(o, d, tmax, b_native)
    wrapped.occluded(o, d, tmax, b_wrapped)
    np.testing.assert_array_equal(b_native, b_wrapped)
    np.testing.assert_array_equal(tmax, kept)  # the caller's distances are never written
    assert b_native[hit & (np.arange(n) % 2 == 1)].mean() > 0.99 and not b_native[~hit].any()


def _env_scene():
    """An open box under an environment map: escapes, map NEE and MIS on escape, all lobes."""
    mats = [material(rho_d=(0.5, 0.4, 0.3)), material(rho_d=(0.2, 0.2, 0.2), rho_g=(0.5, 0.5, 0.5), glossy=3,
                                                     alpha=0.2),
            material(rho_s=(0.9, 0.9, 0.9), specular=1)]
    tris = box_inward((-1, -1, -1), (1, 1, 1))[:-2]  # no ceiling
    tris += quad((-0.5, -0.99, -0.5), (1, 0, 0), (0, 0, 1))
    tri_mat = [0] * 8 + [1] * 2 + [2] * (len(tris) - 10)
    img = np.full((16, 32, 3), 0.2)
    img[2:4, 10:12] = 40.0  # a sun
    view = View("main", np.array([0.0, 0.0, 0.9]), np.array([0.0, -0.3, -1.0]), np.array([0.0, 1.0, 0.0]),
                70.0, 32, 24)
    scene = make_scene(tris, mats, tri_mat, {"main": view}, name="env-box")
    scene.set_environment(Environment("map", texels=img))
    assert scene.env_select > 0.0
    return scene


def _scene(name):
    return _env_scene() if name == "env-box" else load_scene(name)


@pytest.mark.parametrize("name,estimator,keep,weighted,sampler", [
    ("cornell-glossy", "full", None, False, "sobol"),
    ("cornell-glossy", "full", None, False, "independent"),
    ("cornell-glossy", "IG", None, False, "sobol"),
    ("kitchen", "full", (1.0, 0.5, 0.25, 1.0, 0.5), True, "sobol"),
    ("env-box", "full", (1.0, 0.7, 0.6, 0.5, 0.8), False, "sobol"),
    ("env-box", "D", None, False, "independent"),
])
def test_megakernel_equals_wavefront_bit_for_bit(name, estimator, keep, weighted, sampler):
    scene = _scene(name)
    view = scene.view(None).with_resolution(40, 30) if name != "env-box" else scene.view(None)
    cam = camera_basis(view)
    comps = scene_components(scene.lobes_present())
    est = make_estimator(estimator, comps)
    n = view.width * view.height
    spp = 3
    pix = np.tile(np.arange(n), spp)
    smp = np.repeat(np.arange(spp), n)
    weight = np.linspace(0.5, 2.0, pix.size)
    results = {}
    for loop in ("wavefront", "megakernel"):
        integ = Integrator(scene, loop=loop, batch_size=1000, sampler=sampler)  # several batches, a short last one
        integ.class_counts = ClassCounts()
        film = Film.empty(est.records, view.width, view.height, weighted=weighted)
        cw = np.array([1.0, 2.0, 0.5, 1.5, 1.0]) if weighted else None
        stats = integ.trace(est, cam, pix, smp, film, seed=7, weight=weight, class_keep=keep, class_weight=cw)
        results[loop] = (film, stats, integ.class_counts)
    (fa, sa, ca), (fb, sb, cb) = results["wavefront"], results["megakernel"]
    assert sa.rays > sa.paths and (sa.rays, sa.shadow_rays, sa.paths, sa.discarded) == (
        sb.rays, sb.shadow_rays, sb.paths, sb.discarded)
    np.testing.assert_array_equal(fa.sum, fb.sum)
    np.testing.assert_array_equal(fa.sumsq, fb.sumsq)
    np.testing.assert_array_equal(fa.count, fb.count)
    assert fa.sum.any()
    for field in ("rays", "arrivals", "hybrid_from"):
        np.testing.assert_array_equal(getattr(ca, field), getattr(cb, field))
    assert ca.rays.sum() == sa.rays + sa.shadow_rays


def test_default_loop_is_the_megakernel():
    scene = load_scene("cornell")
    assert Integrator(scene).loop == "megakernel"
    assert Integrator(scene, loop="wavefront").loop == "wavefront"
    with pytest.raises(ValueError, match="loop"):
        Integrator(scene, loop="packets")


def test_shared_primary_is_the_same_in_both_loops():
    scene = load_scene("cornell-glossy")
    view = scene.view(None).with_resolution(24, 18)
    cam = camera_basis(view)
    comps = scene_components(scene.lobes_present())
    ests = [make_estimator(n, comps) for n in ("D", "ID", "IG", "IS", "full")]
    n = view.width * view.height
    pix, smp = np.tile(np.arange(n), 3), np.repeat(np.arange(3), n)
    out = {}
    for loop in ("wavefront", "megakernel"):
        integ = Integrator(scene, loop=loop, batch_size=500)
        films = [Film.empty(e.records, view.width, view.height) for e in ests]
        stats = integ.trace_shared_primary(ests, cam, pix, smp, films, seed=5)
        out[loop] = (films, stats)
    for fa, fb in zip(out["wavefront"][0], out["megakernel"][0]):
        np.testing.assert_array_equal(fa.sum, fb.sum)
        np.testing.assert_array_equal(fa.count, fb.count)
        assert np.all(fa.count == 3)
    assert [(s.paths, s.rays, s.shadow_rays) for s in out["wavefront"][1]] == [
        (s.paths, s.rays, s.shadow_rays) for s in out["megakernel"][1]]


def test_without_native_embree_the_wavefront_loop_on_embreex_gives_the_same_film():
    native = load_scene("cornell-glossy")
    fallback = load_scene("cornell-glossy")
    fallback._bvh = Bvh(fallback.tri_vertices, native=False)  # as where libembree4 cannot be loaded
    view = native.view(None).with_resolution(24, 18)
    cam = camera_basis(view)
    est = make_estimator("full", scene_components(native.lobes_present()))
    n = view.width * view.height
    pix, smp = np.tile(np.arange(n), 2), np.repeat(np.arange(2), n)
    films = []
    for scene in (native, fallback):
        integ = Integrator(scene)
        films.append(Film.empty(est.records, view.width, view.height))
        integ.trace(est, cam, pix, smp, films[-1], seed=3)
    assert Integrator(fallback).loop == "wavefront" and Integrator(native).loop == "megakernel"
    with pytest.raises(ValueError, match="natively"):
        Integrator(fallback, loop="megakernel")
    np.testing.assert_array_equal(films[0].sum, films[1].sum)
    np.testing.assert_array_equal(films[0].count, films[1].count)


def test_work_items_spread_their_ranges_over_the_batch():
    """Each thread of numba's static schedule takes a contiguous block of work items; the
    ranges of paths (and of flushed pixels) those items take are spread over the whole batch,
    so that two parts of an image with unequal path lengths do not leave a thread idle."""
    from tracer.path_kernels import spread_chunk

    for chunks in (1, 2, 4, 256):
        ranges = [spread_chunk(c, chunks) for c in range(chunks)]
        assert sorted(ranges) == list(range(chunks))  # every range taken once
        for threads in (2, 4):
            if chunks >= threads:
                block = chunks // threads
                for t in range(threads):  # thread t's ranges: every threads-th one
                    mine = sorted(ranges[t * block:(t + 1) * block])
                    assert np.all(np.diff(mine) == threads) and mine[0] < threads, (chunks, threads, t)
    assert [spread_chunk(c, 6) for c in range(6)] == list(range(6))  # not a power of two: as is


def test_flat_triangles_shade_as_their_interpolated_normal_would():
    """A triangle whose corners share one normal is shaded with that normal as it is (no
    interpolation, no normalisation).  Nudging one corner's normal by one unit in the last
    place sends every triangle through the interpolating branch, whose normal then differs
    from the shared one by rounding alone: the films must agree to far below any Monte Carlo
    difference (a wrong normal on the shortcut would change them at the percent level)."""
    shortcut, smooth = load_scene("cornell-glossy"), load_scene("cornell-glossy")
    n = smooth.tri_normals
    assert np.all(n[:, 0] == n[:, 1]) and np.all(n[:, 0] == n[:, 2])  # every triangle is flat
    n[:, 1, 0] = np.nextafter(n[:, 1, 0], 2.0)
    view = shortcut.view(None).with_resolution(24, 18)
    cam = camera_basis(view)
    est = make_estimator("full", scene_components(shortcut.lobes_present()))
    npix = view.width * view.height
    pix, smp = np.tile(np.arange(npix), 4), np.repeat(np.arange(4), npix)
    films = []
    for scene in (shortcut, smooth):
        films.append(Film.empty(est.records, view.width, view.height))
        Integrator(scene).trace(est, cam, pix, smp, films[-1], seed=11)
    assert films[0].sum.any()
    np.testing.assert_allclose(films[1].sum, films[0].sum, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(films[1].count, films[0].count)
