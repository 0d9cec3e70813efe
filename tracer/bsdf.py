"""Material-level BSDF: lobe selection, evaluation and sampling over the material table.

All functions are numba device functions in the local shading frame (normal
+z).  ``materials`` is the (M, lobes.N_COLS) float64 table, ``m`` a row,
``rho_d`` the diffuse reflectance already multiplied by the texture (the
RHO_D column is not read), ``mask`` a bit set of ``lobes.DIFFUSE | GLOSSY |
SPECULAR`` allowed.  The ``*_rho`` variants also take ``rho_g``, the glossy
reflectance at the hit (the RHO_G column times the glossy texture, if the
material has one); the plain functions read it from the RHO_G column.
Conventions (binding for the integrator):

* Reflection lobes are zero unless wo.z > 0 and wi.z > 0; the integrator flips
  the frame of non-dielectric materials so that wo.z > 0.
* A smooth dielectric is not flipped: wo.z < 0 arrives from inside.
* ``bsdf_sample`` returns the lobe-only estimator f_l cos / (p_l pdf_l), so
  that E[weight * 1(lobe == l)] is the lobe-l integral, which is what routing
  a path by the sampled lobe requires (docs/design.md, section 1).
"""
from numba import njit

from metric.colour import LUMINANCE_709

from . import lobes as L
from .bsdfs import ggx, lambert, phong, specular, ward

# As plain floats: numba compiles module-level floats into the kernels as constants.
LUM_R, LUM_G, LUM_B = (float(c) for c in LUMINANCE_709)


@njit(cache=True)
def luminance(r, g, b):
    return LUM_R * r + LUM_G * g + LUM_B * b


@njit(cache=True, inline="always")
def table_rho_g(materials, m):
    """The RHO_G column of row ``m`` as a 3-tuple (the glossy reflectance of an untextured material)."""
    return materials[m, L.RHO_G], materials[m, L.RHO_G + 1], materials[m, L.RHO_G + 2]


@njit(cache=True, _nrt=False)
def lobe_probabilities(materials, m, rho_d, mask):
    """``(p_d, p_g, p_s)``: lobe selection probabilities, proportional to reflectance luminance.

    Lobes that the material lacks or that ``mask`` excludes get 0; the three
    sum to 1, or are all 0 when no allowed lobe has reflectance.
    """
    return lobe_probabilities_rho(materials, m, rho_d, table_rho_g(materials, m), mask)


@njit(cache=True, _nrt=False)
def lobe_probabilities_rho(materials, m, rho_d, rho_g, mask):
    """:func:`lobe_probabilities` with the glossy reflectance ``rho_g`` given."""
    a_d = 0.0
    a_g = 0.0
    a_s = 0.0
    if mask & L.DIFFUSE:
        a_d = luminance(rho_d[0], rho_d[1], rho_d[2])
    if mask & L.GLOSSY and materials[m, L.GLOSSY_MODEL] != 0.0:
        a_g = luminance(rho_g[0], rho_g[1], rho_g[2])
    if mask & L.SPECULAR and materials[m, L.SPECULAR_MODEL] != 0.0:
        a_s = luminance(materials[m, L.RHO_S], materials[m, L.RHO_S + 1], materials[m, L.RHO_S + 2])
    total = a_d + a_g + a_s
    if not total > 0.0:
        return 0.0, 0.0, 0.0
    inv = 1.0 / total
    return a_d * inv, a_g * inv, a_s * inv


@njit(cache=True, _nrt=False, inline="always")
def _glossy_value_pdf(materials, m, wo, wi):
    """Scalar f_g / rho_g and pdf_g of the material's glossy lobe at (wo, wi)."""
    model = int(materials[m, L.GLOSSY_MODEL])
    if model == L.WARD:
        ax = materials[m, L.ALPHA_X]
        ay = materials[m, L.ALPHA_Y]
        return ward.value(ax, ay, wo, wi), ward.pdf(ax, ay, wo, wi)
    if model == L.PHONG:
        n = materials[m, L.PHONG_N]
        return phong.value(n, wo, wi), phong.pdf(n, wo, wi)
    if model == L.GGX:
        ax = materials[m, L.ALPHA_X]
        ay = materials[m, L.ALPHA_Y]
        return ggx.value(ax, ay, wo, wi), ggx.pdf(ax, ay, wo, wi)
    return 0.0, 0.0


@njit(cache=True, _nrt=False, inline="always")
def _glossy_sample(materials, m, wo, u1, u2):
    model = int(materials[m, L.GLOSSY_MODEL])
    if model == L.WARD:
        return ward.sample(materials[m, L.ALPHA_X], materials[m, L.ALPHA_Y], wo, u1, u2)
    if model == L.PHONG:
        return phong.sample(materials[m, L.PHONG_N], wo, u1, u2)
    if model == L.GGX:
        return ggx.sample(materials[m, L.ALPHA_X], materials[m, L.ALPHA_Y], wo, u1, u2)
    return (0.0, 0.0, 1.0), 0.0, 0.0


