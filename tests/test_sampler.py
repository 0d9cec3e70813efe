"""The stratified sampler (``tracer.rng.sample_1d`` / ``sample_2d``): Owen-scrambled Sobol.

Stratification is exact (every elementary interval of a power-of-two prefix holds one point),
so those checks are exact; uniformity and the independence of dimension pairs are random
properties of the scrambles, checked with chi-square tests over many pixels at fixed seeds.
"""
import numpy as np
import pytest
from numba import njit
from scipy import stats

from tracer.rng import draw_1d, draw_2d, path_key, path_keys, sample_1d, sample_2d, sample_index, uniform


@njit(cache=True)
def _points_2d(seed, stream, pixel, first, n, dim):
    out = np.empty((n, 2))
    for s in range(n):
        out[s, 0], out[s, 1] = sample_2d(path_key(seed, stream, pixel, first + s), dim)
    return out


@njit(cache=True)
def _points_1d(seed, stream, pixel, first, n, dim):
    out = np.empty(n)
    for s in range(n):
        out[s] = sample_1d(path_key(seed, stream, pixel, first + s), dim)
    return out


@njit(cache=True)
def _across_pixels(seed, n_pix, sample, dim_a, dim_b):
    """(n_pix, 4): sample ``sample`` of each pixel, pairs dim_a and dim_b."""
    out = np.empty((n_pix, 4))
    for p in range(n_pix):
        k = path_key(seed, 0, p, sample)
        out[p, 0], out[p, 1] = sample_2d(k, dim_a)
        out[p, 2], out[p, 3] = sample_2d(k, dim_b)
    return out


@njit(cache=True)
def _keys(seed, stream, pixel, sample):
    out = np.empty(pixel.size, np.uint64)
    for i in range(pixel.size):
        out[i] = path_key(seed, stream, pixel[i], sample[i])
    return out


@njit(cache=True)
def _draws(key, dim, lds):
    a, b = draw_2d(key, dim, lds)
    return draw_1d(key, dim, lds), a, b, uniform(key, dim), uniform(key, dim + 1), sample_1d(key, dim)


def _one_per_elementary_interval(p: np.ndarray) -> bool:
    m = int(np.log2(len(p)))
    for a in range(m + 1):
        cx = np.floor(p[:, 0] * 2 ** a).astype(np.int64)
        cy = np.floor(p[:, 1] * 2 ** (m - a)).astype(np.int64)
        if not np.all(np.bincount(cx * 2 ** (m - a) + cy, minlength=len(p)) == 1):
            return False
    return True


@pytest.mark.parametrize("m", [1, 4, 6, 8, 10])
@pytest.mark.parametrize("pixel,dim", [(0, 0), (17, 4), (40_000, 10)])
def test_prefixes_are_stratified_in_every_elementary_interval(m, pixel, dim):
    p = _points_2d(3, 1, pixel, 0, 2 ** m, dim)
    assert np.all((p > 0.0) & (p < 1.0))
    assert _one_per_elementary_interval(p)


@pytest.mark.parametrize("first", [64, 1024, (1 << 24) - 256, 1 << 24])
def test_aligned_blocks_later_in_the_sequence_are_stratified(first):
    """Progressive rendering: samples first .. first + 2^k - 1 (first a multiple of 2^k),
    also across the 2^24 boundary where the scrambles are renewed."""
    assert _one_per_elementary_interval(_points_2d(9, 2, 5, first, 64, 2))


def test_1d_prefixes_are_stratified():
    for m in (3, 7, 10):
        x = _points_1d(1, 3, 123, 0, 2 ** m, 8)
        assert np.all(np.bincount(np.floor(x * 2 ** m).astype(np.int64), minlength=2 ** m) == 1)


def test_a_non_power_of_two_prefix_is_no_worse_than_its_strata_allow():
    """100 samples: the first 64 are stratified, and no cell of a 10 x 10 grid gets more than
    3 of the 100 (later points fill in rather than pile up; 100 independent points put 4 or
    more in some cell in most draws: about 1.9 such cells expected)."""
    p = _points_2d(0, 0, 77, 0, 100, 4)
    assert _one_per_elementary_interval(p[:64])
    cells = np.bincount((np.floor(p[:, 0] * 10) * 10 + np.floor(p[:, 1] * 10)).astype(np.int64), minlength=100)
    assert cells.max() <= 3


