"""Warps from the unit square to sampling domains, each with its pdf and inverse.

pbrt-style "warp triples" (pbrt-v4 section A.5): ``square_to_X(u1, u2)``,
``X_pdf(...)`` (density with respect to the domain's measure: solid angle for
directions, area for the disk) and ``X_inverse(...)`` mapping a point back to
the square.  Inputs ``u1, u2`` lie in [0, 1).
"""
import math

from numba import njit

from .frame import make_frame, to_local, to_world

INV_PI = 1.0 / math.pi
INV_FOUR_PI = 0.25 / math.pi
TWO_PI = 2.0 * math.pi
PI_OVER_4 = 0.25 * math.pi


# Taylor coefficients of sin(a) / a - 1 and cos(a) - 1 in powers of a^2, to degree 15 / 16: on
# |a| <= pi/4 the first term left out is below 6e-17 of the value, and the sums come out within
# one ulp of the correctly rounded sine and cosine (checked against 40-digit arithmetic).
_SIN_C = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 8))
_COS_C = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(1, 9))


@njit(cache=True, inline="always")
def sincos_quarter(a):
    """(sin a, cos a) for |a| <= pi/4, as polynomials.  The concentric map needs no wider
    range, and inline the two short sums cost less than libm's sincos, a call across which
    every live register of the shading is spilled (docs/speed.md, section 4)."""
    a2 = a * a
    s = _SIN_C[6]
    s = _SIN_C[5] + a2 * s
    s = _SIN_C[4] + a2 * s
    s = _SIN_C[3] + a2 * s
    s = _SIN_C[2] + a2 * s
    s = _SIN_C[1] + a2 * s
    s = _SIN_C[0] + a2 * s
    c = _COS_C[7]
    c = _COS_C[6] + a2 * c
    c = _COS_C[5] + a2 * c
    c = _COS_C[4] + a2 * c
    c = _COS_C[3] + a2 * c
    c = _COS_C[2] + a2 * c
    c = _COS_C[1] + a2 * c
    c = _COS_C[0] + a2 * c
    return a + a * a2 * s, 1.0 + a2 * c


@njit(cache=True)
def square_to_concentric_disk(u1, u2):
    """Shirley-Chiu concentric map of [0,1)^2 onto the unit disk, area preserving."""
    ox = 2.0 * u1 - 1.0
    oy = 2.0 * u2 - 1.0
    if ox == 0.0 and oy == 0.0:
        return 0.0, 0.0
    if abs(ox) > abs(oy):  # angle pi/4 (oy / ox) about the x axis
        s, c = sincos_quarter(PI_OVER_4 * (oy / ox))
        return ox * c, ox * s
    # angle pi/2 - pi/4 (ox / oy): its cosine is the sine of pi/4 (ox / oy), and so on
    s, c = sincos_quarter(PI_OVER_4 * (ox / oy))
    return oy * s, oy * c


@njit(cache=True)
def concentric_disk_pdf(x, y):
    """Area density of the concentric map: 1/pi inside the unit disk."""
    return INV_PI if x * x + y * y <= 1.0 else 0.0


@njit(cache=True)
def concentric_disk_inverse(x, y):
    """Point (u1, u2) of the square that ``square_to_concentric_disk`` maps to (x, y)."""
    r = math.sqrt(x * x + y * y)
    if r == 0.0:
        return 0.5, 0.5
    phi = math.atan2(y, x)
    # Fold phi into [-pi/4, 7pi/4) so each of the four wedges is one branch.
    if phi < -PI_OVER_4:
        phi += TWO_PI
    if phi < PI_OVER_4:  # right wedge: ox = r > 0
        ox = r
        oy = r * phi / PI_OVER_4
    elif phi < 3.0 * PI_OVER_4:  # top wedge: oy = r > 0
        oy = r
        ox = r * (0.5 * math.pi - phi) / PI_OVER_4
    elif phi < 5.0 * PI_OVER_4:  # left wedge: ox = -r
        ox = -r
        oy = -r * (phi - math.pi) / PI_OVER_4
    else:  # bottom wedge: oy = -r
        oy = -r
        ox = -r * (1.5 * math.pi - phi) / PI_OVER_4
    return 0.5 * (ox + 1.0), 0.5 * (oy + 1.0)


