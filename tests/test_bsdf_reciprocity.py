"""Reciprocity of every reflection model, and eval/pdf consistency:
f(wo, wi) == f(wi, wo); the pdf integrates to at most 1; pdf > 0 wherever f > 0."""
import math
import os
import sys

import numpy as np
import pytest
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))
from chi2 import integrate_half_vector, integrate_sphere  # noqa: E402

from tracer import bsdf  # noqa: E402
from tracer import lobes as L  # noqa: E402

MODELS = (
    (0, 0.0, 0.0, 0.0),
    (L.WARD, 0.3, 0.3, 0.0),
    (L.WARD, 0.05, 0.05, 0.0),
    (L.WARD, 0.3, 0.05, 0.0),
    (L.PHONG, 0.0, 0.0, 1.0),
    (L.PHONG, 0.0, 0.0, 320.0),
    (L.GGX, 0.5, 0.5, 0.0),
    (L.GGX, 0.05, 0.05, 0.0),
    (L.GGX, 0.5, 0.1, 0.0),
)


def material(model, ax, ay, n):
    materials = np.zeros((1, L.N_COLS))
    materials[0, L.RHO_G : L.RHO_G + 3] = (0.5, 0.4, 0.3)
    materials[0, L.GLOSSY_MODEL] = model
    materials[0, L.ALPHA_X] = ax
    materials[0, L.ALPHA_Y] = ay
    materials[0, L.PHONG_N] = n
    materials[0, L.TEX_D] = -1.0
    return materials


@njit(cache=True)
def eval_pairs(materials, rho_d, mask, wo, wi):
    """(K, 4): bsdf_eval at (wo[k], wi[k])."""
    out = np.zeros((wo.shape[0], 4))
    for k in range(wo.shape[0]):
        r = bsdf.bsdf_eval(
            materials, 0, rho_d, (wo[k, 0], wo[k, 1], wo[k, 2]), (wi[k, 0], wi[k, 1], wi[k, 2]), mask
        )
        out[k, 0] = r[0]
        out[k, 1] = r[1]
        out[k, 2] = r[2]
        out[k, 3] = r[3]
    return out


def random_upper(rng, count, near_specular_of=None, spread=0.0):
    """Random directions above the surface; optionally perturbed mirror images of given ones."""
    if near_specular_of is None:
        v = rng.normal(size=(count, 3))
    else:
        v = near_specular_of * np.array([-1.0, -1.0, 1.0]) + spread * rng.normal(size=(count, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1)[:, None]


@pytest.mark.parametrize("glossy", MODELS)
def test_reciprocity(glossy):
    materials = material(*glossy)
    rho_d = (0.2, 0.3, 0.1)
    rng = np.random.default_rng(11)
    wo = random_upper(rng, 20000)
    # half the pairs near the mirror configuration, where narrow lobes are non-zero
    model, ax, ay, n = glossy
    spread = 1.0 / math.sqrt(n) if model == L.PHONG else max(ax, ay, 0.01)
    wi = np.concatenate([random_upper(rng, 10000), random_upper(rng, 10000, wo[10000:], spread)])
    forward = eval_pairs(materials, rho_d, L.ALL_LOBES, wo, wi)
    backward = eval_pairs(materials, rho_d, L.ALL_LOBES, wi, wo)
    assert np.all(np.isfinite(forward))
    if model != 0:  # the pairs must exercise the glossy lobe, not only the diffuse constant
        assert np.count_nonzero(forward[:, 1] > 1.5 * rho_d[1] / math.pi) > 1000
    np.testing.assert_allclose(forward[:, :3], backward[:, :3], rtol=1e-10, atol=0.0)
    # pdf > 0 wherever f > 0 (the sampler can generate every direction that carries energy)
    assert np.all(forward[np.any(forward[:, :3] > 0.0, axis=1), 3] > 0.0)


@pytest.mark.parametrize("theta_o", (0.0, 60.0, 89.0))
@pytest.mark.parametrize("glossy", MODELS[1:])
def test_pdf_integrates_to_at_most_one(glossy, theta_o):
    """The pdf of the glossy lobe alone integrates to <= 1 (= 1 minus the mass of samples that
    fall below the surface), and with the diffuse lobe added the mixture's total is
    p_d + p_g * (glossy total)."""
    model, ax, ay, n = glossy
    materials = material(*glossy)
    t = math.radians(theta_o)
    wo = (math.sin(t), 0.0, math.cos(t))
    totals = []
    for mask, rho_d in ((L.GLOSSY, (0.0, 0.0, 0.0)), (L.DIFFUSE | L.GLOSSY, (0.4, 0.4, 0.4))):
        def density(d, mask=mask, rho_d=rho_d):
            wo_rep = np.ascontiguousarray(np.broadcast_to(np.array(wo), d.shape))
            return eval_pairs(materials, rho_d, mask, wo_rep, d)[:, 3]

        if model == L.PHONG:
            scale = min(1.0, 2.0 / math.sqrt(n))
            totals.append(integrate_sphere(density, (-wo[0], -wo[1], wo[2]), scale))
        else:
            totals.append(integrate_half_vector(wo, density, math.sqrt(ax * ay)))
    glossy_total, mixed_total = totals
    # quadrature error: below 1e-4 here (checked against grids twice as fine)
    assert 0.0 < glossy_total <= 1.0 + 1e-4
    p_d, p_g, _ = bsdf.lobe_probabilities(materials, 0, (0.4, 0.4, 0.4), L.ALL_LOBES)
    assert abs(mixed_total - (p_d + p_g * glossy_total)) < 2e-4
