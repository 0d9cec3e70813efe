"""Calibration: eq 4 per view, eqs 13 and 12 by least squares, on synthetic Thurstonian data."""
import numpy as np
import pytest
from scipy import special

from metric import Indicators, MetricInputError, MetricWarning, evaluate, load_params
from metric.calibration import (
    calibrate,
    fit_importance_model,
    fit_r2_model,
    fit_view,
    parse_composite,
)
from metric.model import COMPOSITES, estimate_r2, importance_eq12
from metric.scaling import PairCounts, counts_from_rank_matrix, scale
from test_metric_scaling import thurstone_ranks

TRUE_C = np.array([0.95, -0.2, -0.5, -0.4])
TRUE_W = np.array([
    [0.2, 0.3, 1.0, 0.3, 0.6],
    [0.1, 0.1, 0.1, 0.8, 0.5],
    [0.05, 0.1, 0.05, 0.2, 0.4],
])
NAMES = list(COMPOSITES)


def synthetic_views(n_views, rng):
    x = rng.dirichlet([6, 2, 2, 1], n_views)
    r2 = estimate_r2(x[:, :3], TRUE_C)
    a = importance_eq12(x[:, :3], r2, TRUE_W)
    return x, r2, a


def view_scale_values(a_i, importance):
    """Eq 4 exactly; gold equals D+ID+IG+IS."""
    return np.array([a_i + importance @ np.array(COMPOSITES[n]) for n in NAMES])


def test_parse_composite():
    assert parse_composite("D") == (0, 0, 0)
    assert parse_composite("d+is+ID") == (1, 0, 1)
    assert parse_composite("D+ID+IG+IS") == (1, 1, 1)
    for bad in ("gold", "ID", "D+D", "D+ID+ID", "D+XX", ""):
        assert parse_composite(bad) is None


def test_exact_data_recovers_c_and_w():
    rng = np.random.default_rng(0)
    x, r2, a = synthetic_views(9, rng)
    c_fit = fit_r2_model(x[:, :3], r2)
    assert c_fit.coef == pytest.approx(TRUE_C, abs=1e-10)
    assert c_fit.condition_number is not None and c_fit.condition_number > 1
    assert np.max(np.abs(c_fit.loo_errors)) < 1e-10
    w_fits = fit_importance_model(x[:, :3], r2, a)
    for j, f in enumerate(w_fits):
        assert f.coef == pytest.approx(TRUE_W[j], abs=1e-8)
        assert not f.loo_underdetermined


def test_zero_column_gets_zero_weight_with_warning():
    rng = np.random.default_rng(1)
    x, _, _ = synthetic_views(6, rng)
    x[:, 1] = 0.0  # no high gloss anywhere, like the office
    r2 = estimate_r2(x[:, :3], TRUE_C)
    a = importance_eq12(x[:, :3], r2, TRUE_W)
    with pytest.warns(MetricWarning, match="x_hg is zero in every view"):
        fits = fit_importance_model(x[:, :3], r2, a)
    for j, f in enumerate(fits):
        assert f.coef[3] == 0.0
        expected = TRUE_W[j].copy()
        expected[3] = 0.0
        assert f.coef == pytest.approx(expected, abs=1e-8)


def test_singular_design_is_minimum_norm_with_warning():
    x = np.tile([0.6, 0.1, 0.2], (6, 1))  # every view has the same indicators
    r2 = np.linspace(0.2, 0.7, 6)
    with pytest.warns(MetricWarning, match="rank 1 < 4"):
        fit = fit_r2_model(x, r2)
    design = np.column_stack([np.ones(6), x])
    # Minimum norm: the answer lies in the row space of the design and fits the mean.
    assert fit.coef == pytest.approx(np.linalg.pinv(design) @ r2, abs=1e-12)
    assert fit.condition_number is None and fit.rank == 1
    assert np.mean(fit.residuals) == pytest.approx(0.0, abs=1e-12)


