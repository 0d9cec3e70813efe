"""The shipped pooled set is what its committed observations give, and it meets the validation
goals on them with every scene held out (metric/README.md, "Validation")."""
from pathlib import Path

import numpy as np
import pytest

from metric import load_params
from metric.pool import read_pool_dir
from metric.pooled import pooled_calibration
from metric.validation import validate

ROOT = Path(__file__).resolve().parents[1]
OBSERVATIONS = ROOT / "assets" / "metric" / "observations"


@pytest.fixture(scope="module")
def data():
    return read_pool_dir(OBSERVATIONS)


def test_shipped_pooled_set_is_the_fit_of_its_observations(data):
    shipped = load_params("pooled")
    refit = pooled_calibration(data).params
    assert shipped.provenance["observations"] == "assets/metric/observations"
    np.testing.assert_allclose(refit.c, shipped.c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(refit.w, shipped.w, rtol=1e-9, atol=1e-12)
    assert shipped.has_h and refit.has_h
    np.testing.assert_allclose(refit.w_h, shipped.w_h, rtol=1e-9, atol=1e-12)


def test_held_out_scene_goals_hold_on_the_shipped_observations(data):
    result = validate(data)
    assert set(result["per_scene"]) == {"office", "kitchen", "cornell-glossy", "cornell"}
    # Every fold was fitted without its scene: its c differs from the all-scene fit's.
    shipped_c = load_params("pooled").c
    for scene, fold in result["folds"].items():
        assert not np.allclose(fold["c"], shipped_c), scene
    goals = result["goals"]
    assert goals["median_rho"]["met"], goals["median_rho"]
    assert goals["no_zero_importance"]["met"], goals["no_zero_importance"]
    assert goals["gradients"]["met"], goals["gradients"]
    # The paper's sets, by the same measure, do worse: the comparison the README quotes.
    assert result["overall"]["paper"]["median_rho"] < result["overall"]["pooled"]["median_rho"]
