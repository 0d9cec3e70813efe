"""Ideal specular lobes: the perfect mirror and the smooth dielectric with exact Fresnel.

Both are Dirac deltas in direction: they have no ``eval``/``pdf`` in the
solid-angle sense, only ``sample`` returning the one direction and the
factor by which the throughput is multiplied (times the tint ``rho_s``).
"""
import math

from numba import njit


@njit(cache=True)
def mirror_sample(wo):
    """Mirror direction ``(-wo.x, -wo.y, wo.z)`` and its factor 1 (the weight is rho_s); factor 0 below the surface."""
    wi = (-wo[0], -wo[1], wo[2])
    if wo[2] <= 0.0:
        return wi, 0.0
    return wi, 1.0


@njit(cache=True)
def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance at a smooth interface (Hecht, Optics, eq. 4.42-4.43).

    ``cos_i`` > 0 is the cosine of the incident angle on the incident side and
    ``eta = n_t / n_i`` the relative index.  Returns ``(F, cos_t)``; total
    internal reflection gives F = 1 and cos_t = 0.
    """
    cos_i = min(max(cos_i, 0.0), 1.0)
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin2_t >= 1.0:
        return 1.0, 0.0
    cos_t = math.sqrt(1.0 - sin2_t)
    r_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    r_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (r_s * r_s + r_p * r_p), cos_t


@njit(cache=True)
def dielectric_sample(wo, ior, u):
    """Reflect or refract ``wo`` at a smooth dielectric of index ``ior`` (outside medium 1).

    wo.z > 0 arrives from outside (eta = ior), wo.z < 0 from inside
    (eta = 1/ior).  Reflection is chosen with probability F, refraction with
    1 - F, so the factor (the weight divided by the tint) is 1 for reflection
    and 1/eta^2 for refraction (radiance, pbrt-v4 eq. 9.18's convention, so
    entering and leaving a pane cancel).  Returns
    ``(wi, factor, reflected)``.  ``wo.z == 0`` has no defined side: factor 0.
    """
    if wo[2] == 0.0:
        return (-wo[0], -wo[1], wo[2]), 0.0, True
    outside = wo[2] > 0.0
    eta = ior if outside else 1.0 / ior
    fresnel, cos_t = fresnel_dielectric(abs(wo[2]), eta)
    if u < fresnel:
        return (-wo[0], -wo[1], wo[2]), 1.0, True
    inv_eta = 1.0 / eta
    # Snell: tangential part scales by 1/eta and flips; the normal part goes to the other side.
    wi = (-wo[0] * inv_eta, -wo[1] * inv_eta, -cos_t if outside else cos_t)
    return wi, inv_eta * inv_eta, False
