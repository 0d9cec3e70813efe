"""Replicated films (tracer.film, tracer.rng.replicate_samples): the variance of a stratified
pixel's mean, estimated from two independently scrambled replicates of its samples.

The statistical tests compare, over independent renders (seeds), the empirical variance of
the pixel means (summed over pixels) with the mean of the per-render estimates; the
tolerance is 4 bootstrap standard errors of that ratio over the renders.
"""
import numpy as np
import pytest

from app.measure.mitsuba_scene import load_compare_scene
from tracer.camera import camera_basis
from tracer.estimators import make_estimator, scene_components
from tracer.film import Film, film_moments_at, film_stats
from tracer.integrator import Integrator
from tracer.path_classes import N_CLASSES
from tracer.render import _as_view
from tracer.rng import path_keys, replicate_samples, sample_index

RES = 32
SPP = 16
RUNS = 64


def test_replicate_samples_is_a_bijection_with_alternating_replicates():
    s = np.arange(0, 1 << 12, dtype=np.int64)
    s = np.concatenate([s, (1 << 25) - 4 + np.arange(8), (1 << 40) + np.arange(4)])
    key_sample, r = replicate_samples(s)
    np.testing.assert_array_equal(r, s & 1)
    assert np.unique(key_sample).size == s.size  # distinct keys for distinct samples
    back = ((((key_sample >> 25) << 24) | (key_sample & 0xFFFFFF)) << 1) | ((key_sample >> 24) & 1)
    np.testing.assert_array_equal(back, s)
    # Each replicate is the plain sequence 0, 1, 2, ... of its own scramble.
    keys = path_keys(3, 1, np.zeros(s.size, np.int64), key_sample)
    np.testing.assert_array_equal(sample_index(keys[:4096]), (s[:4096] >> 1) & 0xFFFFFF)
    hashed = keys[:4096] >> np.uint64(24)
    assert np.unique(hashed[r[:4096] == 0]).size == 1 and np.unique(hashed[r[:4096] == 1]).size == 1
    assert hashed[0] != hashed[1]  # two scrambles, not two blocks of one


def _film_by_hand(weighted: bool):
    """A 3-pixel film: pixel 0 replicated with both replicates, pixel 1 replicated with one
    replicate only, pixel 2 not replicated; values chosen by hand."""
    film = Film.empty(("D",), 3, 1, weighted=weighted, replicated=np.array([0, 1]))
    rng = np.random.default_rng(5)
    samples = {0: (rng.random((4, 3)), [0, 1, 0, 1]), 1: (rng.random((3, 3)), [0, 0, 0]),
               2: (rng.random((5, 3)), [0, 1, 0, 1, 0])}
    w_of = np.array([0.5, 2.0, 1.0, 0.25, 1.5]) if weighted else np.ones(5)
    expect = np.zeros((3, 3))
    for p, (x, reps) in samples.items():
        w = w_of[: len(x)]
        film.sum[0, p] = (w[:, None] * x).sum(0)
        film.sumsq[0, p] = ((w[:, None] * x) ** 2).sum(0)
        film.count[0, p] = len(x)
        if weighted:
            film.wsum[0, p] = w.sum()
            film.w2sum[0, p] = (w * w).sum()
        r0 = np.array(reps) == 0
        if film.replica[p]:
            film.rsum[0, p] = (w[r0, None] * x[r0]).sum(0)
            film.rwsum[0, p] = w[r0].sum()
        q1, q2 = w.sum(), (w * w).sum()
        m = (w[:, None] * x).sum(0) / q1
        if p == 0:
            m0 = (w[r0, None] * x[r0]).sum(0) / w[r0].sum()
            m1 = (w[~r0, None] * x[~r0]).sum(0) / w[~r0].sum()
            expect[p] = (m0 - m1) ** 2 * w[r0].sum() * w[~r0].sum() / q1 ** 2
        elif p == 1:
            expect[p] = 0.0  # one replicate only: unknown
        else:
            expect[p] = (((w[:, None] * x) ** 2).sum(0) - q2 * m * m) / (q1 * q1 - q2)
    return film, expect


@pytest.mark.parametrize("weighted", [False, True])
def test_replicate_variance_formula_and_kernels_agree(weighted):
    film, expect = _film_by_hand(weighted)
    np.testing.assert_allclose(film.mean_variance("D").reshape(3, 3), expect, rtol=1e-12, atol=1e-15)
    _, v32 = film_stats(film)
    np.testing.assert_allclose(v32[0].reshape(3, 3), expect, rtol=1e-5, atol=1e-9)
    _, v64, _ = film_moments_at(film, np.array([2, 0, 1]))
    np.testing.assert_allclose(v64[0], expect[[2, 0, 1]], rtol=1e-12, atol=1e-15)
    film.reset()
    assert not film.rsum.any() and not film.rwsum.any()


def test_bad_replicated_pixels_are_rejected():
    with pytest.raises(ValueError, match="replicated pixel indices"):
        Film.empty(("D",), 4, 4, replicated=np.array([16]))
    with pytest.raises(ValueError, match="mask has shape"):
        Film.empty(("D",), 4, 4, replicated=np.zeros(15, bool))


