"""Chi-square goodness of fit: each lobe's sampler against its own pdf, and the material-level
bsdf_sample against bsdf_eval's pdf (see tests/chi2.py for the binning and the significance)."""
import math
import os
import sys

import numpy as np
import pytest
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))
from bsdf_helpers import direction, pdf_many, seed_of  # noqa: E402
from chi2 import P_MIN, chi2_test, chi2_test_half_vector  # noqa: E402

from tracer import bsdf  # noqa: E402
from tracer import lobes as L  # noqa: E402
from tracer.bsdfs import ggx, lambert, phong, ward  # noqa: E402

N_SAMPLES = 300_000
LAMBERT_ID, WARD_ID, PHONG_ID, GGX_ID = 0, 1, 2, 3
THETAS_DEG = (0.0, 45.0, 80.0, 89.0)


@njit(cache=True)
def sample_lobe(model, ax, ay, n, wo, u):
    count = u.shape[0]
    dirs = np.zeros((count, 3))
    failed = np.zeros(count, np.bool_)
    for k in range(count):
        if model == LAMBERT_ID:
            wi, w, p = lambert.sample(wo, u[k, 0], u[k, 1])
        elif model == WARD_ID:
            wi, w, p = ward.sample(ax, ay, wo, u[k, 0], u[k, 1])
        elif model == PHONG_ID:
            wi, w, p = phong.sample(n, wo, u[k, 0], u[k, 1])
        else:
            wi, w, p = ggx.sample(ax, ay, wo, u[k, 0], u[k, 1])
        dirs[k, 0] = wi[0]
        dirs[k, 1] = wi[1]
        dirs[k, 2] = wi[2]
        failed[k] = not (w > 0.0 and p > 0.0)
    return dirs, failed


@njit(cache=True)
def pdf_lobe(model, ax, ay, n, wo, dirs):
    out = np.zeros(dirs.shape[0])
    for k in range(dirs.shape[0]):
        wi = (dirs[k, 0], dirs[k, 1], dirs[k, 2])
        if model == LAMBERT_ID:
            out[k] = lambert.pdf(wo, wi)
        elif model == WARD_ID:
            out[k] = ward.pdf(ax, ay, wo, wi)
        elif model == PHONG_ID:
            out[k] = phong.pdf(n, wo, wi)
        else:
            out[k] = ggx.pdf(ax, ay, wo, wi)
    return out


@njit(cache=True)
def sample_material(materials, m, rho_d, wo, mask, u):
    count = u.shape[0]
    dirs = np.zeros((count, 3))
    failed = np.zeros(count, np.bool_)
    for k in range(count):
        wi, wr, wg, wb, pdf_total, lobe, is_delta = bsdf.bsdf_sample(
            materials, m, rho_d, wo, mask, u[k, 0], u[k, 1], u[k, 2]
        )
        dirs[k, 0] = wi[0]
        dirs[k, 1] = wi[1]
        dirs[k, 2] = wi[2]
        failed[k] = lobe == 0 or is_delta
    return dirs, failed


def mirror(wo):
    return (-wo[0], -wo[1], wo[2])


def run_lobe(model, ax, ay, n, wo, seed, pdf_params=None, axis=None, theta_scale=None):
    """Microfacet lobes (Ward, GGX) are binned by half vector, the others by wi about ``axis``
    (default: the mirror direction)."""
    u = np.random.default_rng(seed).random((N_SAMPLES, 2))
    dirs, failed = sample_lobe(model, ax, ay, n, wo, u)
    pax, pay, pn = pdf_params if pdf_params is not None else (ax, ay, n)

    def density(d):
        return pdf_lobe(model, pax, pay, pn, wo, d)

    if model in (WARD_ID, GGX_ID):
        return chi2_test_half_vector(wo, dirs, failed, density, theta_scale=theta_scale)
    return chi2_test(dirs, failed, density, axis=axis if axis is not None else mirror(wo), theta_scale=theta_scale)


@pytest.mark.parametrize("theta_o", (0.0, 60.0, 89.0))
def test_lambert(theta_o):
    wo = direction(theta_o, 20.0)
    result = run_lobe(LAMBERT_ID, 0.0, 0.0, 0.0, wo, seed=seed_of("lambert", theta_o), axis=(0.0, 0.0, 1.0))
    assert result.p_value > P_MIN, str(result)
    assert result.failed_fraction == 0.0


WARD_ALPHAS = ((0.3, 0.3), (0.05, 0.05), (0.01, 0.01), (0.3, 0.05))


@pytest.mark.parametrize("theta_o", THETAS_DEG)
@pytest.mark.parametrize("alphas", WARD_ALPHAS)
def test_ward(alphas, theta_o):
    ax, ay = alphas
    wo = direction(theta_o, 30.0)
    result = run_lobe(WARD_ID, ax, ay, 0.0, wo, seed=seed_of("ward", alphas, theta_o), theta_scale=math.sqrt(ax * ay))
    assert result.p_value > P_MIN, str(result)


