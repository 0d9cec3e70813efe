"""Energy and estimator consistency of the material-level BSDF.

* directional albedo (mean sampling weight) <= 1 for every model at reflectance 1, and
  exactly 1 for Lambert and the mirror;
* the mean sampling weight of each lobe equals the integral of f * cos computed by
  quadrature from bsdf_eval (so sample weights and eval agree);
* for a mixed material, E[weight * 1(lobe == l)] is the lobe-l integral for each l (the
  property component separation relies on);
* the smooth dielectric: Fresnel, Snell, total internal reflection and energy;
* extreme parameters give finite values.
Tolerances: 4 standard errors of the Monte Carlo mean plus the quadrature's own error,
estimated as the change between a grid and one twice as fine.
"""
import functools
import math
import os
import sys

import numpy as np
import pytest
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))
from bsdf_helpers import direction, pdf_many, seed_of  # noqa: E402
from chi2 import integrate_half_vector, integrate_sphere  # noqa: E402

from tracer import bsdf  # noqa: E402
from tracer import lobes as L  # noqa: E402
from tracer.bsdfs import ggx, phong, specular, ward  # noqa: E402

N_SAMPLES = 400_000
THETAS_DEG = (0.0, 45.0, 80.0, 89.0)


@njit(cache=True)
def sample_many(materials, m, rho_d, wo, mask, u):
    count = u.shape[0]
    weights = np.zeros((count, 3))
    lobe = np.zeros(count, np.int64)
    dirs = np.zeros((count, 3))
    pdf_total = np.zeros(count)
    is_delta = np.zeros(count, np.bool_)
    for k in range(count):
        wi, wr, wg, wb, p, l, d = bsdf.bsdf_sample(materials, m, rho_d, wo, mask, u[k, 0], u[k, 1], u[k, 2])
        weights[k, 0] = wr
        weights[k, 1] = wg
        weights[k, 2] = wb
        lobe[k] = l
        dirs[k, 0] = wi[0]
        dirs[k, 1] = wi[1]
        dirs[k, 2] = wi[2]
        pdf_total[k] = p
        is_delta[k] = d
    return weights, lobe, dirs, pdf_total, is_delta


@njit(cache=True)
def f_cos_many(materials, m, rho_d, wo, mask, dirs):
    """(K, 3) bsdf_eval f times cos(wi) at each row of dirs."""
    out = np.zeros((dirs.shape[0], 3))
    for k in range(dirs.shape[0]):
        wi = (dirs[k, 0], dirs[k, 1], dirs[k, 2])
        fr, fg, fb, p = bsdf.bsdf_eval(materials, m, rho_d, wo, wi, mask)
        c = max(wi[2], 0.0)
        out[k, 0] = fr * c
        out[k, 1] = fg * c
        out[k, 2] = fb * c
    return out


def material(glossy_model=0, alpha_x=0.0, alpha_y=0.0, exponent=0.0, rho_g=(0.0, 0.0, 0.0), specular_model=0,
             rho_s=(0.0, 0.0, 0.0), ior=1.5):
    materials = np.zeros((1, L.N_COLS))
    materials[0, L.RHO_G : L.RHO_G + 3] = rho_g
    materials[0, L.GLOSSY_MODEL] = glossy_model
    materials[0, L.ALPHA_X] = alpha_x
    materials[0, L.ALPHA_Y] = alpha_y
    materials[0, L.PHONG_N] = exponent
    materials[0, L.RHO_S : L.RHO_S + 3] = rho_s
    materials[0, L.SPECULAR_MODEL] = specular_model
    materials[0, L.IOR] = ior
    materials[0, L.TEX_D] = -1.0
    return materials


def mc_mean(values):
    """Mean and standard error along axis 0.

    Reduced over contiguous rows so numpy sums pairwise (a strided axis-0 sum of
    400k equal values drifts by ~1e-12)."""
    values = np.asarray(values, dtype=np.float64)
    rows = np.ascontiguousarray(values.T)
    count = values.shape[0]
    return rows.mean(axis=-1), rows.std(axis=-1, ddof=1) / math.sqrt(count)


