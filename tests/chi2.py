"""Chi-square goodness-of-fit test of a direction sampler against its pdf (Mitsuba 3 style).

Directions are binned in polar coordinates (theta, phi) about an ``axis``.
For wide lobes theta bins are equal in cos(theta) (equal solid angle); for
narrow lobes pass ``theta_scale`` (about the lobe's angular width) and the
bins are uniform in t = theta / (theta + theta_scale), so about half of them
lie inside the lobe whatever its width: a fixed (cos theta, phi) grid would
put a 0.01-wide lobe into one or two cells and the test would have no power.

Expected counts integrate the pdf over each cell with Gauss-Legendre
quadrature in (theta, phi) (solid angle = sin(theta) dtheta dphi).  Cells
where the pdf jumps (the horizon cut of a reflection lobe, which passes
through the lobe at grazing incidence) are integrated again on a finer
sub-grid.  Failed samples (the sampler returned none) form one more cell
whose expectation is the mass the pdf leaves out, 1 - integral, so the test
also checks that the pdf integrates to the right total.  Cells expected to
hold fewer than ``min_expected`` samples are pooled.
"""
from dataclasses import dataclass

import numpy as np
from scipy import stats

# Per-test significance.  Fixed seeds make each outcome deterministic; 1e-4 keeps a
# family of ~100 tests at about 1 % chance of any false alarm (Sidak), while the
# negative controls in test_bsdf_chi2.py show that real errors of a few percent give
# p-values far below it.
P_MIN = 1e-4


# Cells whose jump could move less than this much mass are not refined.
JUMP_MASS = 1e-10


@dataclass
class Chi2Result:
    p_value: float
    statistic: float
    dof: int
    pdf_integral: float  # integral of the pdf over the sphere (quadrature)
    failed_fraction: float  # fraction of samples the sampler reported as failed

    def __str__(self):
        return (
            f"p={self.p_value:.3g} chi2={self.statistic:.1f} dof={self.dof} "
            f"pdf_integral={self.pdf_integral:.6f} failed={self.failed_fraction:.6f}"
        )


def frame_about(axis):
    """Rows t, b, n of an orthonormal frame with n = axis (Duff et al. 2017)."""
    n = np.asarray(axis, dtype=np.float64)
    n = n / np.linalg.norm(n)
    sign = np.copysign(1.0, n[2])
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t = np.array([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    bt = np.array([b, sign + n[1] * n[1] * a, -n[1]])
    return np.stack([t, bt, n])


def theta_edges(n_theta, theta_scale, max_width=np.pi / 36.0):
    """Ring edges in theta; rings wider than ``max_width`` are split so that the
    quadrature resolves the boundaries of a lobe's support far from its peak."""
    if theta_scale is None:
        return np.arccos(np.clip(np.linspace(1.0, -1.0, n_theta + 1), -1.0, 1.0))
    t_max = np.pi / (np.pi + theta_scale)
    t = np.linspace(0.0, t_max, n_theta + 1)
    edges = theta_scale * t / (1.0 - t)
    edges[-1] = np.pi
    split = [edges[:1]]
    for lo, hi in zip(edges[:-1], edges[1:]):
        pieces = int(np.ceil((hi - lo) / max_width))
        split.append(np.linspace(lo, hi, pieces + 1)[1:])
    return np.concatenate(split)


def to_polar(directions, frame):
    local = directions @ frame.T
    theta = np.arctan2(np.hypot(local[:, 0], local[:, 1]), local[:, 2])
    phi = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2.0 * np.pi)
    return theta, phi


def from_polar(theta, phi, frame):
    s = np.sin(theta)
    local = np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=-1)
    return local @ frame


