"""Per-corner attribute interpolation at a hit, shared by the shading and G-buffer kernels."""
from numba import njit


@njit(cache=True, inline="always")
def interpolate3(corners, prim, bw, bu, bv):
    """bw * c0 + bu * c1 + bv * c2 of ``corners[prim]`` ((T, 3, 3) array), as a 3-tuple."""
    return (bw * corners[prim, 0, 0] + bu * corners[prim, 1, 0] + bv * corners[prim, 2, 0],
            bw * corners[prim, 0, 1] + bu * corners[prim, 1, 1] + bv * corners[prim, 2, 1],
            bw * corners[prim, 0, 2] + bu * corners[prim, 1, 2] + bv * corners[prim, 2, 2])


@njit(cache=True, inline="always")
def interpolate2(corners, prim, bw, bu, bv):
    """The same for (T, 3, 2) attributes such as texture coordinates."""
    return (bw * corners[prim, 0, 0] + bu * corners[prim, 1, 0] + bv * corners[prim, 2, 0],
            bw * corners[prim, 0, 1] + bu * corners[prim, 1, 1] + bv * corners[prim, 2, 1])