@pytest.mark.parametrize("theta_o", THETAS_DEG)
@pytest.mark.parametrize("exponent", (1.0, 50.0, 320.0, 10000.0))
def test_phong(exponent, theta_o):
    wo = direction(theta_o, 30.0)
    result = run_lobe(PHONG_ID, 0.0, 0.0, exponent, wo, seed=seed_of("phong", exponent, theta_o), theta_scale=min(1.0, 2.0 / math.sqrt(exponent)))
    assert result.p_value > P_MIN, str(result)


@pytest.mark.parametrize("theta_o", THETAS_DEG)
@pytest.mark.parametrize("alphas", ((0.5, 0.5), (0.05, 0.05), (0.5, 0.1)))
def test_ggx(alphas, theta_o):
    ax, ay = alphas
    wo = direction(theta_o, 30.0)
    result = run_lobe(GGX_ID, ax, ay, 0.0, wo, seed=seed_of("ggx", alphas, theta_o), theta_scale=math.sqrt(ax * ay))
    assert result.p_value > P_MIN, str(result)


# Negative controls: the same binning must reject a pdf that is a few percent off,
# otherwise the tests above could not fail.
@pytest.mark.parametrize(
    "model, sampled, pdf_params, theta_o",
    (
        (WARD_ID, (0.05, 0.05, 0.0), (0.0525, 0.0525, 0.0), 45.0),
        (WARD_ID, (0.01, 0.01, 0.0), (0.0105, 0.0105, 0.0), 89.0),
        (PHONG_ID, (0.0, 0.0, 10000.0), (0.0, 0.0, 10500.0), 80.0),
        (GGX_ID, (0.5, 0.5, 0.0), (0.52, 0.52, 0.0), 45.0),
        (GGX_ID, (0.5, 0.1, 0.0), (0.1, 0.5, 0.0), 45.0),
    ),
)
def test_chi2_rejects_wrong_pdf(model, sampled, pdf_params, theta_o):
    ax, ay, n = sampled
    wo = direction(theta_o, 30.0)
    scale = min(1.0, 2.0 / math.sqrt(n)) if model == PHONG_ID else math.sqrt(ax * ay)
    result = run_lobe(model, ax, ay, n, wo, seed=seed_of(model, sampled, pdf_params, theta_o), pdf_params=pdf_params, theta_scale=scale)
    assert result.p_value < P_MIN, str(result)


def mixed_material(glossy_model, alpha_x=0.2, alpha_y=0.2, exponent=30.0, rho_g=0.4, rho_s=0.0):
    materials = np.zeros((1, L.N_COLS))
    materials[0, L.RHO_G : L.RHO_G + 3] = (rho_g, 0.8 * rho_g, 0.5 * rho_g)
    materials[0, L.GLOSSY_MODEL] = glossy_model
    materials[0, L.ALPHA_X] = alpha_x
    materials[0, L.ALPHA_Y] = alpha_y
    materials[0, L.PHONG_N] = exponent
    if rho_s > 0.0:
        materials[0, L.RHO_S : L.RHO_S + 3] = rho_s
        materials[0, L.SPECULAR_MODEL] = L.MIRROR
    materials[0, L.TEX_D] = -1.0
    return materials


MIXED = (
    (L.WARD, 0.2, 0.2, 0.0),
    (L.WARD, 0.05, 0.02, 0.0),
    (L.PHONG, 0.0, 0.0, 30.0),
    (L.GGX, 0.3, 0.3, 0.0),
)


@pytest.mark.parametrize("mask", (L.ALL_LOBES, L.GLOSSY, L.DIFFUSE | L.SPECULAR))
@pytest.mark.parametrize("theta_o", (0.0, 60.0, 85.0))
@pytest.mark.parametrize("glossy", MIXED)
def test_material_sample_matches_eval_pdf(glossy, theta_o, mask):
    """bsdf_sample's non-delta directions follow bsdf_eval's pdf (mirror samples count as 'failed':
    the pdf leaves out exactly their probability p_s)."""
    model, ax, ay, n = glossy
    materials = mixed_material(model, ax, ay, n, rho_s=0.2)
    rho_d = (0.3, 0.35, 0.4)
    wo = direction(theta_o, 30.0)
    u = np.random.default_rng(seed_of(glossy, theta_o, mask)).random((N_SAMPLES, 3))
    dirs, failed = sample_material(materials, 0, rho_d, wo, mask, u)

    def density(d):
        return pdf_many(materials, 0, rho_d, wo, mask, d)

    if model == L.PHONG:
        result = chi2_test(dirs, failed, density, axis=mirror(wo), theta_scale=min(1.0, 2.0 / math.sqrt(n)))
    else:
        result = chi2_test_half_vector(wo, dirs, failed, density, theta_scale=math.sqrt(ax * ay))
    assert result.p_value > P_MIN, str(result)