@pytest.fixture(scope="module")
def box():
    scene = load_compare_scene("cornell-glossy")
    view = _as_view(scene, None, (RES, RES))
    comps = scene_components(scene.lobes_present(), "pure")
    return scene, camera_basis(view), comps


def _runs(box, *, sampler, replicated, weighted=False, keep=None):
    """RUNS renders of the box (full tracer, SPP samples per pixel, seeds 100...): per run the
    (comps, H, W, 3) means and variance estimates."""
    scene, cam, comps = box
    integ = Integrator(scene, max_bounces=4, sampler=sampler)
    est = make_estimator("full", comps)
    n = RES * RES
    pix = np.repeat(np.arange(n), SPP)
    smp = np.tile(np.arange(SPP), n)
    means, ests = [], []
    for k in range(RUNS):
        film = Film.empty(comps, RES, RES, weighted=weighted, replicated=np.arange(n) if replicated else None)
        if keep is None:
            integ.trace(est, cam, pix, smp, film, seed=100 + k)
        else:
            # A session's frames: two halves of the samples with different class survival,
            # each weighted by its probability (tracer.film's inverse-variance combination).
            for half, q in ((slice(0, n * SPP // 2), keep), (slice(n * SPP // 2, None), np.sqrt(keep))):
                integ.trace(est, cam, pix[half], smp[half], film, seed=100 + k, class_keep=q, class_weight=q)
        means.append(np.stack([film.mean(c) for c in comps]))
        ests.append(np.stack([film.mean_variance(c) for c in comps]))
    return comps, np.array(means), np.array(ests)


def _ratio(means, ests, ci):
    """Mean estimated variance over the empirical variance (summed over pixels) of component
    ci, and its bootstrap standard error over the runs."""
    ratio = ests[:, ci].mean(0).sum() / means[:, ci].var(0, ddof=1).sum()
    rng = np.random.default_rng(0)
    boot = []
    for _ in range(200):
        idx = rng.integers(0, RUNS, RUNS)
        boot.append(ests[idx, ci].mean(0).sum() / means[idx, ci].var(0, ddof=1).sum())
    return ratio, float(np.std(boot))


def test_replicated_sobol_variance_estimate_is_unbiased_where_the_sample_variance_is_not(box):
    comps, means, ests = _runs(box, sampler="sobol", replicated=True)
    for ci, c in enumerate(comps):
        r, se = _ratio(means, ests, ci)
        assert abs(r - 1.0) < 4 * se, (c, r, se)
    # The same renders without replicates: the sample variance overstates D's noise (measured
    # 4.2 +- 0.2 at 16 spp), so the test above is one that the old estimate fails.
    comps, plain_means, plain_ests = _runs(box, sampler="sobol", replicated=False)
    r, se = _ratio(plain_means, plain_ests, comps.index("D"))
    assert r - 1.0 > 4 * se, (r, se)
    # Replicating changes the noise, not the expectation: the means agree within their errors.
    for ci, c in enumerate(comps):
        a, b = means[:, ci].mean(0).sum(), plain_means[:, ci].mean(0).sum()
        se = np.sqrt(means[:, ci].sum(axis=(1, 2, 3)).var(ddof=1) / RUNS
                     + plain_means[:, ci].sum(axis=(1, 2, 3)).var(ddof=1) / RUNS)
        assert abs(a - b) < 4 * se, (c, a, b, se)


def test_replicated_weighted_film_with_class_survival(box):
    keep = np.array([1.0, 0.5, 0.6, 0.4, 0.7])
    assert keep.shape == (N_CLASSES,)
    comps, means, ests = _runs(box, sampler="sobol", replicated=True, weighted=True, keep=keep)
    for ci, c in enumerate(comps):
        r, se = _ratio(means, ests, ci)
        assert abs(r - 1.0) < 4 * se, (c, r, se)


def test_shared_primary_refuses_a_replicated_film(box):
    scene, cam, comps = box
    integ = Integrator(scene, max_bounces=4)
    est = make_estimator("D", comps)
    film = Film.empty(est.records, RES, RES, replicated=np.arange(4))
    with pytest.raises(ValueError, match="unreplicated"):
        integ.trace_shared_primary([est], cam, np.zeros(1, np.int64), np.zeros(1, np.int64), [film])


@pytest.mark.parametrize("estimators", ["separate", "shared"])
def test_render_replicates_every_pixel_probed_ones_included(estimators):
    from tracer import load_scene
    from tracer.render import render

    scene = load_scene("cornell-glossy")
    r = render(scene, spp=5, resolution=(16, 12), seed=2, estimators=estimators, replicated=True)
    for name, film in r.films.items():
        assert film.replicated and film.replica.all(), name
        # Every nominal sample, traced, probed or counted as an untraced zero, falls in the
        # replicate of its parity: 3 of samples 0-4 in replicate 0 (slot 0's weights are 1).
        np.testing.assert_array_equal(film.rwsum[0], (film.count[0] + 1) // 2)
        assert np.all(film.count[0] == 5), name
    assert np.all(np.isfinite(r.mean_variance("gold")))
    with pytest.raises(ValueError, match="shared-primary"):
        render(scene, spp=1, resolution=(4, 4), estimators="shared-primary", replicated=True)