@njit(cache=True, _nrt=False, inline="always")
def _non_delta_pdf(materials, m, p_d, p_g, wo, wi):
    """sum_k p_k pdf_k(wi) over the diffuse and glossy lobes (the p_k already encode the mask)."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0
    total = 0.0
    if p_d > 0.0:
        total += p_d * lambert.pdf(wo, wi)
    if p_g > 0.0:
        total += p_g * _glossy_value_pdf(materials, m, wo, wi)[1]
    return total


@njit(cache=True, _nrt=False)
def bsdf_eval(materials, m, rho_d, wo, wi, mask):
    """``(f_r, f_g, f_b, pdf)``: the non-delta lobes in ``mask`` summed (no cosine), and the
    solid-angle density with which ``bsdf_sample`` generates wi through a non-delta lobe."""
    return bsdf_eval_rho(materials, m, rho_d, table_rho_g(materials, m), wo, wi, mask)


@njit(cache=True, _nrt=False, inline="always")
def bsdf_eval_rho(materials, m, rho_d, rho_g, wo, wi, mask):
    """:func:`bsdf_eval` with the glossy reflectance ``rho_g`` given."""
    if wo[2] <= 0.0 or wi[2] <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    p_d, p_g, p_s = lobe_probabilities_rho(materials, m, rho_d, rho_g, mask)
    f_r = 0.0
    f_g = 0.0
    f_b = 0.0
    density = 0.0
    if mask & L.DIFFUSE:
        fd = lambert.eval(rho_d, wo, wi)
        f_r += fd[0]
        f_g += fd[1]
        f_b += fd[2]
        density += p_d * lambert.pdf(wo, wi)
    if mask & L.GLOSSY:
        value, pdf_g = _glossy_value_pdf(materials, m, wo, wi)
        f_r += rho_g[0] * value
        f_g += rho_g[1] * value
        f_b += rho_g[2] * value
        density += p_g * pdf_g
    return f_r, f_g, f_b, density


@njit(cache=True, _nrt=False)
def bsdf_sample(materials, m, rho_d, wo, mask, u0, u1, u2):
    """:func:`bsdf_sample_rho` with the glossy reflectance of the RHO_G column."""
    return bsdf_sample_rho(materials, m, rho_d, table_rho_g(materials, m), wo, mask, u0, u1, u2)


@njit(cache=True, _nrt=False, inline="always")
def bsdf_sample_rho(materials, m, rho_d, rho_g, wo, mask, u0, u1, u2):
    """Sample one lobe, then a direction from it alone.

    Returns ``(wi, w_r, w_g, w_b, pdf_total, lobe, is_delta)``: the weight is
    the lobe-only estimator f_l |cos wi| / (p_l pdf_l(wi)) (delta lobes: their
    reflectance factor / p_s), ``pdf_total`` = sum_k p_k pdf_k(wi) over the
    non-delta lobes (0 for delta samples), ``lobe`` the flag of the lobe
    chosen.  A failed sample has weight 0 and lobe 0.  u0 picks the lobe and,
    rescaled, the dielectric's reflect/refract choice.
    """
    fail_wi = (0.0, 0.0, 1.0)
    p_d, p_g, p_s = lobe_probabilities_rho(materials, m, rho_d, rho_g, mask)
    if p_d + p_g + p_s <= 0.0:
        return fail_wi, 0.0, 0.0, 0.0, 0.0, 0, False
    # The last lobe with p > 0 absorbs u0 values that rounding leaves past p_d + p_g + p_s.
    if p_d > 0.0 and (u0 < p_d or (p_g == 0.0 and p_s == 0.0)):
        wi, weight, pdf_d = lambert.sample(wo, u1, u2)
        if weight <= 0.0:
            return fail_wi, 0.0, 0.0, 0.0, 0.0, 0, False
        scale = weight / p_d
        pdf_total = _non_delta_pdf(materials, m, p_d, p_g, wo, wi)
        return wi, rho_d[0] * scale, rho_d[1] * scale, rho_d[2] * scale, pdf_total, L.DIFFUSE, False
    if p_g > 0.0 and (u0 < p_d + p_g or p_s == 0.0):
        wi, weight, pdf_g = _glossy_sample(materials, m, wo, u1, u2)
        if weight <= 0.0:
            return fail_wi, 0.0, 0.0, 0.0, 0.0, 0, False
        scale = weight / p_g
        pdf_total = _non_delta_pdf(materials, m, p_d, p_g, wo, wi)
        return wi, rho_g[0] * scale, rho_g[1] * scale, rho_g[2] * scale, pdf_total, L.GLOSSY, False
    model = int(materials[m, L.SPECULAR_MODEL])
    if model == L.MIRROR:
        wi, factor = specular.mirror_sample(wo)
    elif model == L.DIELECTRIC:
        u = min(max((u0 - p_d - p_g) / p_s, 0.0), 1.0)
        wi, factor, _ = specular.dielectric_sample(wo, materials[m, L.IOR], u)
    else:
        return fail_wi, 0.0, 0.0, 0.0, 0.0, 0, False
    if factor <= 0.0:
        return fail_wi, 0.0, 0.0, 0.0, 0.0, 0, False
    scale = factor / p_s
    return (
        wi,
        materials[m, L.RHO_S] * scale,
        materials[m, L.RHO_S + 1] * scale,
        materials[m, L.RHO_S + 2] * scale,
        0.0,
        L.SPECULAR,
        True,
    )


@njit(cache=True, _nrt=False)
def glossy_is_high(materials, m):
    """Paper section 5.4 gloss split: True for high gloss.

    Ward or GGX with alpha <= 0.05 (anisotropic lobes use the geometric mean
    sqrt(alpha_x alpha_y), the width of the circle of equal solid angle), or
    Phong with n >= 320.  A material without a glossy lobe is not high gloss.
    """
    model = int(materials[m, L.GLOSSY_MODEL])
    if model == L.WARD or model == L.GGX:
        alpha = (materials[m, L.ALPHA_X] * materials[m, L.ALPHA_Y]) ** 0.5
        return alpha <= L.HIGH_GLOSS_MAX_ALPHA
    if model == L.PHONG:
        return materials[m, L.PHONG_N] >= L.HIGH_GLOSS_MIN_PHONG_N
    return False
