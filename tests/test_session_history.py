"""A session that reprojects (``Settings.reproject``): a camera move carries the films' samples
into the new view (app.interactive.history), a still camera keeps them exactly, the pixels
left without history are traced first, view-dependent components keep less, and the carried
samples' share fades as fresh ones arrive."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.interactive import history
from app.interactive.session import Session, Settings
from tracer import load_scene

RES = (24, 24)


@pytest.fixture(scope="module")
def office():
    return load_scene("office", resolution=RES)


def moved(view, dx=0.04):
    eye = np.asarray(view.eye, np.float64)
    return dataclasses.replace(view, eye=eye + np.array([dx, 0.0, 0.0]),
                               look_at=np.asarray(view.look_at, np.float64) + np.array([dx, 0.0, 0.0]))


def test_a_still_camera_carries_every_sample_exactly(office):
    view = office.view("3")
    s = Session(office, view, Settings(fps=20.0, reproject=True), seed=3)
    before = s.step(0.3)
    s.set_view(dataclasses.replace(view))  # the same camera, as the viewer sends it again
    after = s.step(0.0)
    films = s.films
    assert s._controller.carried is not None and s._controller.carried.kept.all()
    mean, var, count = films.stats()
    for c in before.components:
        np.testing.assert_array_equal(mean[c], before.mean[c])
        np.testing.assert_allclose(films.samples[c], before.spp[c], rtol=1e-12, err_msg=c)
        np.testing.assert_array_equal(count[c], before.samples[c])
    assert after is not None


def test_without_reproject_a_move_restarts_the_films(office):
    s = Session(office, office.view("3"), Settings(fps=20.0), seed=3)
    s.step(0.2)
    s.set_view(moved(office.view("3")))
    s.step(0.0)
    assert s._controller.carried is None and all(v == 0.0 for v in s.films.samples.values())


def test_a_move_shows_its_carried_films_before_a_sample_is_traced(office):
    # A move that takes a whole frame's slot (step(0) after it) displays the new view from the
    # carried samples, not the old view's image; without reprojection the old image stays.
    view = office.view("3")
    for reproject in (True, False):
        s = Session(office, view, Settings(fps=20.0, reproject=reproject), seed=3)
        old = s.step(0.3)
        new_view = moved(view)
        s.set_view(new_view)
        snap = s.step(0.0)
        if not reproject:
            assert snap is old
            continue
        assert snap.view is new_view and snap.trace_seconds == 0.0
        mean, _, _ = s.films.stats()
        for c in snap.components:
            np.testing.assert_array_equal(snap.mean[c], mean[c])
        kept = s._controller.carried.kept.reshape(RES[1], RES[0])
        assert kept.mean() > 0.8 and float(sum(m.sum() for m in snap.mean.values())) > 0.0
        assert snap.spp == s.films.samples and min(snap.spp.values()) > 0.0


def test_a_move_keeps_most_pixels_and_traces_the_rest_first(office):
    view = office.view("3")
    s = Session(office, view, Settings(fps=20.0, reproject=True), seed=3)
    old = s.step(0.3)
    s.set_view(moved(view))
    s.step(0.0)
    carried = s._controller.carried
    kept = carried.kept
    assert 0.5 < kept.mean() < 1.0  # a small sideways step: most of the image is still seen
    films = s.films
    n_fresh = int((~kept).sum())
    assert not kept[films.order[:n_fresh]].any() and kept[films.order[n_fresh:]].all()
    for c in old.components:
        assert 0.0 < films.samples[c] <= old.spp[c] * 1.000001
    # the first frame after the move has an image already: it is allocated, not D alone
    snap = s.step(0.05)
    assert snap.spp["ID"] > 0.5 * old.spp["ID"]
    assert np.all(np.isfinite(snap.image("gold")))


def test_history_factors_follow_the_visible_lobes(office):
    from tracer.camera import camera_basis
    from tracer.gbuffer import render_gbuffer_with

    view = office.view("3")
    cam = camera_basis(view)
    gb = render_gbuffer_with(office, cam)
    names = ("D", "ID", "IG", "IS", "H")
    turn = math.radians(2.0)
    h = history.history_factors(names, gb, np.full(RES[0] * RES[1], turn))
    assert np.all(h[names.index("ID")] == 1.0)
    diffuse_only = ~(np.any(gb.rho_s.reshape(-1, 3) > 0, 1) | np.any(gb.rho_hg.reshape(-1, 3) > 0, 1)
                     | np.any(gb.rho_lg.reshape(-1, 3) > 0, 1))
    assert diffuse_only.any() and np.all(h[:, diffuse_only] == 1.0)
    mirror = np.any(gb.rho_s.reshape(-1, 3) > 0, 1)
    if mirror.any():
        np.testing.assert_allclose(h[names.index("IS"), mirror], math.exp(-(turn / history.ANGLE_MIRROR) ** 2))
    assert np.all(h[names.index("D")] <= h[names.index("IG")] + 1e-15)
    assert np.all(history.history_factors(names, gb, np.zeros(RES[0] * RES[1])) == 1.0)


def test_the_kernel_history_factors_equal_the_numpy_definition():
    # carry() uses the one-pass kernel; it must give history_factors(view_turn(...)) on a
    # scene with mirror, glossy and diffuse pixels, for a turn and a still camera.
    from tracer.camera import camera_basis
    from tracer.gbuffer import render_gbuffer_with

    scene = load_scene("cornell-glossy", resolution=RES)
    view = scene.view(None)
    names = ("D", "ID", "IG", "IS", "H")
    for dx in (0.0, 0.005 * scene.extent, 0.1 * scene.extent):
        cam0, cam1 = camera_basis(view), camera_basis(moved(view, dx=dx) if dx else view)
        gb = render_gbuffer_with(scene, cam1)
        want = history.history_factors(names, gb, history.view_turn(cam0, cam1, gb))
        got = history.turn_history_factors(names, cam0, cam1, gb)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        if dx == 0.0:
            assert np.all(got == 1.0)
        else:
            assert np.any(got < 0.999)


def test_the_view_turn_is_the_angle_between_the_eyes(office):
    from tracer.camera import camera_basis
    from tracer.gbuffer import render_gbuffer_with

    view = office.view("3")
    cam0, cam1 = camera_basis(view), camera_basis(moved(view, dx=0.1))
    gb = render_gbuffer_with(office, cam1)
    angle = history.view_turn(cam0, cam1, gb)
    from tracer.projection import pixel_points

    points, dirs = pixel_points(cam1, gb.depth)
    hit = np.isfinite(gb.depth.reshape(-1))
    old = points[hit] - cam0.eye
    expect = np.arccos(np.clip(np.sum(old / np.linalg.norm(old, axis=1)[:, None] * dirs[hit], 1), -1, 1))
    np.testing.assert_allclose(angle[hit], expect, atol=history.ANGLE_SNAP)
    assert angle.max() > 0.0 and np.all(angle[~hit] == 0.0)


def test_after_a_move_the_carried_share_fades_and_the_image_converges_to_the_still_one(office):
    """The bias of carrying goes away at a still camera: once a pixel's fresh samples weigh as
    much as the carried ones, it shows its fresh estimate alone, and the image agrees with a
    session that never moved (both noisy: region means within the standard errors both measure)."""
    view = office.view("3")
    s = Session(office, moved(view, dx=0.15), Settings(fps=10.0, reproject=True), seed=5)
    s.step(0.5)
    s.set_view(view)
    s.step(0.0)
    films = s.films
    assert films.history is not None and films.history.wsum.sum() > 0
    shown = films.displayed_film()
    np.testing.assert_array_equal(shown.sum, films.history.sum)  # right after the move: the history alone
    history = films.history
    snap = s.step(3.0)
    shown = films.displayed_film()
    still_carried = (history.wsum > films.full.wsum).mean()
    assert still_carried < 0.02, still_carried
    done = films.full.wsum >= history.wsum
    np.testing.assert_array_equal(shown.sum[done], films.full.sum[done])  # the fresh estimate alone
    if still_carried == 0.0:
        assert films.history is None and shown is films.full  # nothing carried is shown: dropped
    still = Session(office, view, Settings(fps=10.0), seed=11).step(3.0)
    a, b = snap.image("gold").astype(np.float64), still.image("gold").astype(np.float64)
    var = sum(snap.variance[c].astype(np.float64) for c in snap.components) + \
        sum(still.variance[c].astype(np.float64) for c in still.components)
    block = 6

    def regions(x):
        return x.reshape(RES[1] // block, block, RES[0] // block, block, 3).sum(axis=(1, 3))

    z = (regions(a) - regions(b)) / np.sqrt(np.maximum(regions(var), 1e-30))
    # 16 regions x 3 channels: |z| < 4.5 by noise alone with family-wise probability > 0.99
    assert np.abs(z).max() < 4.5, np.abs(z).max()


def turned(view, dx):
    return dataclasses.replace(view, look_at=np.asarray(view.look_at, np.float64) + np.array([dx, 0.0, 0.0]))


def test_the_irradiance_cache_fills_the_pixels_a_turn_left_without_history(office):
    from tracer.film import film_stats

    view = office.view("3")
    s = Session(office, view, Settings(fps=10.0, reproject=True, cache=True), seed=7)
    s.step(0.5)
    s.set_view(turned(view, 0.8))
    s.step(0.2)
    s.set_view(turned(view, 0.4))  # half way back: part of what comes into view was seen before
    snap = s.step(0.0) or s.snapshot()
    films = s.films
    filled = snap.history["cache_filled"]
    assert filled > 0.0 and snap.history["cache"]["cells"] > 0 and snap.history["cache"]["hits"] > 0
    i = films.history.names.index("ID")
    # the filled pixels' history reads rho_d x the cell's mean and its variance of the mean
    no_map = ~s._controller.carried.kept
    has = films.history.wsum[i] > 0
    assert 0 < (no_map & has).sum() <= round(filled * films.n_pix)  # also mapped pixels whose taps had no ID
    m, v = film_stats(films.history)
    assert np.all(np.isfinite(m)) and np.all(np.isfinite(v)) and np.all(v >= 0)
    assert np.all(m[i].reshape(-1, 3)[no_map & has] >= 0)
    # the pie's cache slice: the move's cache work against the frame's, shares summing to 1
    assert s._controller.carried.cache_seconds > 0.0
    first = s.frame()  # exactly one traced frame: the first snapshot traced after the move
    assert 0.0 < first.shares["cache"] < 1.0 and sum(first.shares.values()) == pytest.approx(1.0)
    later = s.step(0.2)
    assert "cache" not in later.shares


def test_a_scene_change_clears_the_cache(office):
    s = Session(office, office.view("3"), Settings(fps=10.0, reproject=True, cache=True), seed=7)
    s.step(0.3)
    s.set_view(turned(office.view("3"), 0.5))
    s.step(0.1)
    assert s._controller.cache is not None and s._controller.cache.cells > 0
    other = load_scene("cornell", resolution=RES)
    s.set_scene(other, other.view("main"))
    s.step(0.1)
    assert s._controller.cache is None


def test_fill_from_cache_writes_a_history_that_reads_the_cell(office):
    from tracer.film import Film, film_stats
    from tracer.irradiance_cache import visible_points

    from app.interactive.progressive import ViewFilms

    films = ViewFilms(office, office.view("3"), Session(office, office.view("3")).integrator, seed=1)
    cache = history.new_cache(office)
    points, normals, footprints, hit = visible_points(films.camera, films.gbuffer)
    rho = films.gbuffer.rho_d.reshape(-1, 3)
    ok = hit & np.all(rho > 1e-6, axis=1)
    e = np.full((int(ok.sum()), 3), 0.25)
    cache.insert(points[ok], normals[ok], footprints[ok], e, np.ones(int(ok.sum())), frame=1)
    carried = Film.empty(films.full.names, films.width, films.height, weighted=True, replicated=films.full.replica)
    n = history.fill_from_cache(cache, films, carried, max_weight=4.0, unit=1.0, frame=1)
    assert n > 0.5 * ok.sum()
    i = carried.names.index("ID")
    filled = carried.wsum[i] > 0
    m, v = film_stats(carried)
    np.testing.assert_allclose(m[i].reshape(-1, 3)[filled], 0.25 * rho[filled], rtol=1e-6)  # a constant E
    assert np.all(carried.wsum[i][filled] <= 4.0) and np.all(v[i].reshape(-1, 3)[filled] >= 0.0)
