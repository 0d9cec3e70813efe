"""Energy-normalised modified Phong lobe (Lafortune & Willems 1994).

    f = rho_g (n + 2) / (2 pi) max(0, cos a)^n,

a the angle between wi and the mirror direction r = (-wo.x, -wo.y, wo.z).  Its
albedo is rho_g at normal incidence and less elsewhere.  Sampling draws the
cos^n lobe about r, pdf (n + 1) / (2 pi) cos^n a; directions below the surface
are failed samples (weight 0), so the pdf integrates to less than 1 over the
upper hemisphere.  Powers are taken as exp(n log cos a), so n up to 1e5 and
beyond neither overflow nor give NaN.
"""
import math

from numba import njit

from ..warp import cosine_power_lobe_pdf, square_to_cosine_power_lobe

TWO_PI = 2.0 * math.pi


@njit(cache=True)
def value(exponent, wo, wi):
    """The scalar f / rho_g of the lobe."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0
    c = -wo[0] * wi[0] - wo[1] * wi[1] + wo[2] * wi[2]
    if c <= 0.0:
        return 0.0
    return (exponent + 2.0) / TWO_PI * math.exp(exponent * math.log(min(c, 1.0)))


@njit(cache=True)
def eval(rho_g, exponent, wo, wi):
    """RGB value of the Phong lobe (without the cosine)."""
    v = value(exponent, wo, wi)
    return (rho_g[0] * v, rho_g[1] * v, rho_g[2] * v)


@njit(cache=True)
def pdf(exponent, wo, wi):
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0
    return cosine_power_lobe_pdf(wi, exponent, (-wo[0], -wo[1], wo[2]))


@njit(cache=True)
def sample(exponent, wo, u1, u2):
    """``(wi, weight, pdf)`` with weight = f cos(wi) / pdf / rho_g = (n + 2) / (n + 1) wi.z."""
    fail = (0.0, 0.0, 1.0)
    if wo[2] <= 0.0:
        return fail, 0.0, 0.0
    wi = square_to_cosine_power_lobe(u1, u2, exponent, (-wo[0], -wo[1], wo[2]))
    if wi[2] <= 0.0:
        return fail, 0.0, 0.0
    density = pdf(exponent, wo, wi)
    if density <= 0.0:
        return fail, 0.0, 0.0
    return wi, (exponent + 2.0) / (exponent + 1.0) * wi[2], density


@njit(cache=True)
def albedo_normal_incidence(rho_g):
    """Albedo at wo = +z, where it is largest: exactly rho_g."""
    return rho_g
