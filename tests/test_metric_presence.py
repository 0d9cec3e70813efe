"""A component whose lobe no visible pixel has gets importance 0, and a
clamped importance counts as extrapolation."""
import numpy as np
import pytest

from metric import Indicators, IndicatorSmoother, evaluate, gbuffer_indicators, image_reflectivities
from metric.indicators import EMPTY_VIEW, lobe_counts, pixel_reflectivities


def diffuse_only_gbuffer(h=4, w=5):
    rho = {k: np.zeros((h, w, 3)) for k in ("rho_d", "rho_hg", "rho_lg", "rho_s")}
    rho["rho_d"][:] = [0.7, 0.5, 0.4]
    rho["material_id"] = np.zeros((h, w), np.int32)
    return rho


def test_diffuse_only_view_gives_ig_and_is_no_importance():
    # The diffuse-only Cornell box: x_d = 1, office set.  Eq 12 says IG 21.65, IS 6.64 there.
    x = gbuffer_indicators(diffuse_only_gbuffer())
    assert x.as_array().tolist() == [1.0, 0.0, 0.0, 0.0]
    assert x.lobes == (True, False, False, False) and x.present() == (True, False, False)
    res = evaluate(x, "office")
    assert res.importance_raw[1] == pytest.approx(21.6521) and res.importance_raw[2] == pytest.approx(6.635)
    assert res.importance.tolist() == [0.0, 0.0, 0.0]
    assert res.gradient[1:].tolist() == [[0.0] * 3] * 2
    assert "absent:IG" in res.flags and "absent:IS" in res.flags and "absent:ID" not in res.flags
    # ID is present and eq 12 gives it -12: clamped, and that is extrapolation.
    assert "importance_clamped:ID" in res.flags and res.extrapolated
    q = res.composite_qualities(a_i=1.5)
    assert set(q.values()) == {1.5}


@pytest.mark.parametrize("method", [image_reflectivities, pixel_reflectivities, lobe_counts])
def test_presence_is_measured_on_rgb_not_on_the_weighted_indicator(method):
    # A blue mirror under colour weights that ignore blue: x_s = 0 but the lobe is there,
    # so IS is not forced to 0; a missing glossy lobe still is.
    gb = diffuse_only_gbuffer()
    gb["rho_s"][:, 0] = [0.0, 0.0, 0.3]
    x = method(gb["rho_d"], gb["rho_hg"], gb["rho_lg"], gb["rho_s"], colour_weights=[0.5, 0.5, 0.0])
    assert x.x_s == 0.0 and x.lobes == (True, False, False, True)
    assert x.present() == (True, False, True)
    # A mask or zero weight hides the mirror column: then it is absent.
    mask = np.ones((4, 5), bool)
    mask[:, 0] = False
    hidden = method(gb["rho_d"], gb["rho_hg"], gb["rho_lg"], gb["rho_s"], mask=mask)
    assert hidden.lobes == (True, False, False, False)


def test_typed_values_derive_presence_from_the_values():
    x = Indicators.from_values(0.8, 0.0, 0.2)
    assert x.lobes is None and x.present() == (True, True, False)
    res = evaluate(x, "office")
    assert res.importance[2] == 0.0 and "absent:IS" in res.flags
    assert "importance_clamped:IS" not in res.flags and not res.extrapolated
    assert evaluate(Indicators.from_values(0.0, 0.3, 0.7), "kitchen").importance[0] == 0.0
    assert EMPTY_VIEW.present() == (False, False, False)
    empty = evaluate(EMPTY_VIEW, "office")
    assert empty.flags == ["empty_view", "absent:ID", "absent:IG", "absent:IS"] and not empty.extrapolated


def test_clamped_importance_counts_as_extrapolation():
    # Inside the office set's fitted region (r2_hat in [0, 1], x_hg = 0), yet eq 12 < 0 for ID.
    res = evaluate(Indicators.from_values(0.74, 0.0, 0.25), "office")
    assert 0 < res.r2_raw < 1
    assert res.flags == ["importance_clamped:ID"]
    assert res.extrapolated


def test_smoother_carries_the_latest_frames_lobes():
    glossy = gbuffer_indicators({**diffuse_only_gbuffer(), "rho_lg": np.full((4, 5, 3), 0.2)})
    plain = gbuffer_indicators(diffuse_only_gbuffer())
    s = IndicatorSmoother(0.25)
    s.update(glossy, 0.0)
    v = s.update(plain, 1 / 30)
    assert v.x_lg > 0  # the average still remembers the glossy frame ...
    assert v.present() == (True, False, False)  # ... but the current image has no IG
    assert evaluate(v, "kitchen").importance[1] == 0.0
