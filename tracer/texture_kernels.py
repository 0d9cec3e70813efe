"""Texture lookup for the shading kernels.

One convention everywhere: (u, v) = (0, 0) is the bottom-left corner of the
image and texel (i, j) (column i, row j counted from the bottom) has its centre
at ((i + 0.5) / w, (j + 0.5) / h).  Loaders convert other conventions (glTF's
top-left origin) so kernels never have to.
"""
import math

import numpy as np
from numba import njit


@njit(cache=True, _nrt=False)
def _texel(data, base, w, h, i, j, wrap_rows):
    """RGB of texel (column i, row j) of a w x h image stored row-major from ``data[base]``;
    columns wrap, rows wrap or clamp."""
    i = i % w  # Python-style modulo: non-negative for negative i
    j = j % h if wrap_rows else min(h - 1, max(0, j))
    t = base + j * w + i
    return data[t, 0], data[t, 1], data[t, 2]


@njit(cache=True, _nrt=False)
def bilinear(data, base, w, h, x, y, wrap_rows):
    """Bilinear RGB of a w x h image stored row-major from ``data[base]`` at continuous texel
    coordinates (x along a row, y down the rows, integer points at texel centres): the one
    bilinear lookup of textures (:func:`sample_texture`) and environment maps."""
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    i0 = int(x0)
    j0 = int(y0)
    r00, g00, b00 = _texel(data, base, w, h, i0, j0, wrap_rows)
    r10, g10, b10 = _texel(data, base, w, h, i0 + 1, j0, wrap_rows)
    r01, g01, b01 = _texel(data, base, w, h, i0, j0 + 1, wrap_rows)
    r11, g11, b11 = _texel(data, base, w, h, i0 + 1, j0 + 1, wrap_rows)
    w00 = (1.0 - fx) * (1.0 - fy)
    w10 = fx * (1.0 - fy)
    w01 = (1.0 - fx) * fy
    w11 = fx * fy
    return (w00 * r00 + w10 * r10 + w01 * r01 + w11 * r11, w00 * g00 + w10 * g10 + w01 * g01 + w11 * g11,
            w00 * b00 + w10 * b10 + w01 * b01 + w11 * b11)


@njit(cache=True, _nrt=False)
def sample_texture(data, offset, width, height, k, u, v):
    """Bilinearly interpolated linear RGB of texture ``k`` at (u, v), repeat addressing.

    data : (n_texels, 3) float64; offset, width, height : (K,) int64 (``tracer.scene.Textures``).
    Returns (r, g, b) floats.  Non-finite u or v reads texel (0, 0) rather than propagating NaN.
    """
    if not (math.isfinite(u) and math.isfinite(v)):
        u = 0.0
        v = 0.0
    # Reduce to [0, 1) first (repeat addressing) so huge u, v cannot overflow the int cast.
    # np.floor keeps float64; numba's math.floor returns an int64 that overflows for huge values.
    u = u - np.floor(u)
    v = v - np.floor(v)
    w = width[k]
    h = height[k]
    # Storage keeps row 0 at the top of the image (v = 1): y counts rows down from there.
    return bilinear(data, offset[k], w, h, u * w - 0.5, (1.0 - v) * h - 0.5, True)


@njit(cache=True, inline="always")
def texture_factor(data, offset, width, height, k, u, v):
    """``sample_texture`` of texture ``k`` at (u, v), or (1, 1, 1) when ``k`` < 0 (no texture)."""
    if k < 0:
        return 1.0, 1.0, 1.0
    return sample_texture(data, offset, width, height, k, u, v)


@njit(cache=True)
def triangle_texture_means(data, offset, width, height, tex, tri_uvs, tris, min_split, max_split):
    """(len(tris), 3) mean colour of texture ``tex[i]`` over the uv footprint of triangle ``tris[i]``.

    The triangle is split into s^2 equal sub-triangles (s per edge) and the texture is read,
    bilinearly as the kernels read it, at each sub-triangle's centroid: uniform in area over
    the triangle, so the mean estimates the area average of the texture over it.  s grows
    with the footprint (about four reads per texel it covers), between ``min_split`` and
    ``max_split``.  Rows with ``tex[i]`` < 0 get mean 1.
    """
    n = tris.shape[0]
    means = np.ones((n, 3))
    for i in range(n):
        k = tex[i]
        if k < 0:
            continue
        t = tris[i]
        u0 = tri_uvs[t, 0, 0]
        v0 = tri_uvs[t, 0, 1]
        du1 = tri_uvs[t, 1, 0] - u0
        dv1 = tri_uvs[t, 1, 1] - v0
        du2 = tri_uvs[t, 2, 0] - u0
        dv2 = tri_uvs[t, 2, 1] - v0
        texels = 0.5 * abs(du1 * dv2 - du2 * dv1) * width[k] * height[k]
        s = min_split
        if math.isfinite(texels):
            s = max(min_split, min(max_split, int(math.ceil(math.sqrt(4.0 * texels)))))
        else:
            s = max_split
        sr = 0.0
        sg = 0.0
        sb = 0.0
        count = 0
        for a in range(s):
            for b in range(s - a):
                # Upward sub-triangle (a, b) and, where it exists, the downward one beside it.
                for flip in range(2):
                    if flip == 1 and a + b > s - 2:
                        continue
                    off = 1.0 / 3.0 if flip == 0 else 2.0 / 3.0
                    x = (a + off) / s
                    y = (b + off) / s
                    r, g, bl = sample_texture(data, offset, width, height, k,
                                              u0 + x * du1 + y * du2, v0 + x * dv1 + y * dv2)
                    sr += r
                    sg += g
                    sb += bl
                    count += 1
        means[i, 0] = sr / count
        means[i, 1] = sg / count
        means[i, 2] = sb / count
    return means
