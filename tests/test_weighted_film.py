"""Weighted films (tracer.film): the weighted mean is unbiased for weights fixed before the
samples, and (S2 - Q2 m^2) / (Q1^2 - Q2) estimates the variance of that mean without bias."""
import numpy as np

from tracer.film import Film, film_stats
from tracer.film_kernels import flush_film
from tracer.path_classes import N_CLASSES


def simulate(rng, weights, n_pixels=4000):
    """Each 'frame' draws samples X = Y B / q (Bernoulli survival q, the session's roulette)
    with weight q; returns the film."""
    film = Film.empty(("D",), n_pixels, 1, weighted=True)
    slots = np.array([0] + [-1] * (N_CLASSES - 1), np.int32)
    for q in weights:
        y = rng.gamma(2.0, 1.0, size=n_pixels)  # a skewed per-sample value, mean 2
        keep = rng.random(n_pixels) < q
        acc = np.zeros((n_pixels, N_CLASSES, 3))
        acc[:, 0, :] = (np.where(keep, y / q, 0.0))[:, None]
        cw = np.ones(N_CLASSES)
        cw[0] = q
        flush_film(film, np.arange(n_pixels), acc, slots, cw)
    return film


def test_weighted_mean_is_unbiased_and_its_variance_estimate_is_right():
    rng = np.random.default_rng(5)
    weights = [1.0, 0.1, 0.5, 0.05, 1.0, 0.3, 0.8, 0.2]
    film = simulate(rng, weights)
    m = film.mean("D")[0, :, 0]  # 4000 independent pixels, each a weighted mean of 8 samples
    v = film.mean_variance("D")[0, :, 0]
    # unbiased: the pixel means average to the true mean 2 within their standard error
    se = m.std(ddof=1) / np.sqrt(m.size)
    assert abs(m.mean() - 2.0) < 4 * se
    # the variance estimate averages to the true variance of a pixel's mean (its spread)
    true_var = m.var(ddof=1)
    # standard error of the mean of v, from v's own spread
    se_v = v.std(ddof=1) / np.sqrt(v.size)
    assert abs(v.mean() - true_var) < 4 * se_v + 4 * true_var * np.sqrt(2 / (m.size - 1)), (v.mean(), true_var)


def test_weighting_beats_equal_averaging_of_unequal_samples():
    """Samples with survival 0.05 carry 1/0.05 = 20x values; averaging them with equal weight
    is far noisier than weighting each by its survival probability."""
    rng = np.random.default_rng(6)
    qs = np.array([1.0, 1.0, 1.0, 0.05])
    n = 20000
    y = rng.gamma(2.0, 1.0, size=(qs.size, n))
    x = np.where(rng.random((qs.size, n)) < qs[:, None], y / qs[:, None], 0.0)
    equal = x.mean(axis=0)
    weighted = (qs[:, None] * x).sum(axis=0) / qs.sum()
    assert abs(equal.mean() - 2.0) < 4 * equal.std() / np.sqrt(n)  # both unbiased
    assert abs(weighted.mean() - 2.0) < 4 * weighted.std() / np.sqrt(n)
    assert weighted.var() < 0.2 * equal.var()


def test_unweighted_formulas_are_the_usual_ones_and_film_stats_agrees():
    rng = np.random.default_rng(7)
    film = Film.empty(("D", "ID"), 5, 3)
    film.sum[:] = rng.random(film.sum.shape) * 4
    film.count[:] = rng.integers(0, 6, film.count.shape)
    film.sumsq[:] = film.sum ** 2 / np.maximum(film.count[..., None], 1) + rng.random(film.sum.shape)
    n = film.count[0][:, None].astype(float)
    mean = np.divide(film.sum[0], n, out=np.zeros_like(film.sum[0]), where=n > 0)
    s2 = np.divide(film.sumsq[0] - n * mean ** 2, n - 1, out=np.zeros_like(mean), where=n > 1)
    expect = np.divide(np.maximum(s2, 0), n, out=np.zeros_like(mean), where=n > 1)
    np.testing.assert_allclose(film.mean_variance("D").reshape(-1, 3), expect, rtol=1e-12, atol=1e-15)
    m32, v32 = film_stats(film)
    np.testing.assert_allclose(m32[0].reshape(-1, 3), mean, rtol=1e-6)
    np.testing.assert_allclose(v32[0].reshape(-1, 3), expect, rtol=1e-5, atol=1e-7)
    wfilm = simulate(np.random.default_rng(8), [1.0, 0.3, 0.7])
    m32, v32 = film_stats(wfilm)
    np.testing.assert_allclose(m32[0], wfilm.mean("D"), rtol=1e-6)
    np.testing.assert_allclose(v32[0], wfilm.mean_variance("D"), rtol=1e-4, atol=1e-7)
