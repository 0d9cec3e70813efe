"""Orthonormal shading frames and small 3-vector helpers for numba kernels.

Vectors are ``UniTuple(float64, 3)`` tuples ``(x, y, z)``.  The local shading
frame has the normal along +z, the tangent ``t`` along +x and the bitangent
``b`` along +y (anisotropic lobes put ``alpha_x`` along ``t``).
"""
import math

from numba import njit


@njit(cache=True)
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def length(v):
    """Euclidean norm without underflow: components of 1e-300 would square to 0."""
    scale = max(abs(v[0]), abs(v[1]), abs(v[2]))
    if scale == 0.0 or not math.isfinite(scale):
        return scale
    x = v[0] / scale
    y = v[1] / scale
    z = v[2] / scale
    return scale * math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def normalize(v):
    """Unit vector along ``v``; the zero vector maps to +z so callers never see NaN."""
    length_v = length(v)
    if length_v == 0.0:
        return (0.0, 0.0, 1.0)
    inv = 1.0 / length_v
    return (v[0] * inv, v[1] * inv, v[2] * inv)


@njit(cache=True)
def reflect_z(w):
    """Mirror direction of ``w`` about the local normal +z."""
    return (-w[0], -w[1], w[2])


@njit(cache=True)
def make_frame(n):
    """Tangent and bitangent ``(t, b)`` completing the unit normal ``n`` to a right-handed basis.

    Branchless construction of Duff et al. 2017, "Building an Orthonormal
    Basis, Revisited" (JCGT 6(1)); it is continuous except on the plane
    n.z = 0's sign flip and stays orthonormal near n = -z, where Frisvad's
    original loses precision.
    """
    sign = math.copysign(1.0, n[2])
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t = (1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0])
    bt = (b, sign + n[1] * n[1] * a, -n[1])
    return t, bt


@njit(cache=True)
def to_local(t, b, n, v):
    """Coordinates of world vector ``v`` in the frame (t, b, n)."""
    return (dot(v, t), dot(v, b), dot(v, n))


@njit(cache=True)
def to_world(t, b, n, v_local):
    """World vector of local coordinates ``v_local`` in the frame (t, b, n)."""
    x, y, z = v_local
    return (
        x * t[0] + y * b[0] + z * n[0],
        x * t[1] + y * b[1] + z * n[1],
        x * t[2] + y * b[2] + z * n[2],
    )


@njit(cache=True)
def tangent_frame(n, hint):
    """``(t, b)`` with ``t`` the direction of ``hint`` projected onto the plane of the unit normal ``n``.

    ``b = n x t``, so (t, b, n) is right-handed like :func:`make_frame`'s frame.  Anisotropic
    lobes put ``alpha_x`` along ``t``.  A hint (nearly) parallel to ``n``, zero or non-finite
    falls back to :func:`make_frame`.
    """
    d = dot(hint, n)
    p = (hint[0] - d * n[0], hint[1] - d * n[1], hint[2] - d * n[2])
    lp = length(p)
    lh = length(hint)
    if not (math.isfinite(lp) and math.isfinite(lh) and lp > 1e-6 * lh and lp > 0.0):
        return make_frame(n)
    inv = 1.0 / lp
    t = (p[0] * inv, p[1] * inv, p[2] * inv)
    return t, cross(n, t)
