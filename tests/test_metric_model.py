"""Eqs 10-14, the Appendix B parameter files, the stability clamps and the smoother."""
import math
from functools import partial

import numpy as np
import pytest

from metric import Indicators, IndicatorSmoother, MetricInputError, evaluate, load_params
from metric.model import COMPOSITES, estimate_r2, importance_eq10, importance_eq11, importance_eq12, quality
from metric.params import PARAMS_DIR, params_from_dict, params_to_toml, save_params
from metric.response import f1, f2, f3

OFFICE_C = [6.07, -5.26, -8.52, -4.74]


def test_appendix_b_sets_load_with_the_printed_numbers():
    office = load_params("office")
    kitchen = load_params("kitchen")
    assert office.c.tolist() == OFFICE_C and kitchen.c.tolist() == OFFICE_C
    assert office.w[0].tolist() == [-3097.21, 2566.22, 3206.90, 0.0, 2911.57]
    assert office.w[2].tolist() == [1730.64, -1446.58, -1789.08, 0.0, -1630.97]
    assert kitchen.w[1].tolist() == [-12.12, 11.20, 13.28, 21.64, 6.37]
    assert office.indicator == "image" and office.model == "eq12"
    assert office.fitted_region["x_hg"] == (0.0, 0.0)
    assert load_params(PARAMS_DIR / "office.toml").w.tolist() == office.w.tolist()


def test_eq12_by_hand_office():
    x = Indicators.from_values(0.8, 0.0, 0.2)
    r2 = 6.07 - 5.26 * 0.8 - 4.74 * 0.2
    a_id = -3097.21 + (1 - r2) * 2566.22 + r2 * (3206.90 * 0.8 + 2911.57 * 0.2)
    result = evaluate(x, "office")
    assert result.r2 == pytest.approx(r2, rel=1e-14)
    assert result.importance[0] == pytest.approx(a_id, rel=1e-9)
    assert 0 < result.importance[0] < 1  # an importance of a few tenths, from weights of thousands
    assert np.all(np.isfinite(result.importance))


@pytest.mark.parametrize("params", ["office", "kitchen"])
def test_gradient_matches_central_differences(params):
    p = load_params(params)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.dirichlet(np.ones(4))[:3]
        r2_of = lambda v: estimate_r2(v, p.c)
        raw = lambda v: importance_eq12(v, r2_of(v), p.w)
        result = evaluate(Indicators.from_values(*x), p)
        h = 1e-6
        numeric = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            numeric[:, k] = (raw(x + e) - raw(x - e)) / (2 * h)
        # Eq 12 with eq 13 inside is quadratic in x, so central differences are exact
        # up to rounding: |a| * eps / h with |a| up to ~1e4 gives ~1e-6.
        assert np.allclose(result.gradient_unclamped, numeric, rtol=1e-7, atol=1e-5)


def test_clamps_and_flags():
    # r2 far above 1: x_d small, r2_hat = 6.07 - 0.526 - ... > 1.
    res = evaluate(Indicators.from_values(0.1, 0.0, 0.1), "office")
    assert res.r2_raw > 1 and res.r2 == 1.0 and "r2_above_1" in res.flags and res.extrapolated
    # With r2 clamped its slope is zero: the effective gradient is r2 * w_k where importance > 0.
    p = load_params("office")
    for j in range(3):
        if res.importance_raw[j] > 0:
            assert res.gradient[j] == pytest.approx(p.w[j, 2:])
        else:
            assert np.all(res.gradient[j] == 0) and res.importance[j] == 0
    below = evaluate(Indicators.from_values(0.0, 1.0, 0.0), "kitchen")
    assert below.r2_raw < 0 and below.r2 == 0.0 and "r2_below_0" in below.flags
    assert np.all(below.importance >= 0)
    hg = evaluate(Indicators.from_values(0.9, 0.05, 0.05), "office")
    assert "outside_fitted:x_hg" in hg.flags
    inside = evaluate(Indicators.from_values(0.8, 0.0, 0.2), "office")
    assert not inside.extrapolated


def test_empty_view_is_defined():
    from metric.indicators import EMPTY_VIEW

    for name in ("office", "kitchen"):
        res = evaluate(EMPTY_VIEW, name)
        assert res.importance.tolist() == [0, 0, 0] and "empty_view" in res.flags
        assert all(math.isfinite(v) for v in res.composite_qualities().values())
        assert res.composite_qualities(a_i=2.0)["gold"] == 2.0


def test_all_indicator_corners_give_finite_results():
    for params in ("office", "kitchen"):
        for x in np.eye(4):
            res = evaluate(Indicators(*x, False), params)
            assert np.all(np.isfinite(res.importance)) and np.all(res.importance >= 0)
            assert 0 <= res.r2 <= 1 and np.all(np.isfinite(res.gradient))