def test_fewer_views_than_parameters_is_an_error():
    x = np.array([[0.6, 0.1, 0.2], [0.5, 0.2, 0.2], [0.7, 0.0, 0.1]])
    with pytest.raises(MetricInputError, match="3 views for 4 parameters"):
        fit_r2_model(x, np.array([0.5, 0.6, 0.7]))


def test_eq4_regression_exact():
    imp = np.array([0.9, 0.3, 0.2])
    fit = fit_view("v", dict(zip(NAMES, view_scale_values(0.4, imp))))
    assert fit.importance == pytest.approx(imp, abs=1e-12)
    assert fit.a_i == pytest.approx(0.4) and fit.r2 == pytest.approx(1.0) and fit.images == 8
    with pytest.raises(MetricInputError, match="unknown item 'silver'"):
        fit_view("v", {"D": 0, "silver": 1})
    with pytest.raises(MetricInputError, match="do not separate"):
        fit_view("v", {"D": 0, "D+ID": 1, "gold": 2})


def simulate_experiment(x, a, subjects, rng, a_i=0.0):
    """Rank data of one image set per view from Case V observers."""
    ranks = {}
    for v in range(len(x)):
        ranks[f"v{v}"] = thurstone_ranks(view_scale_values(a_i, a[v]), subjects, rng)
    return ranks


def importances_from_ranks(rank_matrix):
    values = scale(counts_from_rank_matrix("v", NAMES, rank_matrix)).values
    return fit_view("v", dict(zip(NAMES, values))).importance


def bootstrap_importances(rank_matrix, resamples, rng):
    """Importances from subject-bootstrap resamples; per-subject pair outcomes are computed once."""
    subjects, k = rank_matrix.shape
    better = (rank_matrix[:, None, :] > rank_matrix[:, :, None]).reshape(subjects, -1).astype(float)
    n = np.full((k, k), float(subjects))
    np.fill_diagonal(n, 0.0)
    out = []
    for _ in range(resamples):
        weights = np.bincount(rng.integers(0, subjects, subjects), minlength=subjects).astype(float)
        wins = (weights @ better).reshape(k, k)
        values = scale(PairCounts("v", NAMES, wins, n)).values
        out.append(fit_view("v", dict(zip(NAMES, values))).importance)
    return np.array(out)


def test_pipeline_from_thurstonian_ranks_recovers_importances_and_weights():
    rng = np.random.default_rng(7)
    subjects = 4000
    x, r2_true, a_true = synthetic_views(10, rng)
    ranks = simulate_experiment(x, a_true, subjects, rng)
    recovered, se = [], []
    for v, matrix in ranks.items():
        recovered.append(importances_from_ranks(matrix))
        # Standard error of the recovered importances by bootstrap over subjects.
        se.append(np.std(bootstrap_importances(matrix, 100, rng), axis=0, ddof=1))
    recovered, se = np.array(recovered), np.array(se)
    assert np.corrcoef(recovered.ravel(), a_true.ravel())[0, 1] > 0.99
    # 30 z-tests at once: Bonferroni bound for a family-wise false-alarm rate of 1e-3.
    z_max = special.ndtri(1 - 1e-3 / (2 * recovered.size))
    assert np.all(np.abs(recovered - a_true) < z_max * se)

    scales = {}
    for v, matrix in ranks.items():
        values = scale(counts_from_rank_matrix(v, NAMES, matrix)).values
        scales[v] = dict(zip(NAMES, values))
    indicators = {f"v{k}": Indicators(*x[k], False) for k in range(len(x))}
    cal = calibrate(scales, indicators, name="synthetic", c=TRUE_C)
    # The eq 12 fit is linear in the importances: w_hat - w = D+ (a_hat - a); bound it by
    # propagating the bootstrap standard errors (independent views).
    design = np.column_stack([np.ones(len(x)), 1 - r2_true, r2_true[:, None] * x[:, :3]])
    pinv = np.linalg.pinv(design)
    z_w = special.ndtri(1 - 1e-3 / (2 * TRUE_W.size))
    for j in range(3):
        se_w = np.sqrt((pinv**2) @ se[:, j] ** 2)
        assert np.all(np.abs(cal.params.w[j] - TRUE_W[j]) < z_w * se_w)
    # The refit model predicts the true importances at the training views.
    predicted = np.array([evaluate(indicators[f"v{k}"], cal.params).importance_raw for k in range(len(x))])
    assert np.corrcoef(predicted.ravel(), a_true.ravel())[0, 1] > 0.99
    lo, hi = cal.params.fitted_region["x_d"]
    assert lo == pytest.approx(x[:, 0].min()) and hi == pytest.approx(x[:, 0].max())


