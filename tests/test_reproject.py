"""Reprojection through the G-buffer (tracer/projection.py, tracer/reproject.py): the projection
inverts the camera, a still camera maps every pixel to itself, a translation over analytic
planes maps where the geometry says, disocclusions and points that leave the frame are
rejected, and carried films read as tracer/film.py defines them."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from scene_builders import make_scene, material, quad
from tracer.camera import _camera_dir, camera_basis, generate_camera_rays
from tracer.film import Film
from tracer.gbuffer import render_gbuffer_with
from tracer.projection import pixel_footprint, pixel_points, project_points
from tracer.reproject import HIDDEN, KEPT, MATERIAL, NORMAL, OUT_OF_FRAME, carry_film, reproject
from tracer.scene import View

W, H = 64, 48
FOV = 40.0
TAN = math.tan(math.radians(FOV) / 2)
NEAR_Z, STRIP = 1.0, 0.5  # the near plane: a strip |x| <= 0.5 at z = 1, full height


def _view(eye, look=None, up=(0.0, 1.0, 0.0), w=W, h=H, fov=FOV):
    eye = np.asarray(eye, float)
    look = eye - [0.0, 0.0, 1.0] if look is None else np.asarray(look, float)
    return View("v", eye, look, np.asarray(up, float), fov, w, h)


@pytest.fixture(scope="module")
def far_plane():
    """The plane z = 0 (normal +z), far larger than any view of it."""
    tris = quad((-100, -100, 0), (200, 0, 0), (0, 200, 0))
    return make_scene(tris, [material(rho_d=(0.5,) * 3)], [0, 0], {"v": _view((0, 0, 4))})


@pytest.fixture(scope="module")
def two_planes():
    """The far plane and, in front of it, the strip |x| <= STRIP at z = NEAR_Z, one material."""
    tris = quad((-100, -100, 0), (200, 0, 0), (0, 200, 0)) + quad((-STRIP, -100, NEAR_Z), (2 * STRIP, 0, 0),
                                                                  (0, 200, 0))
    return make_scene(tris, [material(rho_d=(0.5,) * 3)], [0] * 4, {"v": _view((0, 0, 4))})


def _frame(scene, view):
    cam = camera_basis(view)
    return cam, render_gbuffer_with(scene, cam)


def _pixel_centres(w=W, h=H):
    p = np.arange(w * h)
    return p % w + 0.5, p // w + 0.5


# --- the projection --------------------------------------------------------------------
def test_projection_inverts_the_camera():
    rng = np.random.default_rng(1)
    view = View("v", np.array([1.0, -2.0, 3.0]), np.array([-0.5, 0.4, 0.2]), np.array([0.3, 1.0, 0.1]), 55.0, 37, 23)
    cam = camera_basis(view)
    f = rng.uniform([0, 0], [37, 23], size=(500, 2))
    dirs = np.array([_camera_dir(cam.forward, cam.right, cam.up, 2 * x / 37 - 1, 1 - 2 * y / 23) for x, y in f])
    t = rng.uniform(0.1, 50.0, 500)
    pos, front = project_points(cam, cam.eye + t[:, None] * dirs)
    assert front.all()
    np.testing.assert_allclose(pos, f, atol=1e-9)
    behind = project_points(cam, cam.eye - dirs)
    assert not behind[1].any() and np.all(behind[0] == -1.0)


def test_pixel_points_use_the_gbuffer_rays(far_plane):
    cam, gb = _frame(far_plane, _view((0.2, 0.1, 4.0)))
    n = W * H
    d64 = np.zeros((n, 3))
    generate_camera_rays(cam.eye, cam.forward, cam.right, cam.up, W, H, np.arange(n), np.zeros(n, np.int64), 0, 0,
                         False, False, np.zeros(n, np.uint64), np.zeros((n, 3), np.float32),
                         np.zeros((n, 3), np.float32), d64)
    points, dirs = pixel_points(cam, gb.depth)
    assert np.array_equal(dirs, d64)
    assert np.max(np.abs(points[:, 2])) < 1e-5  # on the plane z = 0 (embree's float32 distance)
    np.testing.assert_allclose(pixel_footprint(cam, 4.0), 4.0 * 2 * TAN / H, rtol=1e-15)


# --- the map ----------------------------------------------------------------------------
def test_a_still_camera_maps_every_pixel_to_itself(two_planes):
    cam, gb = _frame(two_planes, _view((0.1, 0.0, 4.0), look=(0.3, 0.2, 0.0)))
    r = reproject(cam, gb, cam, gb)
    assert np.all(r.status == KEPT)
    assert np.array_equal(r.source, np.arange(W * H))
    own = np.take_along_axis(r.taps, np.argmax(r.weights, axis=1)[:, None], 1)[:, 0]
    assert np.array_equal(own, np.arange(W * H))
    assert np.all(r.weights.max(axis=1) == 1.0) and np.all(r.weights.sum(axis=1) == 1.0)


def _expected_translation(eye0, eye1):
    """Where each new pixel's point on the plane z = 0 lies in the previous view (both views
    looking down -z with up +y): (fx, fy) per pixel, from similar triangles."""
    fx, fy = _pixel_centres()
    ps0, ps1 = eye0[2] * 2 * TAN / H, eye1[2] * 2 * TAN / H  # a pixel's size on the plane
    x = eye1[0] + (fx - W / 2) * ps1
    y = eye1[1] - (fy - H / 2) * ps1
    return W / 2 + (x - eye0[0]) / ps0, H / 2 - (y - eye0[1]) / ps0


@pytest.mark.parametrize("move", [(2.25, 0.0, 0.0), (-0.6, 1.3, 0.0), (0.4, -0.2, -0.5), (3.0, 2.0, 0.7)])
def test_a_translation_over_a_plane_maps_where_the_geometry_says(far_plane, move):
    eye0 = np.array([0.0, 0.0, 4.0])
    px_size = 4.0 * 2 * TAN / H
    eye1 = eye0 + np.array([move[0] * px_size, move[1] * px_size, move[2]])
    cam0, gb0 = _frame(far_plane, _view(eye0))
    cam1, gb1 = _frame(far_plane, _view(eye1))
    r = reproject(cam0, gb0, cam1, gb1)
    ex, ey = _expected_translation(eye0, eye1)
    np.testing.assert_allclose(r.position[:, 0], ex, atol=2e-5)
    np.testing.assert_allclose(r.position[:, 1], ey, atol=2e-5)
    inside = (ex >= 0) & (ex < W) & (ey >= 0) & (ey < H)
    margin = (np.abs(ex - np.round(ex)) > 1e-3) | (np.abs(ey - np.round(ey)) > 1e-3)  # not on a border
    assert np.all(r.status[inside & margin] == KEPT) and np.all(r.status[~inside & margin] == OUT_OF_FRAME)
    kept = r.status == KEPT
    assert kept.sum() > W * H / 3
    # the bilinear taps: the four previous centres around (ex, ey), weighted by their distance,
    # those under the snap weight left out
    gx, gy = ex - 0.5, ey - 0.5
    x0, y0 = np.floor(gx), np.floor(gy)
    tx, ty = gx - x0, gy - y0
    taps = np.stack([y0 * W + x0, y0 * W + x0 + 1, (y0 + 1) * W + x0, (y0 + 1) * W + x0 + 1], 1).astype(np.int64)
    weights = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty], 1)
    clear = np.all(np.abs(weights - 1e-3) > 1e-4, axis=1)  # not at the snap threshold
    taps = np.where(weights >= 1e-3, taps, -1)
    weights = np.where(weights >= 1e-3, weights, 0.0)
    weights /= weights.sum(axis=1, keepdims=True)
    interior = kept & clear & (ex > 1) & (ex < W - 1) & (ey > 1) & (ey < H - 1)
    assert interior.sum() > W * H / 4
    # a tap set compared as a set: at a fraction of exactly 0 or 1, round-off picks which of the
    # two slots holds the full weight
    def by_tap(t, w):
        order = np.argsort(t, axis=1)
        return np.take_along_axis(t, order, 1), np.take_along_axis(w, order, 1)

    got_t, got_w = by_tap(r.taps[interior], r.weights[interior])
    exp_t, exp_w = by_tap(taps[interior], weights[interior])
    assert np.array_equal(got_t, exp_t)
    np.testing.assert_allclose(got_w, exp_w, atol=1e-4)
    assert np.array_equal(r.source[kept], (np.floor(ey) * W + np.floor(ex)).astype(np.int64)[kept])
    assert np.all(r.source[~kept] == -1) and np.all(r.taps[~kept] == -1) and np.all(r.weights[~kept] == 0)


def _strip_hides(eye, x):
    """Whether the strip hides the far plane's point at x (z = 0) from ``eye`` (its crossing of z = 1)."""
    crossing = eye[0] + (x - eye[0]) * (eye[2] - NEAR_Z) / eye[2]
    return np.abs(crossing) <= STRIP


