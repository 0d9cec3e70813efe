"""Analytic cases for the integrator: furnace boxes, direct emission, mirrors."""
import numpy as np
import pytest

from scene_builders import box_inward, furnace_box, make_scene, material, quad
from tracer import lobes as L
from tracer.render import render
from tracer.scene import View


def image_mean_and_se(result, name):
    """Mean over pixels and channels, and its standard error from the per-pixel variances."""
    img = result.image(name)
    var = result.mean_variance(name)
    n = img.size
    return img.mean(), np.sqrt(var.sum()) / n


@pytest.mark.parametrize("albedo,emission", [(0.5, 0.5), (0.8, 0.1)])
def test_furnace_matches_truncated_series(albedo, emission):
    """Closed diffuse box: L = E * sum_{i=0}^{k} a^i with k = 1 + max_bounces scattering vertices."""
    scene = furnace_box(albedo, emission, res=16)
    for max_bounces in (0, 2, 4):
        res = render(scene, "main", spp=32, max_bounces=max_bounces, seed=3, replicated=True)
        expected = emission * sum(albedo**i for i in range(max_bounces + 2))
        total = 0.0
        se2 = 0.0
        for c in res.components:
            m, se = image_mean_and_se(res, c)
            total += m
            se2 += se * se
        assert res.components == ("D", "ID")
        assert abs(total - expected) < 4.0 * np.sqrt(se2) + 1e-12, (max_bounces, total, expected)
        # Direct part is exactly E + a E (emission seen plus one bounce), up to noise.
        m, se = image_mean_and_se(res, "D")
        assert abs(m - emission * (1 + albedo)) < 4.0 * se + 1e-12


def test_furnace_unlimited_depth_with_roulette():
    """With a deep cutoff Russian roulette keeps the estimate unbiased: L = E / (1 - a)."""
    scene = furnace_box(0.5, 0.5, res=16)
    res = render(scene, "main", spp=64, max_bounces=60, seed=1, replicated=True)
    m_d, se_d = image_mean_and_se(res, "D")
    m_i, se_i = image_mean_and_se(res, "ID")
    total = m_d + m_i
    expected = 0.5 * (1.0 - 0.5**62) / 0.5
    assert abs(total - expected) < 4.0 * np.hypot(se_d, se_i)


@pytest.mark.parametrize("max_bounces", [200, 1000, 3000])
def test_deep_furnace_of_high_albedo_samples_its_tail(max_bounces):
    """Albedo 0.999 at depth: L = E * sum_{i=0}^{k} a^i (183.0, 633.0 and 950.4 for E = 1).

    Roulette must let paths live as long as their throughput holds: with survival capped
    below 1 per vertex, paths past a few hundred vertices are never sampled, every sample
    sees the same truncated sum and the standard error claims a certainty it lacks.  Each of
    8 seeds is scored by its own reported standard error, and the 8 together by theirs.  The
    box is grey, so one channel is scored (the three are the same samples), and the error is
    the per-sample one (16 samples a pixel), steadier than two replicas' difference.
    """
    a = 0.999
    scene = furnace_box(a, 1.0, res=4)
    expected = (1.0 - a ** (max_bounces + 2)) / (1.0 - a)
    means, ses = [], []
    for seed in range(8):
        res = render(scene, "main", spp=16, max_bounces=max_bounces, seed=seed)
        means.append(sum(res.image(c)[..., 0].mean() for c in res.components))
        var = sum(res.mean_variance(c)[..., 0].sum() for c in res.components)
        ses.append(np.sqrt(var) / 16)
    means, ses = np.array(means), np.array(ses)
    assert np.all(ses > 0)
    z = (means - expected) / ses
    # 8 single-seed z and the pooled one: two-sided, 1e-3 family-wise (Bonferroni over 9).
    bound = 4.0
    assert np.max(np.abs(z)) < bound, (z, means, expected)
    pooled = (means.mean() - expected) / (np.sqrt((ses ** 2).sum()) / len(ses))
    assert abs(pooled) < bound, (pooled, means.mean(), expected)