def test_eq11_and_eq10():
    w = np.array([[1.0, 9.0, 2.0, 3.0, 4.0]] * 3)
    assert importance_eq11([0.1, 0.2, 0.3], w) == pytest.approx([1 + 0.2 + 0.6 + 1.2] * 3)
    w10 = np.array([[0.5, 1.0, 2.0, 3.0]] * 3)
    lin = partial(f1, b1=0.0, b2=1.0)
    assert importance_eq10(0.5, 0.3, 0.2, w10, lin) == pytest.approx([0.5 + 0.5 + 0.6 + 0.6] * 3)
    p = load_params("kitchen")
    p.model = "eq11"
    res = evaluate(Indicators.from_values(0.5, 0.2, 0.2), p)
    assert res.gradient_unclamped == pytest.approx(p.w[:, 2:])


def test_quality_eq14():
    imp = np.array([0.6, 0.2, 0.1])
    assert quality(imp, [1, 0, 1], a_i=0.5) == pytest.approx(1.2)
    assert quality(imp, [0.5, 0.25, 0.0]) == pytest.approx(0.35)
    for bad in ([1.2, 0, 0], [0, -0.1, 0], [0, 0], [np.nan, 0, 0]):
        with pytest.raises(MetricInputError, match="inclusion"):
            quality(imp, bad)
    res = evaluate(Indicators.from_values(0.8, 0.0, 0.2), "office")
    q = res.composite_qualities()
    assert list(q) == list(COMPOSITES) and len(q) == 9
    assert q["gold"] == q["D+ID+IG+IS"] and q["D"] == 0.0


def test_response_functions():
    x = np.linspace(0, 1, 101)
    assert f1(x, 1.0, 2.0) == pytest.approx(1 + 2 * x)
    y2 = f2(x, 1.0, 0.01, 0.0)
    assert np.all(np.isfinite(y2)) and np.all(np.diff(y2) >= 0) and np.all(y2 <= 1.0)
    y3 = f3(x, 2.0, half=0.4, steepness=3.0)
    assert f3(0.0) == 0.0 and np.all(np.diff(y3) >= 0)
    assert f3(0.4, 2.0, half=0.4, steepness=3.0) == pytest.approx(1.0)
    slope = np.diff(y3)
    assert slope[0] < slope[30] and slope[-1] < slope[30]  # s-shape: flat foot, saturating top
    assert f3(1e6, 2.0) == pytest.approx(2.0)
    with pytest.raises(MetricInputError):
        f3(x, steepness=1.0)


def test_params_round_trip_and_errors(tmp_path):
    p = load_params("kitchen")
    path = save_params(p, tmp_path / "k.toml", comments=["refit"])
    q = load_params(path)
    assert q.w.tolist() == p.w.tolist() and q.c.tolist() == p.c.tolist()
    assert q.fitted_region == p.fitted_region
    text = params_to_toml(p).replace("w_lg = 1.7", "w_lg = \"x\"")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(MetricInputError, match=r"bad.toml: importance.ID.w_lg: not a number"):
        load_params(bad)
    bad.write_text("[r2\n")
    with pytest.raises(MetricInputError, match="bad.toml: not valid TOML"):
        load_params(bad)
    with pytest.raises(MetricInputError, match="no parameter set named 'attic'"):
        load_params("attic")
    with pytest.raises(MetricInputError, match="no such parameter file"):
        load_params(tmp_path / "missing.toml")
    with pytest.raises(MetricInputError, match="r2.c_hg"):
        params_from_dict({"r2": {"c_1": 1, "c_d": 1, "c_lg": 1}, "importance": {}}, where="x.toml")


def test_smoother_time_constant():
    tau = 0.25
    s = IndicatorSmoother(tau)
    a = Indicators.from_values(1.0, 0.0, 0.0)
    b = Indicators.from_values(0.0, 0.0, 1.0)
    s.update(a, 0.0)
    dt = 1 / 60
    for _ in range(15):  # 0.25 s = one time constant
        v = s.update(b, dt)
    assert v.x_lg == pytest.approx(1 - math.exp(-1), rel=1e-12)
    assert sum(v.as_array()) == pytest.approx(1.0)
    # Frame-rate independence: one step of 0.25 s equals fifteen of 1/60 s.
    t = IndicatorSmoother(tau)
    t.update(a, 0.0)
    assert t.update(b, 0.25).x_lg == pytest.approx(v.x_lg, rel=1e-12)
    from metric.indicators import EMPTY_VIEW

    assert s.update(EMPTY_VIEW, dt) == v
    s.reset()
    assert s.update(b, dt) == b
    with pytest.raises(MetricInputError):
        IndicatorSmoother(-1.0)


def test_metric_package_imports_no_tracer_app_numba_or_gl():
    import subprocess
    import sys

    code = ("import sys, metric, metric.calibration, metric.scaling, metric.equalize, metric.stimuli, "
            "metric.bench, metric.response; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('tracer', 'app', 'numba', 'moderngl', 'glfw', 'OpenGL')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