def test_disoccluded_pixels_are_rejected_and_the_others_kept(two_planes):
    eye0, eye1 = np.array([0.0, 0.0, 4.0]), np.array([0.45, 0.05, 4.0])
    cam0, gb0 = _frame(two_planes, _view(eye0))
    cam1, gb1 = _frame(two_planes, _view(eye1))
    r = reproject(cam0, gb0, cam1, gb1)
    fx, fy = _pixel_centres()
    # what each new pixel sees, analytically: the strip where its ray crosses z = 1 inside it
    d = np.stack([(2 * fx / W - 1) * TAN * W / H, (1 - 2 * fy / H) * TAN, -np.ones(W * H)], axis=1)
    at_strip = eye1[0] + d[:, 0] * (eye1[2] - NEAR_Z)
    sees_strip = np.abs(at_strip) <= STRIP
    far_x = eye1[0] + d[:, 0] * eye1[2]
    np.testing.assert_allclose(gb1.depth.ravel(), np.where(sees_strip, eye1[2] - NEAR_Z, eye1[2])
                               * np.linalg.norm(d, axis=1), rtol=1e-6)
    hidden = ~sees_strip & _strip_hides(eye0, far_x)
    # near the strip's silhouette in the previous image, the previous pixel's centre may see
    # the other surface than the exact projection does: leave out a one-pixel band there
    edges = W / 2 + np.array([-STRIP, STRIP]) / ((eye0[2] - NEAR_Z) * 2 * TAN / H)
    band = np.min(np.abs(r.position[:, 0][:, None] - edges[None, :]), axis=1) < 1.0
    inside = (r.position[:, 0] >= 0) & (r.position[:, 0] < W) & (r.position[:, 1] >= 0) & (r.position[:, 1] < H)
    hidden &= inside
    assert hidden.sum() > 2 * H and (~hidden & inside & ~band).sum() > W * H / 2
    assert np.all(r.status[hidden & ~band] == HIDDEN)
    assert np.all(r.status[~hidden & inside & ~band] == KEPT)
    assert np.all(r.status[~inside] == OUT_OF_FRAME)
    # no kept pixel takes a tap from the other surface
    prev_points, _ = pixel_points(cam0, gb0.depth)
    new_points, _ = pixel_points(cam1, gb1.depth)
    used = r.taps >= 0
    tap_z = np.where(used, prev_points[np.maximum(r.taps, 0), 2], np.nan)
    diff = np.abs(tap_z - new_points[:, 2:3])
    assert np.all(diff[used] < 1e-4)


