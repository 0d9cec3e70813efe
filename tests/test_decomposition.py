"""The decomposition on cornell-glossy (docs/design.md, section 1).

Each dedicated estimator must agree in expectation with the full tracer's
routed class, and D + ID + IG + IS + H with the full tracer's total.  The test
statistic is the image mean over independent seeds, so its standard error is
measured (sample variance over replicates), not assumed; the pass bound is
4 standard errors of a t statistic with 15 degrees of freedom (p ~ 1e-3 per comparison).
"""
import numpy as np
import pytest

from tracer import load_scene
from tracer.integrator import Integrator
from tracer.render import render

SEEDS = range(16)
RES = (64, 64)
SPP = 16


def replicate_means(classification):
    scene = load_scene("cornell-glossy")
    integ = Integrator(scene, classification=classification)
    rows = []
    for seed in SEEDS:
        r = render(scene, "main", spp=SPP, seed=seed, resolution=RES, classification=classification,
                   integrator=integ, routed=True)
        row = {}
        for c in r.components:
            row[("dedicated", c)] = r.image(c).mean(axis=(0, 1))
            row[("routed", c)] = r.routed(c).mean(axis=(0, 1))
        row[("dedicated", "gold")] = r.image("gold").mean(axis=(0, 1))
        row[("routed", "gold")] = r.routed("gold").mean(axis=(0, 1))
        rows.append(row)
    return r, rows


def assert_agree(rows, a, b):
    diff = np.array([row[a] - row[b] for row in rows])  # (seeds, 3)
    mean = diff.mean(axis=0)
    se = diff.std(axis=0, ddof=1) / np.sqrt(len(rows))
    scale = np.array([row[b] for row in rows]).mean(axis=0)
    assert np.all(np.abs(mean) <= 4.0 * se + 1e-12 * np.abs(scale)), (a, b, mean, se, scale)
    return mean, se


@pytest.fixture(scope="module")
def pure():
    return replicate_means("pure")


def test_cornell_glossy_has_every_component(pure):
    result, _ = pure
    assert result.components == ("D", "ID", "IG", "IS", "H")


@pytest.mark.parametrize("component", ["D", "ID", "IG", "IS"])
def test_dedicated_estimator_agrees_with_routed_class(pure, component):
    _, rows = pure
    assert_agree(rows, ("dedicated", component), ("routed", component))
    # The comparison has power: the component is far from zero relative to its error.
    vals = np.array([row[("routed", component)] for row in rows])
    assert np.all(vals.mean(axis=0) > 10 * vals.std(axis=0, ddof=1) / np.sqrt(len(rows)))


def test_sum_of_components_equals_full_tracer_total(pure):
    """gold = D + ID + IG + IS + H (H from the full tracer) equals its total."""
    _, rows = pure
    assert_agree(rows, ("dedicated", "gold"), ("routed", "gold"))


def test_hybrid_is_small_but_present(pure):
    _, rows = pure
    h = np.array([row[("routed", "H")] for row in rows]).mean(axis=0)
    gold = np.array([row[("routed", "gold")] for row in rows]).mean(axis=0)
    assert np.all(h > 0)
    assert np.all(h < 0.5 * gold)


def test_first_lobe_mode_has_no_hybrid_and_agrees():
    result, rows = replicate_means("first-lobe")
    assert "H" not in result.components
    assert "H" not in result.films["full"].names
    np.testing.assert_array_equal(result.image("H"), 0.0)
    np.testing.assert_array_equal(result.image("gold"), result.image("silver"))
    for c in ("D", "ID", "IG", "IS"):
        assert_agree(rows, ("dedicated", c), ("routed", c))
    assert_agree(rows, ("dedicated", "gold"), ("routed", "gold"))
