"""Lambertian diffuse lobe: f = rho_d / pi, cosine-weighted hemisphere sampling."""
import math

from numba import njit

from ..warp import cosine_hemisphere_pdf, square_to_cosine_hemisphere

INV_PI = 1.0 / math.pi


@njit(cache=True)
def eval(rho_d, wo, wi):
    """RGB value of the Lambertian BRDF rho_d / pi (zero unless both directions are above the surface)."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return (0.0, 0.0, 0.0)
    return (rho_d[0] * INV_PI, rho_d[1] * INV_PI, rho_d[2] * INV_PI)


@njit(cache=True)
def pdf(wo, wi):
    if wo[2] <= 0.0:
        return 0.0
    return cosine_hemisphere_pdf(wi)


@njit(cache=True)
def sample(wo, u1, u2):
    """``(wi, weight, pdf)``; weight = f cos / pdf / rho_d = 1 exactly."""
    wi = square_to_cosine_hemisphere(u1, u2)
    density = cosine_hemisphere_pdf(wi)
    if wo[2] <= 0.0 or density <= 0.0:
        return wi, 0.0, 0.0
    return wi, 1.0, density


@njit(cache=True)
def albedo(rho_d):
    """Directional albedo, the same for every wo above the surface."""
    return rho_d
