"""What the microfacet lobes (``ward``, ``ggx``) share: the roughness clamp, the RGB value
of a scalar lobe, and the reflection of wo about a sampled microfacet normal."""
from numba import njit

# Narrower lobes are mirrors in all but name and only lose precision.
MIN_ALPHA = 1e-4
FAILED = ((0.0, 0.0, 1.0), 0.0, 0.0)  # a failed ``sample``: weight 0


@njit(cache=True)
def clamp_alpha(alpha_x, alpha_y):
    return max(alpha_x, MIN_ALPHA), max(alpha_y, MIN_ALPHA)


@njit(cache=True)
def rgb(rho, v):
    """RGB value rho * v of a lobe whose scalar value (f / rho) is v."""
    return (rho[0] * v, rho[1] * v, rho[2] * v)


@njit(cache=True)
def reflect(wo, m):
    """(wi, wo.m): wo reflected about the unit microfacet normal m.  The caller fails the
    sample when wo.m <= 0 (m faces away from wo) or wi.z <= 0 (wi below the surface)."""
    o_dot_m = wo[0] * m[0] + wo[1] * m[1] + wo[2] * m[2]
    wi = (2.0 * o_dot_m * m[0] - wo[0], 2.0 * o_dot_m * m[1] - wo[1], 2.0 * o_dot_m * m[2] - wo[2])
    return wi, o_dot_m
