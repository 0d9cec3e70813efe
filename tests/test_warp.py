"""Warps: round trips through their inverses, pdfs that integrate to 1, chi-square of the
samples against the pdfs, and the orthonormal frame."""
import math
import os
import sys

import numpy as np
import pytest
from numba import njit
from scipy import stats

sys.path.insert(0, os.path.dirname(__file__))
from chi2 import P_MIN, chi2_test, integrate_sphere  # noqa: E402

from tracer import frame, warp  # noqa: E402

N = 200_000


@njit(cache=True)
def run_warps(u, exponent, axis):
    """Rows: cosine hemisphere, uniform sphere, cosine-power lobe, disk (x, y, 0), triangle (b0, b1, 0);
    plus each inverse of the forward image."""
    count = u.shape[0]
    out = np.zeros((5, count, 3))
    back = np.zeros((5, count, 2))
    for k in range(count):
        u1 = u[k, 0]
        u2 = u[k, 1]
        w = warp.square_to_cosine_hemisphere(u1, u2)
        out[0, k] = w
        back[0, k] = warp.cosine_hemisphere_inverse(w)
        w = warp.square_to_uniform_sphere(u1, u2)
        out[1, k] = w
        back[1, k] = warp.uniform_sphere_inverse(w)
        w = warp.square_to_cosine_power_lobe(u1, u2, exponent, axis)
        out[2, k] = w
        back[2, k] = warp.cosine_power_lobe_inverse(w, exponent, axis)
        x, y = warp.square_to_concentric_disk(u1, u2)
        out[3, k, 0] = x
        out[3, k, 1] = y
        back[3, k] = warp.concentric_disk_inverse(x, y)
        b0, b1 = warp.square_to_uniform_triangle(u1, u2)
        out[4, k, 0] = b0
        out[4, k, 1] = b1
        back[4, k] = warp.uniform_triangle_inverse(b0, b1)
    return out, back


@njit(cache=True)
def pdfs(dirs, which, exponent, axis):
    out = np.zeros(dirs.shape[0])
    for k in range(dirs.shape[0]):
        w = (dirs[k, 0], dirs[k, 1], dirs[k, 2])
        if which == 0:
            out[k] = warp.cosine_hemisphere_pdf(w)
        elif which == 1:
            out[k] = warp.uniform_sphere_pdf()
        else:
            out[k] = warp.cosine_power_lobe_pdf(w, exponent, axis)
    return out


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return tuple(v / np.linalg.norm(v))


@pytest.mark.parametrize("exponent, axis", ((1.0, (0.0, 0.0, 1.0)), (50.0, (0.3, -0.5, 0.8)), (1e5, (0.0, 0.0, -1.0))))
def test_round_trips(exponent, axis):
    axis = unit(axis)
    u = np.random.default_rng(1).random((N, 2))
    out, back = run_warps(u, exponent, axis)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(back))
    np.testing.assert_allclose(np.linalg.norm(out[:3], axis=2), 1.0, atol=1e-12)
    for which in (0, 1, 3, 4):
        np.testing.assert_allclose(back[which], u, atol=1e-9, err_msg=str(which))
    # The cosine-power lobe squeezes u1 near 1 into cos = 1 exactly; elsewhere it inverts.
    lobe_ok = u[:, 0] < 1.0 - 1e-6
    np.testing.assert_allclose(back[2][lobe_ok, 0], u[lobe_ok, 0], atol=1e-6)
    np.testing.assert_allclose(back[2][lobe_ok, 1], u[lobe_ok, 1], atol=1e-6)
    assert np.all(out[0, :, 2] >= 0.0)


@pytest.mark.parametrize(
    "which, exponent, axis, scale",
    (
        (0, 0.0, (0.0, 0.0, 1.0), None),
        (1, 0.0, (0.0, 0.0, 1.0), None),
        (2, 1.0, (0.0, 0.0, 1.0), None),
        (2, 30.0, (0.6, 0.0, 0.8), 0.3),
        (2, 1e5, (0.0, 0.6, -0.8), 2.0 / math.sqrt(1e5)),
    ),
)
def test_direction_warps_chi2_and_normalisation(which, exponent, axis, scale):
    axis = unit(axis)
    u = np.random.default_rng(2 + which).random((N, 2))
    out, _ = run_warps(u, exponent, axis)
    dirs = np.ascontiguousarray(out[which])

    def density(d):
        return pdfs(d, which, exponent, axis)

    result = chi2_test(dirs, np.zeros(N, bool), density, axis=axis, theta_scale=scale)
    assert result.p_value > P_MIN, str(result)
    assert abs(integrate_sphere(density, axis, scale) - 1.0) < 1e-6


