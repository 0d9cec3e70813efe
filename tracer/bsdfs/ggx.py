"""Trowbridge-Reitz (GGX) microfacet lobe without Fresnel, anisotropic.

    f = rho_g D(m) G2(wo, wi) / (4 wo.z wi.z),   m = normalize(wo + wi)

D the anisotropic GGX distribution (Walter et al. 2007; Heitz 2014, eq. 85),
G2 Smith's height-correlated masking-shadowing 1 / (1 + L(wo) + L(wi))
(Heitz 2014, eq. 99) with L the GGX Lambda (eq. 86).  There is no Fresnel
term: the glTF metallic-roughness mapping folds the (Schlick) Fresnel
average into the reflectance rho_g, so the lobe is a pure shape with albedo
below rho_g (energy lost to single scattering only).

Sampling uses the distribution of visible normals (Heitz 2018, "Sampling
the GGX Distribution of Visible Normals", JCGT 7(4)), so
pdf(wi) = G1(wo) D(m) / (4 wo.z) and the weight is G2 / G1(wo) <= 1.

Roughness is clamped to ``microfacet.MIN_ALPHA`` = 1e-4, and D is written as
1 / (pi ax ay (mx^2/ax^2 + my^2/ay^2 + mz^2)^2), which has no division by m_z,
so grazing directions stay finite.
"""
import math

from numba import njit

from ..frame import normalize
from .microfacet import FAILED, clamp_alpha, reflect, rgb

TWO_PI = 2.0 * math.pi
MAX_TAN2 = 1e200  # caps alpha^2 tan^2(theta) at grazing so Lambda stays finite
MAX_VALUE = 1e300


@njit(cache=True)
def ndf(ax, ay, m):
    """D(m) for a unit microfacet normal m (already clamped alphas)."""
    sx = m[0] / ax
    sy = m[1] / ay
    q = sx * sx + sy * sy + m[2] * m[2]
    return 1.0 / (math.pi * ax * ay * q * q)


@njit(cache=True)
def smith_lambda(ax, ay, v):
    """Lambda(v); -1 + sqrt(1 + t) is written as t / (1 + sqrt(1 + t)) to avoid cancellation."""
    # Divide before squaring: v.z^2 underflows to 0 at grazing, (ax vx / vz)^2 only overflows to inf.
    rx = ax * v[0] / v[2]
    ry = ay * v[1] / v[2]
    t = min(rx * rx + ry * ry, MAX_TAN2)
    return 0.5 * t / (1.0 + math.sqrt(1.0 + t))


@njit(cache=True)
def _half(wo, wi):
    return normalize((wo[0] + wi[0], wo[1] + wi[1], wo[2] + wi[2]))


@njit(cache=True)
def value(alpha_x, alpha_y, wo, wi):
    """The scalar f / rho_g of the lobe."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0
    ax, ay = clamp_alpha(alpha_x, alpha_y)
    m = _half(wo, wi)
    g2 = 1.0 / (1.0 + smith_lambda(ax, ay, wo) + smith_lambda(ax, ay, wi))
    return min(ndf(ax, ay, m) * g2 / (4.0 * wo[2]) / wi[2], MAX_VALUE)


@njit(cache=True)
def eval(rho_g, alpha_x, alpha_y, wo, wi):
    """RGB value of the GGX lobe (without the cosine)."""
    return rgb(rho_g, value(alpha_x, alpha_y, wo, wi))


@njit(cache=True)
def pdf(alpha_x, alpha_y, wo, wi):
    """Visible-normal sampling density at wi: G1(wo) D(m) / (4 wo.z)."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0
    ax, ay = clamp_alpha(alpha_x, alpha_y)
    m = _half(wo, wi)
    g1 = 1.0 / (1.0 + smith_lambda(ax, ay, wo))
    return min(g1 * ndf(ax, ay, m) / (4.0 * wo[2]), MAX_VALUE)


@njit(cache=True)
def sample_visible_normal(ax, ay, wo, u1, u2):
    """Heitz 2018, listing 1: a microfacet normal distributed as G1(wo) max(0, wo.m) D(m) / wo.z."""
    vx, vy, vz = normalize((ax * wo[0], ay * wo[1], wo[2]))
    lensq = vx * vx + vy * vy
    if lensq > 0.0:
        il = 1.0 / math.sqrt(lensq)
        t1 = (-vy * il, vx * il, 0.0)
    else:
        t1 = (1.0, 0.0, 0.0)
    t2 = (vy * t1[2] - vz * t1[1], vz * t1[0] - vx * t1[2], vx * t1[1] - vy * t1[0])
    r = math.sqrt(u1)
    phi = TWO_PI * u2
    p1 = r * math.cos(phi)
    p2 = r * math.sin(phi)
    s = 0.5 * (1.0 + vz)
    p2 = (1.0 - s) * math.sqrt(max(0.0, 1.0 - p1 * p1)) + s * p2
    p3 = math.sqrt(max(0.0, 1.0 - p1 * p1 - p2 * p2))
    nx = p1 * t1[0] + p2 * t2[0] + p3 * vx
    ny = p1 * t1[1] + p2 * t2[1] + p3 * vy
    nz = p1 * t1[2] + p2 * t2[2] + p3 * vz
    return normalize((ax * nx, ay * ny, max(0.0, nz)))


@njit(cache=True)
def sample(alpha_x, alpha_y, wo, u1, u2):
    """``(wi, weight, pdf)`` with weight = f cos(wi) / pdf / rho_g = G2 / G1(wo)."""
    if wo[2] <= 0.0:
        return FAILED
    ax, ay = clamp_alpha(alpha_x, alpha_y)
    wi, o_dot_m = reflect(wo, sample_visible_normal(ax, ay, wo, u1, u2))
    if o_dot_m <= 0.0 or wi[2] <= 0.0:
        return FAILED
    density = pdf(alpha_x, alpha_y, wo, wi)
    if density <= 0.0:
        return FAILED
    lambda_o = smith_lambda(ax, ay, wo)
    lambda_i = smith_lambda(ax, ay, wi)
    return wi, (1.0 + lambda_o) / (1.0 + lambda_o + lambda_i), density