def test_a_different_material_or_normal_is_rejected(far_plane):
    cam, gb = _frame(far_plane, _view((0.0, 0.0, 4.0)))
    block = np.zeros((H, W), bool)
    block[10:20, 10:20] = True
    prev = dataclasses.replace(gb, material_id=np.where(block, 7, gb.material_id).astype(np.int32))
    r = reproject(cam, prev, cam, gb)
    assert np.all(r.status.reshape(H, W)[block] == MATERIAL) and np.all(r.status.reshape(H, W)[~block] == KEPT)
    tilted = gb.normal.copy()
    tilted[block] = [0.0, math.sin(0.6), math.cos(0.6)]  # 34 degrees off
    r = reproject(cam, dataclasses.replace(gb, normal=tilted), cam, gb)
    assert np.all(r.status.reshape(H, W)[block] == NORMAL) and np.all(r.status.reshape(H, W)[~block] == KEPT)
    slight = gb.normal.copy()
    slight[block] = [0.0, math.sin(0.3), math.cos(0.3)]  # 17 degrees: within the default 26
    assert np.all(reproject(cam, dataclasses.replace(gb, normal=slight), cam, gb).status == KEPT)


def test_the_background_is_mapped_by_direction():
    """A strip in front of nothing: a camera move and turn maps the background by direction alone."""
    tris = quad((-0.5, -100, 0), (1, 0, 0), (0, 200, 0))
    scene = make_scene(tris, [material(rho_d=(0.5,) * 3)], [0, 0], {"v": _view((0, 0, 4))})
    v0 = _view((0.0, 0.0, 4.0))
    v1 = _view((0.6, 0.0, 4.0), look=(1.4, 0.1, 0.0))  # the strip moves by parallax, the background not
    cam0, gb0 = _frame(scene, v0)
    cam1, gb1 = _frame(scene, v1)
    r = reproject(cam0, gb0, cam1, gb1)
    _, dirs = pixel_points(cam1, gb1.depth)
    basis = np.stack([cam0.forward, cam0.right, cam0.up], axis=1)
    a, b, c = np.linalg.solve(basis, dirs.T)  # d = a fwd + b right + c up: film (b / a, c / a)
    ex, ey = (b / a + 1) * W / 2, (1 - c / a) * H / 2
    bg1 = gb1.material_id.ravel() < 0
    np.testing.assert_allclose(r.position[bg1, 0], ex[bg1], atol=1e-4)
    np.testing.assert_allclose(r.position[bg1, 1], ey[bg1], atol=1e-4)
    kept_bg = bg1 & (r.status == KEPT)
    assert kept_bg.sum() > W * H / 4
    assert np.all(gb0.material_id.ravel()[r.source[kept_bg]] < 0)
    inside = (ex >= 0) & (ex < W) & (ey >= 0) & (ey < H)
    src = np.where(inside, np.floor(ey) * W + np.floor(ex), 0).astype(int)
    strip_then = inside & (gb0.material_id.ravel()[src] >= 0)
    assert (bg1 & strip_then).sum() > H  # background now, the strip then: another material
    assert np.all(r.status[bg1 & strip_then] == MATERIAL)
    assert np.all(r.status[bg1 & inside & ~strip_then] == KEPT)