def _cell_integrals(pdf_func, frame, th_lo, th_hi, ph_lo, ph_hi, n_quad):
    """Integral of func * sin(theta) over each (theta, phi) rectangle; also flags jumps inside.

    th_lo... are 1-D arrays of the same length C (one entry per rectangle); ``pdf_func``
    returns (K,) or (K, channels).  Returns ((C,) or (C, channels), (C,) bool).
    """
    x, w = np.polynomial.legendre.leggauss(n_quad)
    x = 0.5 * (x + 1.0)
    w = 0.5 * w
    th = th_lo[:, None] + (th_hi - th_lo)[:, None] * x[None, :]  # (C, q)
    ph = ph_lo[:, None] + (ph_hi - ph_lo)[:, None] * x[None, :]
    th_grid = np.repeat(th[:, :, None], n_quad, axis=2)  # (C, q, q)
    ph_grid = np.repeat(ph[:, None, :], n_quad, axis=1)
    dirs = from_polar(th_grid.ravel(), ph_grid.ravel(), frame)
    values = np.asarray(pdf_func(np.ascontiguousarray(dirs)), dtype=np.float64)
    values = values.reshape(th_grid.shape + values.shape[1:])
    weights = (w[:, None] * w[None, :])[None] * ((th_hi - th_lo) * (ph_hi - ph_lo))[:, None, None]
    weights = weights * np.sin(th_grid)
    if values.ndim == 4:
        weights = weights[..., None]
    integral = np.sum(values * weights, axis=(1, 2))
    nonzero = values != 0.0 if values.ndim == 3 else np.any(values != 0.0, axis=3)
    jumps = np.any(nonzero, axis=(1, 2)) & np.any(~nonzero, axis=(1, 2))
    # A tail that underflows to 0 is no jump worth refining: ignore cells that could hold
    # at most JUMP_MASS of the integral (the functions here integrate to about 1).
    peak = np.max(np.abs(values.reshape(values.shape[0], -1)), axis=1)
    cell_area = (th_hi - th_lo) * (ph_hi - ph_lo)
    jumps &= peak * cell_area > JUMP_MASS
    return integral, jumps


def integrate_cells(pdf_func, frame, edges_theta, n_phi, n_quad=8, refine=8):
    """(n_theta, n_phi[, channels]) array of the function's integral over each cell."""
    n_theta = len(edges_theta) - 1
    edges_phi = np.linspace(0.0, 2.0 * np.pi, n_phi + 1)
    it, ip = np.meshgrid(np.arange(n_theta), np.arange(n_phi), indexing="ij")
    it = it.ravel()
    ip = ip.ravel()
    integral, jumps = _cell_integrals(
        pdf_func, frame, edges_theta[it], edges_theta[it + 1], edges_phi[ip], edges_phi[ip + 1], n_quad
    )
    # A support boundary can pass between the nodes of a cell; refining the
    # neighbours of every cell with a detected jump catches those thin slivers.
    jump_grid = jumps.reshape(n_theta, n_phi)
    near_jump = jump_grid.copy()
    near_jump[1:, :] |= jump_grid[:-1, :]
    near_jump[:-1, :] |= jump_grid[1:, :]
    near_jump |= np.roll(jump_grid, 1, axis=1) | np.roll(jump_grid, -1, axis=1)
    cells = np.flatnonzero(near_jump.ravel())
    if len(cells):
        frac = np.arange(refine) / refine
        sub_a, sub_b = np.meshgrid(frac, frac, indexing="ij")
        sub_a = sub_a.ravel()
        sub_b = sub_b.ravel()
        t0 = edges_theta[it[cells]][:, None]
        dt = (edges_theta[it[cells] + 1] - edges_theta[it[cells]])[:, None]
        p0 = edges_phi[ip[cells]][:, None]
        dp = (edges_phi[ip[cells] + 1] - edges_phi[ip[cells]])[:, None]
        lo_t = (t0 + dt * sub_a[None]).ravel()
        lo_p = (p0 + dp * sub_b[None]).ravel()
        sub, _ = _cell_integrals(
            pdf_func, frame, lo_t, lo_t + np.repeat(dt / refine, refine * refine, axis=1).ravel(),
            lo_p, lo_p + np.repeat(dp / refine, refine * refine, axis=1).ravel(), n_quad
        )
        integral[cells] = sub.reshape((len(cells), refine * refine) + sub.shape[1:]).sum(axis=1)
    return integral.reshape((n_theta, n_phi) + integral.shape[1:])


def integrate_sphere(func, axis=(0.0, 0.0, 1.0), theta_scale=None, n_theta=40, n_phi=40, n_quad=8, refine=8):
    """Integral of ``func(directions) -> (K,)`` over the sphere, on the same lobe-adapted grid."""
    frame = frame_about(axis)
    cells = integrate_cells(func, frame, theta_edges(n_theta, theta_scale), n_phi, n_quad, refine)
    total = cells.sum(axis=(0, 1))
    return float(total) if np.ndim(total) == 0 else total