def lobe_integral(materials, rho_d, wo, mask, glossy_model, alpha_x, alpha_y, exponent):
    """Integral of f * cos over the hemisphere for the lobes in ``mask`` (RGB), with an error estimate.

    Microfacet lobes are integrated in the half-vector domain, Phong about its mirror
    direction, both on grids adapted to the lobe's width; the error is the difference
    to a grid half as fine in theta and phi (measured: below 5e-6, far under the
    Monte Carlo standard errors of ~1e-3).
    """
    results = []
    for n_theta, n_phi in ((15, 15), (30, 30)):
        def func(d):
            return f_cos_many(materials, 0, rho_d, wo, mask, d)

        if glossy_model == L.PHONG:
            scale = min(1.0, 2.0 / math.sqrt(exponent))
            total = integrate_sphere(func, (-wo[0], -wo[1], wo[2]), scale, n_theta=n_theta, n_phi=n_phi)
        else:
            scale = math.sqrt(max(alpha_x, 1e-4) * max(alpha_y, 1e-4)) if glossy_model else None
            total = integrate_half_vector(wo, func, scale, n_theta=n_theta, n_phi=n_phi)
        results.append(np.asarray(total))
    return results[1], np.abs(results[1] - results[0])


GLOSSY_CASES = (
    (L.WARD, 0.3, 0.3, 0.0),
    (L.WARD, 0.05, 0.05, 0.0),
    (L.WARD, 0.01, 0.01, 0.0),
    (L.WARD, 0.3, 0.05, 0.0),
    (L.PHONG, 0.0, 0.0, 1.0),
    (L.PHONG, 0.0, 0.0, 50.0),
    (L.PHONG, 0.0, 0.0, 320.0),
    (L.PHONG, 0.0, 0.0, 10000.0),
    (L.GGX, 0.5, 0.5, 0.0),
    (L.GGX, 0.05, 0.05, 0.0),
    (L.GGX, 0.5, 0.1, 0.0),
)


@pytest.mark.parametrize("theta_o", THETAS_DEG)
@pytest.mark.parametrize("glossy", GLOSSY_CASES)
def test_glossy_albedo_bounded_and_consistent_with_eval(glossy, theta_o):
    model, ax, ay, n = glossy
    materials = material(model, ax, ay, n, rho_g=(1.0, 1.0, 1.0))
    rho_d = (0.0, 0.0, 0.0)
    wo = direction(theta_o)
    u = np.random.default_rng(seed_of(glossy, theta_o)).random((N_SAMPLES, 3))
    weights, lobe, dirs, pdf_total, _ = sample_many(materials, 0, rho_d, wo, L.ALL_LOBES, u)
    assert np.all(np.isfinite(weights)) and np.all(weights >= 0.0)
    assert set(np.unique(lobe)) <= {0, L.GLOSSY}
    # Per sample: the closed-form weight is f cos / pdf from bsdf_eval, and pdf_total is its pdf.
    ok = lobe == L.GLOSSY
    f_cos = f_cos_many(materials, 0, rho_d, wo, L.ALL_LOBES, np.ascontiguousarray(dirs[ok]))
    eval_pdf = pdf_many(materials, 0, rho_d, wo, L.ALL_LOBES, np.ascontiguousarray(dirs[ok]))
    np.testing.assert_allclose(pdf_total[ok], eval_pdf, rtol=1e-12)
    np.testing.assert_allclose(weights[ok, 0], f_cos[:, 0] / eval_pdf, rtol=1e-8)
    mean, stderr = mc_mean(weights[:, 0])
    assert mean <= 1.0 + 4.0 * stderr, (mean, stderr)
    integral, quad_err = lobe_integral(materials, rho_d, wo, L.GLOSSY, model, ax, ay, n)
    assert abs(mean - integral[0]) < 4.0 * stderr + quad_err[0], (mean, stderr, integral[0], quad_err[0])


@pytest.mark.parametrize("theta_o", THETAS_DEG)
def test_lambert_albedo_is_exactly_rho(theta_o):
    materials = material()
    rho_d = (1.0, 0.5, 0.25)
    u = np.random.default_rng(seed_of("lambert", theta_o)).random((10_000, 3))
    weights, lobe, dirs, pdf_total, is_delta = sample_many(materials, 0, rho_d, direction(theta_o), L.ALL_LOBES, u)
    assert np.all(lobe == L.DIFFUSE) and not np.any(is_delta)
    np.testing.assert_allclose(weights, np.tile(rho_d, (len(u), 1)), rtol=1e-14)
    np.testing.assert_allclose(pdf_total, dirs[:, 2] / math.pi, rtol=1e-12)