# --- carrying films -----------------------------------------------------------------------
def _random_film(w, h, seed, *, weighted=True, replicated=None, names=("D", "ID"), samples=None):
    """A film filled by random samples flushed as tracer/film_kernels.py does (weights per sample);
    1-8 samples per pixel, or ``samples`` in every pixel."""
    rng = np.random.default_rng(seed)
    film = Film.empty(names, w, h, weighted=weighted, replicated=replicated)
    for s in range(len(names)):
        for p in range(w * h):
            n = int(rng.integers(1, 9)) if samples is None else samples
            wts = rng.choice([1.0, 0.5, 0.25], n) if weighted else np.ones(n)
            x = rng.gamma(2.0, 1.0, (n, 3)) * (1 + p % 7)
            wx = wts[:, None] * x
            film.sum[s, p] = wx.sum(0)
            film.sumsq[s, p] = (wx * wx).sum(0)
            film.count[s, p] = n
            if weighted:
                film.wsum[s, p] = wts.sum()
                film.w2sum[s, p] = (wts * wts).sum()
            if film.replicated and film.replica[p]:
                film.rsum[s, p] = wx[0::2].sum(0)
                film.rwsum[s, p] = wts[0::2].sum()
    return film


def _readings(film):
    return {n: (film.mean(n), film.mean_variance(n), film.samples(n)) for n in film.names}


def test_a_still_camera_carries_films_exactly(two_planes):
    cam, gb = _frame(two_planes, _view((0.1, 0.0, 4.0), look=(0.3, 0.2, 0.0)))
    r = reproject(cam, gb, cam, gb)
    mask = np.zeros(W * H, bool)
    mask[::5] = True
    film = _random_film(W, H, 4, replicated=mask)
    out, carried = carry_film(film, r, replicated=mask)
    assert carried.all()
    for name in ("sum", "sumsq", "count", "wsum", "w2sum", "rsum", "rwsum"):
        assert np.array_equal(getattr(out, name), getattr(film, name)), name
    plain = _random_film(W, H, 5, weighted=False)
    out, _ = carry_film(plain, r)
    for name, (m, v, n) in _readings(plain).items():
        m2, v2, n2 = _readings(out)[name]
        assert np.array_equal(m, m2) and np.array_equal(v, v2) and np.array_equal(n, n2)