def chi2_test(
    directions,
    failed,
    pdf_func,
    axis=(0.0, 0.0, 1.0),
    theta_scale=None,
    n_theta=30,
    n_phi=40,
    n_quad=8,
    min_expected=5.0,
):
    """Goodness of fit of sampled ``directions`` to ``pdf_func``.

    directions : (N, 3) float64 unit vectors; rows where ``failed`` is True are ignored
    failed     : (N,) bool, samples the sampler reported as failed
    pdf_func   : callable (K, 3) float64 -> (K,) float64 solid-angle density
    Returns a :class:`Chi2Result`.
    """
    directions = np.asarray(directions, dtype=np.float64)
    failed = np.asarray(failed, dtype=bool)
    n_total = directions.shape[0]
    frame = frame_about(axis)
    edges_theta = theta_edges(n_theta, theta_scale)
    n_theta = len(edges_theta) - 1
    integral = integrate_cells(pdf_func, frame, edges_theta, n_phi, n_quad)
    pdf_integral = float(integral.sum())

    ok = directions[~failed]
    theta, phi = to_polar(ok, frame)
    it = np.clip(np.searchsorted(edges_theta, theta, side="right") - 1, 0, n_theta - 1)
    ip = np.clip((phi / (2.0 * np.pi) * n_phi).astype(np.int64), 0, n_phi - 1)
    observed = np.bincount(it * n_phi + ip, minlength=n_theta * n_phi).astype(np.float64)
    expected = integral.ravel() * n_total
    observed = np.append(observed, float(failed.sum()))
    expected = np.append(expected, max(0.0, 1.0 - pdf_integral) * n_total)

    low = expected < min_expected
    pooled_obs = observed[low].sum()
    pooled_exp = expected[low].sum()
    obs = observed[~low]
    exp = expected[~low]
    if pooled_exp > 0.0 or pooled_obs > 0.0:
        if pooled_exp < min_expected and len(exp) > 0:
            k = int(np.argmin(exp))
            obs[k] += pooled_obs
            exp[k] += pooled_exp
        else:
            obs = np.append(obs, pooled_obs)
            exp = np.append(exp, pooled_exp)
    failed_fraction = float(failed.mean())
    if np.any((exp == 0.0) & (obs > 0.0)):
        return Chi2Result(0.0, np.inf, len(exp) - 1, pdf_integral, failed_fraction)
    statistic = float(np.sum((obs - exp) ** 2 / exp))
    dof = len(exp) - 1
    p_value = float(stats.chi2.sf(statistic, dof))
    return Chi2Result(p_value, statistic, dof, pdf_integral, failed_fraction)


def half_vectors(wo, directions):
    """Unit half vectors normalize(wo + wi) of reflected directions (rows of ``directions``)."""
    h = np.asarray(directions, dtype=np.float64) + np.asarray(wo, dtype=np.float64)[None, :]
    length = np.linalg.norm(h, axis=1)
    return h / np.where(length > 0.0, length, 1.0)[:, None]


def chi2_test_half_vector(wo, directions, failed, pdf_func, theta_scale=None, **kwargs):
    """``chi2_test`` of reflected directions, binned by their half vector about the normal.

    At grazing incidence a microfacet lobe in wi is squeezed by a factor
    2 (wo.h) across the plane of incidence, far below any fixed angular grid;
    in the half-vector domain the same lobe is round and alpha wide.  The
    density of h is the density of wi = 2 (wo.h) h - wo times the Jacobian
    |dwi / dh| = 4 (wo.h) (Walter et al. 2007, eq. 14), zero where wo.h <= 0.
    """
    wo_arr = np.asarray(wo, dtype=np.float64)

    def pdf_of_half(h):
        o_dot_h = h @ wo_arr
        wi = 2.0 * o_dot_h[:, None] * h - wo_arr[None, :]
        density = np.asarray(pdf_func(np.ascontiguousarray(wi)), dtype=np.float64) * 4.0 * o_dot_h
        return np.where(o_dot_h > 0.0, density, 0.0)

    return chi2_test(half_vectors(wo, directions), failed, pdf_of_half, (0.0, 0.0, 1.0), theta_scale, **kwargs)


def integrate_half_vector(wo, func, theta_scale=None, **kwargs):
    """Integral over reflected directions wi of ``func(wi) -> (K,)``, computed in the
    half-vector domain (dwi = 4 (wo.h) dh), where microfacet lobes are round at any incidence."""
    wo_arr = np.asarray(wo, dtype=np.float64)

    def in_half(h):
        o_dot_h = h @ wo_arr
        wi = 2.0 * o_dot_h[:, None] * h - wo_arr[None, :]
        values = np.asarray(func(np.ascontiguousarray(wi)), dtype=np.float64)
        jacobian = np.where((o_dot_h > 0.0) & (wi[:, 2] > 0.0), 4.0 * o_dot_h, 0.0)
        return values * (jacobian if values.ndim == 1 else jacobian[:, None])

    return integrate_sphere(in_half, (0.0, 0.0, 1.0), theta_scale, **kwargs)