def _chi2_uniform_2d(u, v, bins):
    h, _, _ = np.histogram2d(u, v, bins=bins, range=[[0, 1], [0, 1]])
    return stats.chisquare(h.ravel()).pvalue


@pytest.mark.parametrize("sample", [0, 1, 5, 1000])
def test_each_point_is_uniform_over_pixels(sample):
    """The scrambles make any one sample of a pixel uniform on the square (unbiased estimates
    from any subset of a pixel's samples)."""
    q = _across_pixels(11, 40_000, sample, 4, 6)
    assert _chi2_uniform_2d(q[:, 0], q[:, 1], 16) > 1e-3
    assert _chi2_uniform_2d(q[:, 2], q[:, 3], 16) > 1e-3


def test_dimension_pairs_are_independent():
    """Padding: each pair has its own shuffle of the sample order, so pairs are independent
    (here the x of one pair against the x and y of another, at one sample and pooled over a
    pixel's first 16 samples)."""
    q = _across_pixels(5, 40_000, 3, 2, 10)
    assert _chi2_uniform_2d(q[:, 0], q[:, 2], 16) > 1e-3
    assert _chi2_uniform_2d(q[:, 1], q[:, 3], 16) > 1e-3
    a = np.concatenate([_points_2d(2, 0, px, 0, 16, 2) for px in range(2500)])
    b = np.concatenate([_points_2d(2, 0, px, 0, 16, 4) for px in range(2500)])
    assert _chi2_uniform_2d(a[:, 0], b[:, 0], 16) > 1e-3
    assert _chi2_uniform_2d(a[:, 1], b[:, 1], 16) > 1e-3


def test_streams_and_seeds_get_unrelated_sequences():
    a = _points_2d(0, 1, 9, 0, 256, 4)
    b = _points_2d(0, 2, 9, 0, 256, 4)
    c = _points_2d(1, 1, 9, 0, 256, 4)
    assert _one_per_elementary_interval(b) and _one_per_elementary_interval(c)
    assert abs(np.corrcoef(a[:, 0], b[:, 0])[0, 1]) < 0.25 and abs(np.corrcoef(a[:, 0], c[:, 0])[0, 1]) < 0.25


def test_numpy_keys_equal_the_kernel_keys_and_hold_the_sample_index():
    pixel = np.array([0, 1, 5, 65535, 10 ** 7, 3])
    sample = np.array([0, 7, (1 << 24) - 1, 1 << 24, (1 << 24) + 5, 10 ** 9])
    k = _keys(4, 2, pixel, sample)
    np.testing.assert_array_equal(k, path_keys(4, 2, pixel, sample))
    np.testing.assert_array_equal(sample_index(k), sample.astype(np.uint64) & np.uint64(0xFFFFFF))
    assert len(set(k.tolist())) == len(k)
    # Block 0 and block 1 of one pixel: same index mod 2^24, different scrambles.
    assert path_key(4, 2, 5, 3) != path_key(4, 2, 5, 3 + (1 << 24))


def test_draws_switch_between_the_samplers():
    key = path_key(1, 2, 3, 4)
    d1, a, b, u0, u1, s1 = _draws(key, 6, False)
    assert (d1, a, b) == (u0, u0, u1)
    d1, a, b, u0, u1, s1 = _draws(key, 6, True)
    assert d1 == s1 and (a, b) != (u0, u1)


@pytest.mark.parametrize("mode", ["shared", "separate", "shared-primary"])
def test_a_render_continued_with_first_sample_is_one_render_of_the_total(mode):
    """``render(first_sample=...)`` continues each pixel's sample sequence: 3 + 5 spp with one
    seed are the 8 spp render (the same paths, summed in another order)."""
    from tracer.render import render
    from tracer.scene_file import load_scene

    scene = load_scene("cornell-glossy")
    kw = dict(resolution=(16, 12), seed=4, estimators=mode)
    a = render(scene, spp=3, **kw)
    b = render(scene, spp=5, first_sample=3, **kw)
    c = render(scene, spp=8, **kw)
    for name in ("D", "ID", "IG", "IS", "H", "gold"):
        np.testing.assert_allclose((3 * a.image(name) + 5 * b.image(name)) / 8, c.image(name), rtol=1e-9,
                                   atol=1e-12, err_msg=f"{mode} {name}")
    assert not np.allclose(a.image("gold"), b.image("gold"))