def _shifted(far_plane, dx_pixels):
    eye0 = np.array([0.0, 0.0, 4.0])
    eye1 = eye0 + [dx_pixels * 4.0 * 2 * TAN / H, 0.0, 0.0]
    cam0, gb0 = _frame(far_plane, _view(eye0))
    cam1, gb1 = _frame(far_plane, _view(eye1))
    return reproject(cam0, gb0, cam1, gb1)


def test_the_carried_mean_is_the_source_pixels_mean(far_plane):
    r = _shifted(far_plane, 2.0)
    film = _random_film(W, H, 6)
    out, carried = carry_film(film, r)
    kept = r.status == KEPT
    assert kept.sum() == (W - 2) * H and np.array_equal(carried[0].ravel(), kept)
    for name, (m, v, n) in _readings(film).items():
        m2, v2, n2 = _readings(out)[name]
        src = r.source[kept]
        assert np.array_equal(m2.reshape(-1, 3)[kept], m.reshape(-1, 3)[src])
        assert np.array_equal(v2.reshape(-1, 3)[kept], v.reshape(-1, 3)[src])
        assert np.array_equal(n2.ravel()[kept], n.ravel()[src])
        assert np.all(m2.reshape(-1, 3)[~kept] == 0) and np.all(n2.ravel()[~kept] == 0)


def test_a_bilinear_carry_is_the_mixture_of_the_taps(far_plane):
    r = _shifted(far_plane, 2.3)
    kept = np.flatnonzero((r.status == KEPT) & (r.position[:, 0] > 1.0) & (r.position[:, 0] < W - 1.0))
    assert kept.size > W * H / 2
    assert np.all((r.taps[kept] >= 0).sum(1) == 2)  # two taps along x, the rows exact
    b = r.weights[kept]
    t = np.maximum(r.taps[kept], 0)
    for weighted in (True, False):
        film = _random_film(W, H, 7, weighted=weighted)
        out, _ = carry_film(film, r)
        s = film.slot("ID")
        q1, q2 = film.weights("ID")
        s1 = (b[..., None] * film.sum[s][t]).sum(1)
        s2 = (b[..., None] * film.sumsq[s][t]).sum(1)
        w1, w2 = (b * q1[t]).sum(1), (b * q2[t]).sum(1)
        m = s1 / w1[:, None]
        np.testing.assert_allclose(out.mean("ID").reshape(-1, 3)[kept], m, rtol=1e-13)
        den = (w1 * w1 - w2)[:, None]
        var = np.divide(s2 - w2[:, None] * m * m, den, out=np.zeros_like(m), where=den > 1e-12 * w1[:, None] ** 2)
        np.testing.assert_allclose(out.mean_variance("ID").reshape(-1, 3)[kept], np.maximum(var, 0), rtol=1e-10)
        assert np.array_equal(out.count[s][kept], np.ceil((b * film.count[s][t]).sum(1) - 1e-9).astype(np.int64))
        assert np.all(np.isfinite(out.sum)) and np.all(np.isfinite(out.sumsq))
    # Taps with different means (neighbouring pixels' values differ by up to 7 times here) and n
    # samples each: the carried variance is the taps' own, mixed, plus their means' spread
    # over n - 1 (conservative: never below the taps' variance).
    n = 6
    film = _random_film(W, H, 8, weighted=False, samples=n)
    out, _ = carry_film(film, r)
    m_taps = film.mean("ID").reshape(-1, 3)[t]
    v_taps = (b[..., None] * film.mean_variance("ID").reshape(-1, 3)[t]).sum(1)
    spread = (b[..., None] * m_taps ** 2).sum(1) - (b[..., None] * m_taps).sum(1) ** 2
    np.testing.assert_allclose(out.mean_variance("ID").reshape(-1, 3)[kept], v_taps + spread / (n - 1), rtol=1e-9)