@pytest.mark.parametrize("theta_o", THETAS_DEG)
def test_mirror_albedo_is_exactly_rho(theta_o):
    rho_s = (1.0, 0.7, 0.2)
    materials = material(specular_model=L.MIRROR, rho_s=rho_s)
    wo = direction(theta_o)
    u = np.random.default_rng(seed_of("mirror", theta_o)).random((1000, 3))
    weights, lobe, dirs, pdf_total, is_delta = sample_many(materials, 0, (0.0, 0.0, 0.0), wo, L.ALL_LOBES, u)
    assert np.all(lobe == L.SPECULAR) and np.all(is_delta) and np.all(pdf_total == 0.0)
    np.testing.assert_array_equal(weights, np.tile(rho_s, (len(u), 1)))
    np.testing.assert_array_equal(dirs, np.tile((-wo[0], -wo[1], wo[2]), (len(u), 1)))


MIXED_RHO_G = (0.3, 0.45, 0.6)


@functools.lru_cache(maxsize=None)
def mixed_glossy_integral(glossy, theta_o):
    """Quadrature of the glossy lobe's f * cos, shared by the mask variants of one case."""
    model, ax, ay, n = glossy
    materials = material(model, ax, ay, n, rho_g=MIXED_RHO_G)
    return lobe_integral(materials, (0.0, 0.0, 0.0), direction(theta_o), L.GLOSSY, model, ax, ay, n)


def test_diffuse_quadrature_matches_rho_d():
    """The quadrature used for the glossy integrals reproduces the analytic Lambertian albedo."""
    rho_d = (0.3, 0.2, 0.1)
    for theta_o in (10.0, 88.0):
        integral, quad_err = lobe_integral(material(), rho_d, direction(theta_o), L.DIFFUSE, 0, 0.0, 0.0, 0.0)
        np.testing.assert_allclose(integral, rho_d, rtol=1e-4)


MIXED_GLOSSY = ((L.WARD, 0.2, 0.1, 0.0), (L.PHONG, 0.0, 0.0, 40.0), (L.GGX, 0.05, 0.05, 0.0))
MASKS = (L.ALL_LOBES, L.DIFFUSE | L.GLOSSY, L.GLOSSY | L.SPECULAR, L.DIFFUSE)


@pytest.mark.parametrize("mask", MASKS)
@pytest.mark.parametrize("theta_o", (10.0, 70.0, 88.0))
@pytest.mark.parametrize("glossy", MIXED_GLOSSY)
def test_lobe_restricted_estimators_are_unbiased(glossy, theta_o, mask):
    """E[weight * 1(lobe == l)] = integral of f_l cos, per lobe l in mask, per channel (others: 0)."""
    model, ax, ay, n = glossy
    rho_d = (0.3, 0.2, 0.1)
    rho_s = (0.15, 0.2, 0.25)
    materials = material(model, ax, ay, n, rho_g=MIXED_RHO_G, specular_model=L.MIRROR, rho_s=rho_s)
    wo = direction(theta_o)
    u = np.random.default_rng(seed_of(glossy, theta_o, mask)).random((N_SAMPLES, 3))
    weights, lobe, dirs, pdf_total, is_delta = sample_many(materials, 0, rho_d, wo, mask, u)
    non_delta = (lobe != 0) & ~is_delta
    eval_pdf = pdf_many(materials, 0, rho_d, wo, mask, np.ascontiguousarray(dirs[non_delta]))
    np.testing.assert_allclose(pdf_total[non_delta], eval_pdf, rtol=1e-12)  # the same mixture pdf
    assert np.all(pdf_total[is_delta] == 0.0)
    expected = {
        L.DIFFUSE: (np.array(rho_d), np.zeros(3)),  # integral of rho_d / pi * cos
        L.GLOSSY: mixed_glossy_integral(glossy, theta_o),
        L.SPECULAR: (np.array(rho_s), np.zeros(3)),
    }
    for flag, (integral, quad_err) in expected.items():
        mean, stderr = mc_mean(weights * (lobe == flag)[:, None])
        if not mask & flag:
            assert np.all(mean == 0.0)
            continue
        assert np.all(np.abs(mean - integral) < 4.0 * stderr + quad_err + 1e-12), (flag, mean, stderr, integral)