def test_white_furnace_lambert_albedo_one():
    """Albedo 1 conserves energy: each scattering vertex adds E, so L = E * (k + 1)."""
    scene = furnace_box(1.0, 0.25, res=16)
    res = render(scene, "main", spp=32, max_bounces=2, seed=0, replicated=True)
    m_d, se_d = image_mean_and_se(res, "D")
    m_i, se_i = image_mean_and_se(res, "ID")
    assert abs(m_d - 0.25 * 2) < 4 * se_d
    assert abs(m_d + m_i - 0.25 * 4) < 4 * np.hypot(se_d, se_i)


def _mirror_furnace(model, **kw):
    mats = [material(emit=(0.25,) * 3, two_sided=True, **kw)]
    tris = box_inward((-1, -1, -1), (1, 1, 1))
    view = View("main", np.zeros(3), np.array([0.2, 0.1, 1.0]), np.array([0.0, 1.0, 0.0]), 60.0, 8, 8)
    return make_scene(tris, mats, [0] * len(tris), {"main": view})


def test_white_furnace_mirror_albedo_one_is_exact():
    scene = _mirror_furnace("mirror", rho_s=(1, 1, 1), specular=L.MIRROR)
    # Two bounces keep every vertex before roulette starts, so each path is exactly E * 4.
    res = render(scene, "main", spp=2, max_bounces=2, seed=0)
    assert res.components == ("D", "IS")
    np.testing.assert_allclose(res.image("gold"), 0.25 * 4, rtol=1e-9)


@pytest.mark.parametrize("glossy,kw", [(L.WARD, dict(alpha=0.2)), (L.PHONG, dict(n=50.0)),
                                       (L.GGX, dict(alpha=0.3))])
def test_white_furnace_glossy_albedo_one_does_not_gain_energy(glossy, kw):
    """A glossy lobe with rho_g = 1 may lose energy (bounded albedo) but never gain it."""
    scene = _mirror_furnace("glossy", rho_g=(1, 1, 1), glossy=glossy, **kw)
    res = render(scene, "main", spp=16, max_bounces=3, seed=0, replicated=True)
    m, se = image_mean_and_se(res, "gold")
    assert m <= 0.25 * 5 + 4 * se
    assert m > 0.25 * 2  # and is not absurdly dark: at least emission + most of one bounce
    for c in res.components:
        assert np.all(np.isfinite(res.image(c)))


def test_emitter_seen_directly_and_through_a_mirror():
    """Camera looks at a mirror that faces an emitter: the reflection L S E has one scattering
    vertex, so it is direct light (docs/design.md, section 1): D = rho_s * Le exactly, IS = 0."""
    le = np.array([2.0, 1.0, 0.5])
    mats = [material(rho_s=(0.8, 0.8, 0.8), specular=L.MIRROR), material(emit=le)]
    # Mirror in the plane z = 0 facing +z; an emitter quad at z = 2 facing -z.
    tris = quad((-5, -5, 0), (10, 0, 0), (0, 10, 0)) + quad((-50, -50, 2), (0, 100, 0), (100, 0, 0))
    view = View("main", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                30.0, 6, 6)
    scene = make_scene(tris, mats, [0, 0, 1, 1], {"main": view})
    res = render(scene, "main", spp=4, seed=0)
    np.testing.assert_allclose(res.image("D"), np.broadcast_to(0.8 * le, (6, 6, 3)), rtol=1e-12)
    np.testing.assert_array_equal(res.image("IS"), 0.0)
    # Seen directly (looking up at the emitter) the emission is all D.
    up = View("up", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 3.0]), np.array([0.0, 1.0, 0.0]), 30.0, 4, 4)
    res = render(scene, up, spp=2, seed=0)
    np.testing.assert_allclose(res.image("D"), np.broadcast_to(le, (4, 4, 3)), rtol=1e-12)