def test_a_history_factor_halves_the_weight_and_doubles_the_variance(far_plane):
    r = _shifted(far_plane, 0.0)
    mask = np.zeros(W * H, bool)
    mask[1::3] = True
    film = _random_film(W, H, 8, replicated=mask)
    full, _ = carry_film(film, r, replicated=mask)
    history = np.ones((2, W * H))
    history[1] = 0.5  # ID only
    half, carried = carry_film(film, r, history, replicated=mask)
    assert np.array_equal(half.sum[0], full.sum[0]) and np.array_equal(half.wsum[0], full.wsum[0])
    s = half.slot("ID")
    usable = full.weights("ID")[0] ** 2 * 0.5 > 1.0 * full.weights("ID")[1] * (1 + 1e-6)
    assert np.array_equal(carried[s].ravel(), usable) and usable.mean() > 0.5
    np.testing.assert_array_equal(half.wsum[s][usable], 0.5 * full.wsum[s][usable])
    np.testing.assert_array_equal(half.w2sum[s][usable], 0.5 * full.w2sum[s][usable])
    np.testing.assert_array_equal(half.mean("ID").reshape(-1, 3)[usable], full.mean("ID").reshape(-1, 3)[usable])
    v_full = full.mean_variance("ID").reshape(-1, 3)
    v_half = half.mean_variance("ID").reshape(-1, 3)
    for rows in (usable & mask, usable & ~mask):  # replicated pixels and the others
        assert rows.sum() > 100
        np.testing.assert_allclose(v_half[rows], 2.0 * v_full[rows], rtol=1e-9)
    assert np.array_equal(half.count[s][usable], np.ceil(0.5 * full.count[s][usable]).astype(np.int64))
    # a history worth at most one sample after scaling is dropped, not read as noise-free
    assert np.all(half.count[s][~usable] == 0) and np.all(half.wsum[s][~usable] == 0)
    none, carried = carry_film(film, r, 0.0)
    assert not carried.any() and np.all(none.sum == 0) and np.all(none.wsum == 0)


def test_replicated_pixels_of_unreplicated_sources_keep_their_history_and_its_variance(far_plane):
    """A replicated new pixel whose source was not replicated keeps its history (it is not left
    to start afresh): its replicates are made up so that the replicated variance estimate reads
    the carried film's own variance of the mean, and its mean is the plain carry's."""
    from tracer.film import film_stats

    r = _shifted(far_plane, 0.3)
    film = _random_film(W, H, 9)  # not replicated
    mask = np.zeros(W * H, bool)
    mask[::4] = True
    out, carried = carry_film(film, r, replicated=mask)
    plain, plain_carried = carry_film(film, r)
    np.testing.assert_array_equal(carried, plain_carried)
    kept = plain_carried[0].reshape(-1) & mask
    assert kept.sum() > 10
    m_rep, v_rep = film_stats(out)
    m_plain, v_plain = film_stats(plain)
    np.testing.assert_allclose(m_rep, m_plain, rtol=1e-6, atol=1e-7)
    kept_hw = kept.reshape(H, W)
    np.testing.assert_allclose(v_rep[:, kept_hw], v_plain[:, kept_hw], rtol=1e-5, atol=1e-12)
    assert np.all(out.rwsum[:, kept] == pytest.approx(0.5 * out.wsum[:, kept]))


def test_a_carry_into_a_given_film_equals_a_fresh_one(far_plane):
    r = _shifted(far_plane, 1.7)
    mask = np.zeros(W * H, bool)
    mask[::3] = True
    film = _random_film(W, H, 12, replicated=mask)
    fresh, carried = carry_film(film, r, 0.6, replicated=mask)
    reused = _random_film(W, H, 13, replicated=mask)  # stale sums everywhere: all overwritten
    again, carried_again = carry_film(film, r, 0.6, out=reused)
    assert again is reused and np.array_equal(carried, carried_again)
    for name in ("sum", "sumsq", "count", "wsum", "w2sum", "rsum", "rwsum"):
        assert np.array_equal(getattr(again, name), getattr(fresh, name)), name
    with pytest.raises(ValueError, match="share memory"):
        carry_film(film, r, out=film)


def test_bad_arguments_are_refused(far_plane):
    cam, gb = _frame(far_plane, _view((0.0, 0.0, 4.0)))
    r = reproject(cam, gb, cam, gb)
    film = _random_film(W, H, 10)
    with pytest.raises(ValueError, match="history"):
        carry_film(film, r, 1.5)
    with pytest.raises(ValueError, match="history"):
        carry_film(film, r, np.full(W * H, np.nan))
    with pytest.raises(ValueError, match="film is"):
        carry_film(_random_film(8, 8, 1), r)
    with pytest.raises(ValueError, match="plane_tolerance"):
        reproject(cam, gb, cam, gb, plane_tolerance=-1.0)
    small = camera_basis(_view((0.0, 0.0, 4.0), w=8, h=8))
    with pytest.raises(ValueError, match="G-buffer"):
        reproject(small, gb, cam, gb)