def test_lobe_probabilities():
    materials = material(L.WARD, 0.1, 0.1, 0.0, rho_g=(0.2, 0.2, 0.2), specular_model=L.MIRROR, rho_s=(0.1, 0.1, 0.1))
    rho_d = (0.5, 0.5, 0.5)
    p = bsdf.lobe_probabilities(materials, 0, rho_d, L.ALL_LOBES)
    np.testing.assert_allclose(p, (0.5 / 0.8, 0.2 / 0.8, 0.1 / 0.8), rtol=1e-14)
    np.testing.assert_allclose(bsdf.lobe_probabilities(materials, 0, rho_d, L.GLOSSY | L.SPECULAR), (0, 2 / 3, 1 / 3))
    assert bsdf.lobe_probabilities(materials, 0, (0.0, 0.0, 0.0), L.DIFFUSE) == (0.0, 0.0, 0.0)
    materials[0, L.GLOSSY_MODEL] = 0  # a glossy reflectance without a model is no lobe
    np.testing.assert_allclose(bsdf.lobe_probabilities(materials, 0, rho_d, L.ALL_LOBES), (5 / 6, 0, 1 / 6))
    # no allowed lobe: a failed sample
    wi, wr, wg, wb, pdf_total, lobe, is_delta = bsdf.bsdf_sample(
        materials, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), L.DIFFUSE, 0.5, 0.5, 0.5
    )
    assert (wr, wg, wb, pdf_total, lobe, is_delta) == (0.0, 0.0, 0.0, 0.0, 0, False)


def test_reflection_lobes_vanish_below_the_surface():
    materials = material(L.GGX, 0.3, 0.3, 0.0, rho_g=(0.5, 0.5, 0.5), specular_model=L.MIRROR, rho_s=(0.2, 0.2, 0.2))
    rho_d = (0.3, 0.3, 0.3)
    below = (0.3, 0.0, -math.sqrt(1 - 0.09))
    above = (0.0, 0.6, 0.8)
    assert bsdf.bsdf_eval(materials, 0, rho_d, below, above, L.ALL_LOBES) == (0.0, 0.0, 0.0, 0.0)
    assert bsdf.bsdf_eval(materials, 0, rho_d, above, below, L.ALL_LOBES) == (0.0, 0.0, 0.0, 0.0)
    for u0 in (0.1, 0.5, 0.95):  # each lobe in turn
        result = bsdf.bsdf_sample(materials, 0, rho_d, below, L.ALL_LOBES, u0, 0.3, 0.7)
        assert result[1:4] == (0.0, 0.0, 0.0) and result[5] == 0


def test_glossy_is_high_follows_paper_split():
    rows = [
        (L.WARD, 0.05, 0.05, 0.0, True),
        (L.WARD, 0.0501, 0.0501, 0.0, False),
        (L.WARD, 0.1, 0.025, 0.0, True),  # sqrt(0.1 * 0.025) = 0.05
        (L.PHONG, 0.0, 0.0, 320.0, True),
        (L.PHONG, 0.0, 0.0, 319.0, False),
        (L.GGX, 0.04, 0.04, 0.0, True),
        (L.GGX, 0.5, 0.5, 0.0, False),
        (0, 0.0, 0.0, 0.0, False),
    ]
    for model, ax, ay, n, high in rows:
        assert bsdf.glossy_is_high(material(model, ax, ay, n, rho_g=(0.5, 0.5, 0.5)), 0) == high, (model, ax, ay, n)


# --- smooth dielectric ---------------------------------------------------------------


def fresnel_reference(cos_i, eta):
    """Fresnel from the angles (Born & Wolf form), independent of the implementation's algebra."""
    theta_i = math.acos(cos_i)
    s = math.sin(theta_i) / eta
    if s >= 1.0:
        return 1.0
    theta_t = math.asin(s)
    if theta_i == 0.0:
        return ((eta - 1.0) / (eta + 1.0)) ** 2
    r_s = math.sin(theta_i - theta_t) / math.sin(theta_i + theta_t)
    r_p = math.tan(theta_i - theta_t) / math.tan(theta_i + theta_t)
    return 0.5 * (r_s * r_s + r_p * r_p)