@njit(cache=True)
def square_to_cosine_hemisphere(u1, u2):
    """Malley's method: lift a concentric-disk point to the +z hemisphere; pdf cos(theta)/pi."""
    x, y = square_to_concentric_disk(u1, u2)
    z = math.sqrt(max(0.0, 1.0 - x * x - y * y))
    return (x, y, z)


@njit(cache=True)
def cosine_hemisphere_pdf(w):
    return w[2] * INV_PI if w[2] > 0.0 else 0.0


@njit(cache=True)
def cosine_hemisphere_inverse(w):
    return concentric_disk_inverse(w[0], w[1])


@njit(cache=True)
def square_to_uniform_sphere(u1, u2):
    """Archimedes' map: z uniform in [-1, 1], phi uniform; pdf 1/(4 pi)."""
    z = 1.0 - 2.0 * u1
    r = math.sqrt(max(0.0, 1.0 - z * z))
    phi = TWO_PI * u2
    return (r * math.cos(phi), r * math.sin(phi), z)


@njit(cache=True)
def uniform_sphere_pdf():
    return INV_FOUR_PI


@njit(cache=True)
def uniform_sphere_inverse(w):
    phi = math.atan2(w[1], w[0])
    if phi < 0.0:
        phi += TWO_PI
    return 0.5 * (1.0 - w[2]), phi / TWO_PI


@njit(cache=True)
def square_to_uniform_triangle(u1, u2):
    """Area-uniform barycentrics (b0, b1) of a triangle; b2 = 1 - b0 - b1.

    The point is b0*p0 + b1*p1 + b2*p2, with density 2 in barycentric space
    (1 / area on the triangle).  Square-root parametrisation (pbrt-v3 13.6.5),
    chosen because it has a closed-form inverse.
    """
    s = math.sqrt(u1)
    return 1.0 - s, u2 * s


@njit(cache=True)
def uniform_triangle_inverse(b0, b1):
    s = 1.0 - b0
    if s <= 0.0:
        return 0.0, 0.5
    return s * s, min(1.0, b1 / s)


@njit(cache=True)
def square_to_cosine_power_lobe(u1, u2, exponent, axis):
    """Direction distributed as (exponent + 1)/(2 pi) cos^exponent(angle to ``axis``).

    ``cos = u1^(1/(exponent+1))``.  It is computed through log/expm1 so that
    exponents up to 1e5 and more keep full precision in sin(angle), which
    the direct ``sqrt(1 - cos^2)`` would cancel away.
    """
    log_u = math.log1p(-u1)  # log(1 - u1), 1 - u1 in (0, 1]
    cos_t = math.exp(log_u / (exponent + 1.0))
    sin2_t = -math.expm1(2.0 * log_u / (exponent + 1.0))
    sin_t = math.sqrt(max(0.0, sin2_t))
    phi = TWO_PI * u2
    t, b = make_frame(axis)
    return to_world(t, b, axis, (sin_t * math.cos(phi), sin_t * math.sin(phi), cos_t))


@njit(cache=True)
def cosine_power_lobe_pdf(w, exponent, axis):
    c = w[0] * axis[0] + w[1] * axis[1] + w[2] * axis[2]
    if c <= 0.0:
        return 0.0
    return (exponent + 1.0) / TWO_PI * math.exp(exponent * math.log(min(c, 1.0)))


@njit(cache=True)
def cosine_power_lobe_inverse(w, exponent, axis):
    t, b = make_frame(axis)
    x, y, z = to_local(t, b, axis, w)
    z = min(max(z, 0.0), 1.0)
    u1 = -math.expm1((exponent + 1.0) * math.log(z)) if z > 0.0 else 1.0
    phi = math.atan2(y, x)
    if phi < 0.0:
        phi += TWO_PI
    return u1, phi / TWO_PI


@njit(cache=True)
def sample_discrete(cdf, lo, hi, u):
    """Index k in [lo, hi) drawn with probability cdf[k] - cdf[k - 1] (cdf[lo - 1] read as 0)
    for u uniform in [0, 1): the first k with cdf[k] > u, by binary search, clamped to hi - 1
    (pbrt's SampleDiscrete over a cumulative table; u at or past the last entry takes it)."""
    hi = hi - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return lo