def test_max_weight_bounds_a_carried_pixel_and_keeps_its_mean(far_plane):
    from tracer.film import film_stats

    r = _shifted(far_plane, 0.4)
    film = _random_film(W, H, 21)
    full, kept = carry_film(film, r)
    cap = 0.5 * float(np.median(full.wsum[:, kept[0].reshape(-1)]))
    bounded, kept_b = carry_film(film, r, max_weight=cap)
    heavy = full.wsum > cap * (1 + 1e-12)
    two = 2.0 * np.divide(full.w2sum, full.wsum, out=np.zeros_like(full.wsum), where=full.wsum > 0)
    assert heavy.any() and np.all(bounded.wsum <= np.maximum(cap, two) * (1 + 1e-12))
    np.testing.assert_allclose(bounded.wsum[~heavy & kept.reshape(full.wsum.shape)],
                               full.wsum[~heavy & kept.reshape(full.wsum.shape)])
    m_full, _ = film_stats(full)
    m_bound, _ = film_stats(bounded)
    both = kept_b.reshape(full.wsum.shape)
    np.testing.assert_allclose(m_bound.reshape(len(film.names), -1, 3)[both],
                               m_full.reshape(len(film.names), -1, 3)[both], rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="max_weight"):
        carry_film(film, r, max_weight=0.0)


def test_a_tiny_max_weight_shortens_every_history_but_drops_none(far_plane):
    # After a view that traced almost nothing the session's bound is tiny: each history must
    # stay, worth two samples (its effective count Q1^2/Q2), with its mean.
    from tracer.film import film_stats

    r = _shifted(far_plane, 0.4)
    film = _random_film(W, H, 22)
    full, kept = carry_film(film, r)
    bounded, kept_b = carry_film(film, r, max_weight=1e-6)
    np.testing.assert_array_equal(kept_b, kept)
    k = kept.reshape(full.wsum.shape)
    n_eff = bounded.wsum[k] ** 2 / bounded.w2sum[k]
    np.testing.assert_allclose(n_eff[full.wsum[k] ** 2 / full.w2sum[k] > 2.0], 2.0, rtol=1e-9)
    m_full, _ = film_stats(full)
    m_bound, _ = film_stats(bounded)
    np.testing.assert_allclose(m_bound.reshape(len(film.names), -1, 3)[k], m_full.reshape(len(film.names), -1, 3)[k],
                               rtol=1e-5, atol=1e-7)


def test_blending_the_traced_pixels_again_equals_a_whole_blend():
    # The session re-blends only the pixels traced since the last blend: with the untouched
    # pixels' blend kept, the result must be exactly the blend of the whole film.
    from tracer.reproject import blend_history

    rep = np.zeros(W * H, np.bool_)
    rep[::3] = True
    carried = _random_film(W, H, 1, replicated=rep)
    fresh = _random_film(W, H, 2, replicated=rep)
    fresh.sum[:, ::2] *= 0.0  # some pixels not traced yet
    for a in (fresh.sumsq, fresh.wsum, fresh.w2sum, fresh.rsum, fresh.rwsum):
        a[:, ::2] = 0.0
    fresh.count[:, ::2] = 0
    left = np.zeros(W * H, np.int64)
    shown, n_left = blend_history(carried, fresh, left=left)
    assert n_left == np.count_nonzero(left) > 0
    traced = np.random.default_rng(3).choice(W * H, W * H // 4, replace=False)
    more = _random_film(W, H, 4, replicated=rep)
    for name in ("sum", "sumsq", "count", "wsum", "w2sum", "rsum", "rwsum"):
        getattr(fresh, name)[:, traced] += getattr(more, name)[:, traced]
    _, n_part = blend_history(carried, fresh, out=shown, pixels=traced, left=left)
    whole, n_whole = blend_history(carried, fresh)
    for name in ("sum", "sumsq", "count", "wsum", "w2sum", "rsum", "rwsum"):
        np.testing.assert_array_equal(getattr(shown, name), getattr(whole, name), err_msg=name)
    assert n_part == n_whole
    with pytest.raises(ValueError):
        blend_history(carried, fresh, pixels=traced)  # a partial blend needs the film it updates
