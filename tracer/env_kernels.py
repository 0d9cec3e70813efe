"""Environment light for the shading kernels: radiance of an escaping ray, sampling, pdfs.

``params`` is the (ENV_N,) float64 vector built by :meth:`tracer.environment.Environment.kernel_arrays`:

* kind ``ENV_NONE``: black;
* kind ``ENV_SKY``: L(d) = ground + (zenith - ground) (1 + d . up) / 2 (a constant environment is
  the case zenith = ground); next-event estimation samples it cosine-weighted about the shading
  normal (pdf cos / pi);
* kind ``ENV_MAP``: an equirectangular image (Mitsuba 3's convention: +y up, the top row looks
  straight up, u = 0 along -z, u = 1/4 along +x, the centre column along +z), turned by the
  rotation about +y, looked up bilinearly (wrapping in u, clamped in v); sampled by the
  piecewise-constant 2D distribution of ``row_cdf`` (marginal over rows) and ``col_cdf``
  (conditional over the columns of each row), pdf p(u, v) / (2 pi^2 sin theta) per solid angle.

``params[ENV_SELECT]`` is the probability that next-event estimation picks the environment
rather than an emissive triangle (0: never).
"""
import math

import numpy as np
from numba import njit

from .texture_kernels import bilinear
from .warp import sample_discrete

ENV_NONE = 0
ENV_SKY = 1
ENV_MAP = 2
# Layout of the params vector.
ENV_KIND = 0
ENV_SELECT = 1
ENV_UP = 2
ENV_ZENITH = 5
ENV_GROUND = 8
ENV_WIDTH = 11
ENV_HEIGHT = 12
ENV_COS = 13
ENV_SIN = 14
ENV_N = 16

INV_PI = 1.0 / math.pi
TWO_PI = 2.0 * math.pi
TWO_PI_SQUARED = 2.0 * math.pi * math.pi


@njit(cache=True, inline="always")
def _sky(params, dx, dy, dz):
    t = 0.5 * (1.0 + dx * params[ENV_UP] + dy * params[ENV_UP + 1] + dz * params[ENV_UP + 2])
    t = min(1.0, max(0.0, t))
    g0 = params[ENV_GROUND]
    g1 = params[ENV_GROUND + 1]
    g2 = params[ENV_GROUND + 2]
    return (g0 + (params[ENV_ZENITH] - g0) * t, g1 + (params[ENV_ZENITH + 1] - g1) * t,
            g2 + (params[ENV_ZENITH + 2] - g2) * t)


@njit(cache=True, inline="always")
def map_uv(params, dx, dy, dz):
    """(u, v, sin theta) of a world direction; v = 0 is the top row (straight up)."""
    c = params[ENV_COS]
    s = params[ENV_SIN]
    lx = c * dx - s * dz
    lz = s * dx + c * dz
    ly = min(1.0, max(-1.0, dy))
    u = math.atan2(lx, -lz) / TWO_PI
    u = u - np.floor(u)
    v = math.acos(ly) / math.pi
    return u, v, math.sqrt(max(0.0, 1.0 - ly * ly))


@njit(cache=True, inline="always")
def map_direction(params, u, v):
    """World direction of map coordinates (u, v) (inverse of :func:`map_uv`) and sin theta."""
    theta = v * math.pi
    phi = u * TWO_PI
    st = math.sin(theta)
    lx = st * math.sin(phi)
    ly = math.cos(theta)
    lz = -st * math.cos(phi)
    c = params[ENV_COS]
    s = params[ENV_SIN]
    return c * lx + s * lz, ly, -s * lx + c * lz, st


@njit(cache=True, _nrt=False)
def map_lookup(params, texels, u, v):
    """Bilinear radiance at (u, v): texel centres at ((i + 0.5) / w, (j + 0.5) / h), j from the
    top; u wraps round the sphere, v clamps at the poles."""
    w = int(params[ENV_WIDTH])
    h = int(params[ENV_HEIGHT])
    return bilinear(texels, 0, w, h, u * w - 0.5, v * h - 0.5, False)


@njit(cache=True, _nrt=False)
def env_radiance(params, texels, dx, dy, dz):
    """Radiance arriving along -d from the environment, for a ray leaving the scene along d."""
    kind = int(params[ENV_KIND])
    if kind == ENV_SKY:
        return _sky(params, dx, dy, dz)
    if kind == ENV_MAP:
        u, v, _ = map_uv(params, dx, dy, dz)
        return map_lookup(params, texels, u, v)
    return 0.0, 0.0, 0.0