@pytest.mark.parametrize("eta", (1.5, 1.0 / 1.5, 2.4, 1.0 / 1.33))
def test_fresnel_values(eta):
    for cos_i in (1.0, 0.9, 0.6, 0.3, 0.05):
        f, cos_t = specular.fresnel_dielectric(cos_i, eta)
        assert abs(f - fresnel_reference(cos_i, eta)) < 1e-12
        if f < 1.0:  # Snell
            assert abs(math.sqrt(1 - cos_i**2) - eta * math.sqrt(1 - cos_t**2)) < 1e-12
            # reciprocity of transmission: the same F seen from the other side
            assert abs(specular.fresnel_dielectric(cos_t, 1.0 / eta)[0] - f) < 1e-12
    brewster = math.cos(math.atan(eta))
    f_b, cos_t = specular.fresnel_dielectric(brewster, eta)
    r_s = (brewster - eta * cos_t) / (brewster + eta * cos_t)
    assert abs(f_b - 0.5 * r_s * r_s) < 1e-12  # p-polarised reflection vanishes
    assert specular.fresnel_dielectric(0.0, eta)[0] == 1.0
    if eta < 1.0:
        critical = math.sqrt(1.0 - eta * eta)  # cos of the critical angle
        assert specular.fresnel_dielectric(critical * 0.999, eta) == (1.0, 0.0)


@pytest.mark.parametrize("theta_deg", (0.0, 30.0, 60.0, 85.0, 150.0, 170.0, 135.0))
def test_dielectric_sampling(theta_deg):
    """Reflect with probability F (binomial 4-sigma), Snell, weights, energy."""
    ior = 1.5
    tint = (1.0, 0.9, 0.8)
    materials = material(specular_model=L.DIELECTRIC, rho_s=tint, ior=ior)
    wo = direction(theta_deg, 40.0)
    outside = wo[2] > 0.0
    eta = ior if outside else 1.0 / ior
    fresnel = fresnel_reference(abs(wo[2]), eta)
    u = np.random.default_rng(seed_of("dielectric", theta_deg)).random((N_SAMPLES, 3))
    weights, lobe, dirs, pdf_total, is_delta = sample_many(materials, 0, (0.0, 0.0, 0.0), wo, L.ALL_LOBES, u)
    assert np.all(lobe == L.SPECULAR) and np.all(is_delta) and np.all(pdf_total == 0.0)
    reflected = np.sign(dirs[:, 2]) == np.sign(wo[2])
    frac = reflected.mean()
    assert abs(frac - fresnel) <= 4.0 * math.sqrt(max(fresnel * (1 - fresnel), 1e-300) / N_SAMPLES) + 1e-15
    np.testing.assert_allclose(dirs[reflected], np.tile((-wo[0], -wo[1], wo[2]), (reflected.sum(), 1)), atol=1e-15)
    np.testing.assert_allclose(weights[reflected], np.tile(tint, (reflected.sum(), 1)), rtol=1e-15)
    t = dirs[~reflected]
    if len(t):
        np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-14)
        sin_i = math.hypot(wo[0], wo[1])
        np.testing.assert_allclose(eta * np.hypot(t[:, 0], t[:, 1]), sin_i, atol=1e-14)  # Snell
        # refracted direction lies in the plane of incidence, on the far side of the normal
        np.testing.assert_allclose(t[:, 0] * wo[1] - t[:, 1] * wo[0], 0.0, atol=1e-14)
        assert np.all(t[:, 0] * wo[0] + t[:, 1] * wo[1] <= 1e-15)
        np.testing.assert_allclose(weights[~reflected], np.tile(np.array(tint) / eta**2, (len(t), 1)), rtol=1e-14)
    # Energy: undoing the radiance scaling 1/eta^2 every sample carries exactly the tint;
    # with it the mean is F + (1 - F) / eta^2.
    unscaled = weights * np.where(reflected, 1.0, eta**2)[:, None]
    np.testing.assert_allclose(unscaled, np.tile(tint, (N_SAMPLES, 1)), rtol=1e-14)
    mean, stderr = mc_mean(weights[:, 0])
    assert abs(mean - (fresnel + (1 - fresnel) / eta**2)) <= 4.0 * stderr + 1e-15


