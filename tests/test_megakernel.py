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


@pytest.mark.parametrize("n", [1, 511, 512, 513, 3001, 70001])
def test_batch_queries_answer_every_ray_whatever_the_batch_size(n):
    """The batch kernels split a batch into ranges of 512 rays, one per work item: every ray is
    answered, as embreex answers it, at sizes on either side of the range length."""
    tri = load_scene("cornell").tri_vertices
    native, wrapped = Bvh(tri, native=True), Bvh(tri, native=False)
    o, d = _random_rays(tri, n, 5)
    got = [np.full(n, np.nan, np.float32), np.full(n, -7, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    ref = [np.zeros(n, np.float32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    native.intersect(o, d, *got)
    wrapped.intersect(o, d, *ref)
    np.testing.assert_array_equal(got[0], ref[0])  # misses included: tfar 1e37 on both sides
    np.testing.assert_array_equal(got[1], ref[1])
    tmax = np.where(ref[1] >= 0, ref[0] * np.where(np.arange(n) % 2 == 0, 0.5, 1.5), 1e30).astype(np.float32)
    b_native = np.zeros(n, np.bool_)
    b_native[::3] = True  # stale values that a skipped ray would leave
    b_wrapped = np.zeros(n, np.bool_)
    native.occluded(o, d, tmax, b_native)
    wrapped.occluded(o, d, tmax, b_wrapped)
    np.testing.assert_array_equal(b_native, b_wrapped)


def test_replay_in_order_answers_as_the_batch_queries():
    """``pic speed``'s ceiling traces closest-hit and shadow rays mixed in one batch: each ray
    gets the answer the separate batch queries give it."""
    from tracer.embree_native import replay_in_order

    tri = load_scene("cornell").tri_vertices
    bvh = Bvh(tri, native=True)
    n = 5001
    o, d = _random_rays(tri, n, 9)
    ref = [np.zeros(n, np.float32), np.zeros(n, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)]
    bvh.intersect(o, d, *ref)
    shadow = np.arange(n) % 3 == 1
    tmax = np.where(shadow, np.where(np.arange(n) % 2 == 0, 0.5, 1.5) * np.minimum(ref[0], 1e30), 1e37)
    tmax = tmax.astype(np.float32)
    blocked = np.zeros(n, np.bool_)
    bvh.occluded(o, d, tmax, blocked)
    tfar = np.full(n, np.nan, np.float32)
    replay_in_order(bvh.handle, o, d, tmax, shadow, tfar)
    np.testing.assert_array_equal(tfar[~shadow], ref[0][~shadow])
    np.testing.assert_array_equal(tfar[shadow], np.where(blocked, -np.inf, tmax)[shadow])
    assert blocked[shadow].any() and not blocked[shadow].all()


def test_path_order_puts_the_recorded_rays_in_the_megakernels_order():
    """The wavefront loop records its batches bounce by bounce; ``path_order`` lists them path
    after path (trace batch after trace batch), each path's rays in the order it cast them.
    On a real log: each path's closest-hit rays after the first start where the previous one
    ended (its origin is offset from that hit point by the scene's epsilon), and each shadow ray
    starts from the point found by the closest-hit ray before it."""
    from tracer.integrator import path_order

    scene = load_scene("cornell")
    est = make_estimator("full", scene_components(scene.lobes_present()))
    integ = Integrator(scene, loop="wavefront", batch_size=150)
    integ.ray_log = []
    view = scene.view(None).with_resolution(16, 16)
    integ.trace(est, camera_basis(view), np.arange(256), np.zeros(256, np.int64), Film.empty(est.records, 16, 16))
    log = integ.ray_log
    assert {b.batch for b in log} == {0, 1}  # 256 paths in trace batches of 150
    o, d, t, shadow = path_order(log)
    n = sum(b.origins.shape[0] for b in log)
    assert o.shape == (n, 3) and shadow.sum() == sum(b.origins.shape[0] for b in log if b.shadow)
    # The rays, path by path: path ids in the order of the log's entries.
    ids = np.concatenate([b.paths + 1000 * b.batch for b in log])
    entry = np.concatenate([np.full(b.origins.shape[0], i) for i, b in enumerate(log)])
    order = np.lexsort((entry, ids))
    np.testing.assert_array_equal(o, np.concatenate([b.origins for b in log])[order])
    # Each ray but a path's first starts near the point the closest-hit ray before it found.
    bvh = Bvh(scene.tri_vertices, native=True)
    m = n
    hit = [np.zeros(m, np.float32), np.zeros(m, np.int32), np.zeros(m, np.float32), np.zeros(m, np.float32)]
    bvh.intersect(o, d, *hit)
    path = ids[order]
    prev_hit = None
    gaps = []
    for i in range(n):
        if i and path[i] == path[i - 1] and prev_hit is not None:
            gaps.append(np.linalg.norm(o[i] - prev_hit))
        if not shadow[i]:
            prev_hit = o[i] + hit[0][i] * d[i] if hit[1][i] >= 0 else None
        if i + 1 < n and path[i + 1] != path[i]:
            prev_hit = None
    assert len(gaps) > n / 2 and max(gaps) < 1e-2 * np.ptp(scene.tri_vertices)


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
        counts = ClassCounts()
        film = Film.empty(est.records, view.width, view.height, weighted=weighted)
        cw = np.array([1.0, 2.0, 0.5, 1.5, 1.0]) if weighted else None
        stats = integ.trace(est, cam, pix, smp, film, seed=7, weight=weight, class_keep=keep, class_weight=cw,
                            class_counts=counts)
        results[loop] = (film, stats, counts)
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
        counts = ClassCounts()
        stats = integ.trace_shared_primary(ests, cam, pix, smp, films, seed=5, class_counts=counts)
        out[loop] = (films, stats, counts)
    for fa, fb in zip(out["wavefront"][0], out["megakernel"][0]):
        np.testing.assert_array_equal(fa.sum, fb.sum)
        np.testing.assert_array_equal(fa.count, fb.count)
        assert np.all(fa.count == 3)
    assert [(s.paths, s.rays, s.shadow_rays) for s in out["wavefront"][1]] == [
        (s.paths, s.rays, s.shadow_rays) for s in out["megakernel"][1]]
    ca, cb = out["wavefront"][2], out["megakernel"][2]
    for field in ("rays", "arrivals", "hybrid_from"):
        np.testing.assert_array_equal(getattr(ca, field), getattr(cb, field))
    assert ca.rays.sum() == sum(s.rays + s.shadow_rays for s in out["wavefront"][1])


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
    from tracer.work_split import spread_chunk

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