def test_unanimous_experiment_calibrates_to_finite_values():
    rng = np.random.default_rng(3)
    x, _, a = synthetic_views(6, rng)
    scales = {}
    for v in range(6):
        order = np.argsort(np.argsort(view_scale_values(0.0, a[v]) + 1e-9 * np.arange(9))) + 1.0
        values = scale(counts_from_rank_matrix(f"v{v}", NAMES, np.tile(order, (10, 1)))).values
        assert np.all(np.isfinite(values))
        scales[f"v{v}"] = dict(zip(NAMES, values))
    cal = calibrate(scales, {f"v{k}": Indicators(*x[k], False) for k in range(6)}, c=TRUE_C)
    assert np.all(np.isfinite(cal.params.w))


def test_calibrate_exclusion_and_fitted_c():
    rng = np.random.default_rng(4)
    x, r2, a = synthetic_views(8, rng)
    scales = {f"v{k}": dict(zip(NAMES, view_scale_values(0.1, a[k]))) for k in range(8)}
    ind = {f"v{k}": Indicators(*x[k], False) for k in range(8)}
    cal = calibrate(scales, ind, exclude=["v7"], c=TRUE_C)
    assert cal.report["views"] == [f"v{k}" for k in range(7)]
    for j in range(3):
        assert cal.params.w[j] == pytest.approx(TRUE_W[j], abs=1e-8)
    # Fitting c from observed eq 4 r2 (all 1 here, exact data) gives c = (1, 0, 0, 0); then
    # 1 - r2_hat vanishes (to rounding) and eq 12's design loses a column: warned, not silent.
    with pytest.warns(MetricWarning, match="rank 4 < 5"):
        fitted = calibrate(scales, ind)
    assert fitted.params.c == pytest.approx([1, 0, 0, 0], abs=1e-8)
    with pytest.raises(MetricInputError, match="unknown view 'v9'"):
        calibrate(scales, ind, exclude=["v9"])
    with pytest.raises(MetricInputError, match="no indicators for view 'v3'"):
        calibrate(scales, {k: v for k, v in ind.items() if k != "v3"})


def test_office_parameters_are_consistent_with_an_x_hg_free_fit():
    # A refit on views with x_hg = 0 reproduces the office set's zero w_hg column.
    office = load_params("office")
    rng = np.random.default_rng(9)
    x = rng.dirichlet([40, 1, 8, 0.5], 5)
    x[:, 0] += x[:, 1]
    x[:, 1] = 0.0
    r2 = estimate_r2(x[:, :3], office.c)
    a = importance_eq12(x[:, :3], r2, office.w)
    with pytest.warns(MetricWarning, match="x_hg"):
        fits = fit_importance_model(x[:, :3], r2, a)
    w = np.array([f.coef for f in fits])
    assert np.all(w[:, 3] == 0.0)
    # Five views, four live unknowns: exact up to the (large) conditioning of the design.
    assert w == pytest.approx(office.w, rel=1e-6, abs=1e-6 * np.abs(office.w).max())