def test_dielectric_total_internal_reflection():
    ior = 1.5
    materials = material(specular_model=L.DIELECTRIC, rho_s=(1.0, 1.0, 1.0), ior=ior)
    critical = math.degrees(math.asin(1.0 / ior))
    for theta_inside in (critical + 0.01, 60.0, 89.9):
        wo = direction(180.0 - theta_inside, 10.0)  # wo.z < 0: arriving from inside
        for u0 in (0.0, 0.5, 0.999999):
            wi, wr, wg, wb, pdf_total, lobe, is_delta = bsdf.bsdf_sample(
                materials, 0, (0.0, 0.0, 0.0), wo, L.ALL_LOBES, u0, 0.5, 0.5
            )
            assert wi == (-wo[0], -wo[1], wo[2]) and (wr, wg, wb) == (1.0, 1.0, 1.0)
            assert lobe == L.SPECULAR and is_delta
    assert bsdf.bsdf_eval(materials, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), L.ALL_LOBES) == (
        0.0, 0.0, 0.0, 0.0)


# --- extreme parameters ----------------------------------------------------------------


@njit(cache=True)
def extreme_sweep(wos, wis, u, alpha, exponent):
    """Evaluate every lobe function on all (wo, wi) pairs and sample at every (wo, u); returns the
    number of non-finite or negative results."""
    bad = 0
    for a in range(wos.shape[0]):
        wo = (wos[a, 0], wos[a, 1], wos[a, 2])
        for b in range(wis.shape[0]):
            wi = (wis[b, 0], wis[b, 1], wis[b, 2])
            vals = (
                ward.value(alpha, alpha, wo, wi), ward.pdf(alpha, alpha, wo, wi),
                ward.value(alpha, 10.0 * alpha, wo, wi), ward.pdf(alpha, 10.0 * alpha, wo, wi),
                ggx.value(alpha, alpha, wo, wi), ggx.pdf(alpha, alpha, wo, wi),
                phong.value(exponent, wo, wi), phong.pdf(exponent, wo, wi),
            )
            for v in vals:
                if not (math.isfinite(v) and v >= 0.0):
                    bad += 1
        for k in range(u.shape[0]):
            for which in range(3):
                if which == 0:
                    wi, w, p = ward.sample(alpha, alpha, wo, u[k, 0], u[k, 1])
                elif which == 1:
                    wi, w, p = ggx.sample(alpha, alpha, wo, u[k, 0], u[k, 1])
                else:
                    wi, w, p = phong.sample(exponent, wo, u[k, 0], u[k, 1])
                for v in (wi[0], wi[1], wi[2], w, p):
                    if not math.isfinite(v):
                        bad += 1
                if w < 0.0 or p < 0.0:
                    bad += 1
    return bad


def grazing_directions():
    rows = []
    for z in (1.0, 0.5, 1e-3, 1e-8, 1e-12, 1e-300, 0.0, -1e-12):
        r = math.sqrt(max(0.0, 1.0 - z * z))
        for phi in (0.0, 1.0, math.pi, 4.0):
            rows.append((r * math.cos(phi), r * math.sin(phi), z))
    return np.array(rows)


@pytest.mark.parametrize("alpha, exponent", ((1e-6, 1e5), (1e-4, 1e4), (1.0, 1.0)))
def test_extreme_parameters_stay_finite(alpha, exponent):
    dirs = grazing_directions()
    u = np.random.default_rng(7).random((2000, 2))
    u[:4] = ((0.0, 0.0), (0.0, 0.999999), (1.0 - 2**-53, 0.5), (0.5, 1.0 - 2**-53))
    assert extreme_sweep(dirs, dirs, u, alpha, exponent) == 0


@pytest.mark.parametrize("alpha", [1e300, 1e155, 1e100])
def test_a_ward_lobe_of_overflowing_roughness_samples_nothing_and_no_nan(alpha):
    # alpha^2 overflows (or nearly): the sampling density's denominator is 0; a sample must fail
    # cleanly (weight 0), never divide by zero or give NaN (seen once as a ZeroDivisionError
    # inside the megakernel on the hostile corpus's ward-alpha-1e300 scene)
    import math

    from tracer.bsdfs import ward

    wo = (0.3, 0.1, math.sqrt(0.9))
    for u1, u2 in ((0.0, 0.3), (0.5, 0.5), (0.999, 0.9)):
        wi, weight, density = ward.sample(alpha, alpha, wo, u1, u2)
        assert all(math.isfinite(x) for x in (*wi, weight, density))
        assert weight >= 0.0 and density >= 0.0