def test_disk_and_triangle_are_area_uniform():
    u = np.random.default_rng(3).random((N, 2))
    out, _ = run_warps(u, 1.0, (0.0, 0.0, 1.0))
    x, y = out[3, :, 0], out[3, :, 1]
    assert np.all(x * x + y * y <= 1.0 + 1e-12)
    assert warp.concentric_disk_pdf(0.3, 0.4) == 1.0 / math.pi and warp.concentric_disk_pdf(0.9, 0.9) == 0.0
    # Uniform on the disk: r^2 and phi / (2 pi) independent U(0, 1); 2-D histogram chi-square.
    r2 = x * x + y * y
    phi = np.mod(np.arctan2(y, x), 2 * np.pi) / (2 * np.pi)
    counts, _, _ = np.histogram2d(r2, phi, bins=20, range=((0, 1), (0, 1)))
    assert stats.chisquare(counts.ravel()).pvalue > P_MIN
    # Uniform on the triangle: in the unit square's lower half (b0, b1) ~ 2 on b0 + b1 <= 1;
    # folding the square's cells along the diagonal gives equal expected counts.
    b0, b1 = out[4, :, 0], out[4, :, 1]
    assert np.all((b0 >= 0) & (b1 >= 0) & (b0 + b1 <= 1.0 + 1e-12))
    k = 20
    i = np.minimum((b0 * k).astype(int), k - 1)
    j = np.minimum((b1 * k).astype(int), k - 1)
    upper = (b0 * k - i) + (b1 * k - j) > 1.0  # which half of a diagonal cell
    diag = i + j == k - 1
    cells = np.where(diag, -1, i * k + j)
    counts = np.bincount(cells[~diag], minlength=k * k)[[a * k + b for a in range(k) for b in range(k) if a + b < k - 1]]
    diag_counts = np.bincount(i[diag & ~upper], minlength=k)
    assert not np.any(diag & upper)  # the lower-left half of a diagonal cell holds the triangle
    # full cells have area 1/k^2, diagonal half-cells 1/(2 k^2) of the triangle's 1/2
    observed = np.concatenate([counts, diag_counts])
    expected = np.concatenate([np.full(len(counts), 2.0 / k**2), np.full(k, 1.0 / k**2)]) * N
    assert abs(expected.sum() - N) < 1e-6 * N
    assert stats.chisquare(observed, expected).pvalue > P_MIN


@njit(cache=True)
def frame_checks(normals, vectors):
    """Max errors of orthonormality, handedness and the to_local/to_world round trip."""
    worst = 0.0
    for k in range(normals.shape[0]):
        n = (normals[k, 0], normals[k, 1], normals[k, 2])
        t, b = frame.make_frame(n)
        v = (vectors[k, 0], vectors[k, 1], vectors[k, 2])
        local = frame.to_local(t, b, n, v)
        back = frame.to_world(t, b, n, local)
        c = frame.cross(t, b)
        errors = (
            abs(frame.dot(t, t) - 1.0), abs(frame.dot(b, b) - 1.0), abs(frame.dot(t, b)),
            abs(frame.dot(t, n)), abs(frame.dot(b, n)),
            abs(c[0] - n[0]), abs(c[1] - n[1]), abs(c[2] - n[2]),
            abs(back[0] - v[0]), abs(back[1] - v[1]), abs(back[2] - v[2]),
            abs(local[2] - frame.dot(v, n)),
        )
        for e in errors:
            worst = max(worst, e)
    return worst


def test_frame_is_orthonormal_everywhere():
    rng = np.random.default_rng(4)
    n = rng.normal(size=(50000, 3))
    special = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [1e-9, 0, -1], [0, -1e-12, -1], [-0.0, -0.0, -1.0]])
    n = np.concatenate([n, special, np.array([[1e-8, 1e-8, -1.0]])])
    n /= np.linalg.norm(n, axis=1)[:, None]
    v = rng.normal(size=n.shape)
    assert frame_checks(n, v) < 1e-12
    assert frame.normalize((0.0, 0.0, 0.0)) == (0.0, 0.0, 1.0)
    assert frame.length((1e-300, 1e-300, 0.0)) == pytest.approx(math.sqrt(2) * 1e-300, rel=1e-15)


@njit(cache=True)
def _sincos_many(a):
    out = np.empty((a.shape[0], 2))
    for k in range(a.shape[0]):
        out[k, 0], out[k, 1] = warp.sincos_quarter(a[k])
    return out


def test_sincos_quarter_agrees_with_libm_to_an_ulp_or_two():
    """The concentric map's polynomial sine and cosine on |a| <= pi/4 (both ends included):
    within 2 ulp of libm's (each is within an ulp of the true value), and odd / even."""
    a = np.concatenate([np.random.default_rng(11).uniform(-math.pi / 4, math.pi / 4, 100_000),
                        [0.0, -0.0, 1e-300, 1e-8, math.pi / 4, -math.pi / 4, np.nextafter(math.pi / 4, 0.0)]])
    sc = _sincos_many(a)
    s_ref, c_ref = np.sin(a), np.cos(a)
    assert np.all(np.abs(sc[:, 0] - s_ref) <= 2 * np.spacing(np.abs(s_ref)))
    assert np.all(np.abs(sc[:, 1] - c_ref) <= 2 * np.spacing(c_ref))
    neg = _sincos_many(-a)
    assert np.array_equal(neg[:, 0], -sc[:, 0]) and np.array_equal(neg[:, 1], sc[:, 1])