@njit(cache=True, _nrt=False)
def map_pdf_uv(params, row_cdf, col_cdf, u, v):
    """Density over [0, 1)^2 of :func:`map_sample_uv` at (u, v)."""
    w = int(params[ENV_WIDTH])
    h = int(params[ENV_HEIGHT])
    i = min(w - 1, max(0, int(u * w)))
    j = min(h - 1, max(0, int(v * h)))
    p_row = row_cdf[j] - (row_cdf[j - 1] if j > 0 else 0.0)
    base = j * w
    p_col = col_cdf[base + i] - (col_cdf[base + i - 1] if i > 0 else 0.0)
    return p_row * p_col * w * h


@njit(cache=True, _nrt=False)
def map_sample_uv(params, row_cdf, col_cdf, u1, u2):
    """(u, v, density over [0, 1)^2): a row by the marginal, a column by that row's conditional,
    uniform within the texel."""
    w = int(params[ENV_WIDTH])
    h = int(params[ENV_HEIGHT])
    j = sample_discrete(row_cdf, 0, h, u1)
    lo_r = row_cdf[j - 1] if j > 0 else 0.0
    p_row = row_cdf[j] - lo_r
    base = j * w
    i = sample_discrete(col_cdf, base, base + w, u2) - base
    lo_c = col_cdf[base + i - 1] if i > 0 else 0.0
    p_col = col_cdf[base + i] - lo_c
    fv = (u1 - lo_r) / p_row if p_row > 0.0 else 0.5
    fu = (u2 - lo_c) / p_col if p_col > 0.0 else 0.5
    fv = min(max(fv, 0.0), 1.0 - 1e-12)
    fu = min(max(fu, 0.0), 1.0 - 1e-12)
    return (i + fu) / w, (j + fv) / h, p_row * p_col * w * h


@njit(cache=True, _nrt=False)
def map_pdf(params, row_cdf, col_cdf, dx, dy, dz):
    """Solid-angle density of :func:`map_sample` for the world direction d (0 at the poles)."""
    u, v, st = map_uv(params, dx, dy, dz)
    if st <= 0.0:
        return 0.0
    return map_pdf_uv(params, row_cdf, col_cdf, u, v) / (TWO_PI_SQUARED * st)


@njit(cache=True, _nrt=False)
def map_sample(params, row_cdf, col_cdf, u1, u2):
    """(dx, dy, dz, solid-angle pdf) of a direction sampled from the map's distribution;
    pdf 0 (reject the sample) at a pole, where the map has no area."""
    u, v, p_uv = map_sample_uv(params, row_cdf, col_cdf, u1, u2)
    dx, dy, dz, st = map_direction(params, u, v)
    if st <= 0.0 or p_uv <= 0.0:
        return dx, dy, dz, 0.0
    return dx, dy, dz, p_uv / (TWO_PI_SQUARED * st)


@njit(cache=True)
def map_sample_batch(params, row_cdf, col_cdf, u1, u2, out_dirs, out_pdf):
    """:func:`map_sample` for arrays of uniforms (tests, tools)."""
    for i in range(u1.shape[0]):
        dx, dy, dz, p = map_sample(params, row_cdf, col_cdf, u1[i], u2[i])
        out_dirs[i, 0] = dx
        out_dirs[i, 1] = dy
        out_dirs[i, 2] = dz
        out_pdf[i] = p


@njit(cache=True)
def map_pdf_batch(params, row_cdf, col_cdf, dirs, out_pdf):
    """:func:`map_pdf` for an (n, 3) array of unit directions."""
    for i in range(dirs.shape[0]):
        out_pdf[i] = map_pdf(params, row_cdf, col_cdf, dirs[i, 0], dirs[i, 1], dirs[i, 2])


@njit(cache=True)
def env_radiance_batch(params, texels, dirs, out):
    """:func:`env_radiance` for an (n, 3) array of unit directions."""
    for i in range(dirs.shape[0]):
        r, g, b = env_radiance(params, texels, dirs[i, 0], dirs[i, 1], dirs[i, 2])
        out[i, 0] = r
        out[i, 1] = g
        out[i, 2] = b
