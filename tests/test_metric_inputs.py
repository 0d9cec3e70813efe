"""Metric inputs that once gave silent nonsense (a single ranking, SS_tot = 0,
leave-one-out with c fitted on the held-out view, non-finite flags, indicators off the
simplex, transposed masks)."""
import json

import numpy as np
import pytest

from app.cli import main
from metric import Indicators, MetricInputError, MetricWarning, evaluate, image_reflectivities
from metric.calibration import R2_UNDEFINED, calibrate, fit_view
from metric.indicators import SUM_TOLERANCE, lobe_counts, pixel_reflectivities
from metric.model import COMPOSITES, estimate_r2, importance_eq12
from metric.scaling import counts_from_rank_matrix, counts_from_rankings, read_matrix_csv, scale
from test_metric_calibration import TRUE_C, TRUE_W, synthetic_views, view_scale_values
from cli_checks import pic_refuses

NAMES = list(COMPOSITES)


# --- one judgement per pair -------------------------------------------------------------

@pytest.mark.parametrize("method", ["torgerson", "ml"])
def test_a_single_ranking_is_refused(method):
    one = counts_from_rank_matrix("v0", NAMES, np.arange(1.0, 10.0)[None, :])
    with pytest.raises(MetricInputError, match="judged only once.*at least 2 judgements per pair"):
        scale(one, method=method)


def test_pairs_judged_once_among_others_warn():
    # Subject b ranks only two images: most pairs have 2 judgements, one pair has... all pairs of
    # subject a's images not ranked by b have 1.
    rankings = {"a": {"x": 1, "y": 2, "z": 3}, "b": {"x": 1, "y": 2}}
    with pytest.warns(MetricWarning, match="2 of 3 pairs were judged only once"):
        scale(counts_from_rankings("s", rankings))


def test_matrix_with_one_judgement_per_pair_is_refused(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("a,b,c\n0.5,1,1\n0,0.5,1\n0,0,0.5\n")
    with pytest.raises(MetricInputError, match="judged only once"):
        scale(read_matrix_csv(path, judgements=1))
    assert np.all(np.isfinite(scale(read_matrix_csv(path, judgements=2)).values))


def test_cli_refuses_a_single_subject(capsys, tmp_path):
    ranks = tmp_path / "one.csv"
    ranks.write_text("subject,set,image,rank\n" + "".join(f"s1,v0,{n},{k + 1}\n" for k, n in enumerate(NAMES)))
    ind = tmp_path / "ind.csv"
    ind.write_text("view,x_d,x_hg,x_lg\nv0,0.5,0.2,0.2\n")
    pic_refuses(capsys, ["scale", "--ranks", str(ranks)], "one.csv", "'v0'", "judged only once")
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks), "--indicators", str(ind), "--c", "office",
                            "--out", str(tmp_path / "fit.toml")], "one.csv", "judged only once")
    assert not (tmp_path / "fit.toml").exists()


# --- SS_tot = 0 --------------------------------------------------------------------------

def test_equal_scale_values_leave_r2_undefined_not_1():
    fit = fit_view("v", dict.fromkeys(NAMES, 0.0))
    assert fit.r2 is None and not fit.r2_defined
    assert fit.as_dict()["r2"] is None and fit.as_dict()["r2_undefined"] == R2_UNDEFINED
    assert fit.importance.tolist() == [0.0, 0.0, 0.0]
    # Any spread at all defines it.
    values = dict.fromkeys(NAMES, 0.0)
    values["D+ID"] = 1e-3
    assert fit_view("v", values).r2 is not None


def flat_experiment(n_views=7, flat="v2", seed=5):
    rng = np.random.default_rng(seed)
    x, _, a = synthetic_views(n_views, rng)
    scales = {}
    for k in range(n_views):
        values = view_scale_values(0.0, a[k]) + rng.normal(0, 0.05, len(NAMES))
        scales[f"v{k}"] = dict(zip(NAMES, values - values.min()))
    scales[flat] = dict.fromkeys(NAMES, 0.0)
    return scales, {f"v{k}": Indicators(*map(float, x[k]), False) for k in range(n_views)}


def test_calibrate_with_an_undefined_r2():
    scales, ind = flat_experiment()
    # Fitting eq 13 needs every view's observed r2: refused, naming the view and the ways out.
    with pytest.raises(MetricInputError, match=r"set 'v2'.*undefined \(SS_tot = 0\).*--exclude v2"):
        calibrate(scales, ind)
    with pytest.raises(MetricInputError, match="--r2-for-w observed"):
        calibrate(scales, ind, c=TRUE_C, r2_for_w="observed")
    # With c kept, eq 12 uses the eq 13 estimate: allowed, with a warning.
    with pytest.warns(MetricWarning, match="'v2'.*r2 undefined"):
        cal = calibrate(scales, ind, c=TRUE_C)
    assert cal.report["view_fits"]["v2"]["r2"] is None
    json.dumps(cal.report, allow_nan=False)  # nothing undefined reaches JSON as NaN
    assert calibrate(scales, ind, exclude=["v2"]).report["views"] == ["v0", "v1", "v3", "v4", "v5", "v6"]


def test_cli_reports_undefined_r2(capsys, tmp_path):
    scales, ind = flat_experiment()
    scale_json = tmp_path / "scale.json"
    scale_json.write_text(json.dumps({"sets": {v: {"scale": s} for v, s in scales.items()}}))
    ind_csv = tmp_path / "ind.csv"
    ind_csv.write_text("view,x_d,x_hg,x_lg,x_s\n" + "".join(
        f"{v},{x.x_d!r},{x.x_hg!r},{x.x_lg!r},{x.x_s!r}\n" for v, x in ind.items()))
    base = ["calibrate", "--scale", str(scale_json), "--indicators", str(ind_csv)]
    pic_refuses(capsys, base + ["--out", str(tmp_path / "a.toml")], "'v2'", "undefined", "--exclude v2")
    report_path = tmp_path / "report.json"
    assert main(base + ["--c", "office", "--out", str(tmp_path / "b.toml"), "--report", str(report_path)]) == 0
    captured = capsys.readouterr()
    assert "r2 undefined for v2" in captured.out and "warning" in captured.err
    text = report_path.read_text()
    assert "NaN" not in text and json.loads(text)["view_fits"]["v2"]["r2"] is None
    assert "NaN" not in (tmp_path / "b.toml").read_text()


# --- leave-one-out refits c inside the fold ----------------------------------------------

def test_eq12_leave_one_out_refits_c_without_the_held_out_view():
    rng = np.random.default_rng(12)
    n = 9
    x, _, _ = synthetic_views(n, rng)
    r2_true = np.clip(estimate_r2(x[:, :3], TRUE_C) + rng.normal(0, 0.08, n), 0.05, 0.95)
    a = importance_eq12(x[:, :3], r2_true, TRUE_W)
    # Scale values with eq 4 residuals that give each view the observed r2 r2_true.
    scales = {}
    for k in range(n):
        exact = view_scale_values(0.0, a[k])[:8]
        noise = rng.normal(0, 1, 8)
        design = np.column_stack([np.ones(8), np.array([COMPOSITES[m] for m in NAMES[:8]])])
        noise -= design @ np.linalg.lstsq(design, noise, rcond=None)[0]  # orthogonal to eq 4
        ss = np.sum((exact - exact.mean()) ** 2)
        noise *= np.sqrt(ss * (1 - r2_true[k]) / r2_true[k] / np.sum(noise**2))
        scales[f"v{k}"] = dict(zip(NAMES[:8], exact + noise))
    ind = {f"v{k}": Indicators(*x[k], False) for k in range(n)}
    cal = calibrate(scales, ind)
    r2_obs = np.array([cal.report["view_fits"][f"v{k}"]["r2"] for k in range(n)])
    assert r2_obs == pytest.approx(r2_true, abs=1e-9)
    a_obs = np.array([[cal.report["view_fits"][f"v{k}"][f"a_{c}"] for c in ("ID", "IG", "IS")]
                      for k in range(n)])

    def eq12_design(r2):
        return np.column_stack([np.ones(n), 1 - r2, r2[:, None] * x[:, :3]])

    d13 = np.column_stack([np.ones(n), x[:, :3]])
    c_all = np.linalg.lstsq(d13, r2_obs, rcond=None)[0]
    expected, stale = np.zeros((3, n)), np.zeros((3, n))
    for i in range(n):
        keep = np.arange(n) != i
        c_i = np.linalg.lstsq(d13[keep], r2_obs[keep], rcond=None)[0]
        d_i = eq12_design(estimate_r2(x[:, :3], c_i))
        d_all = eq12_design(estimate_r2(x[:, :3], c_all))
        for j in range(3):
            expected[j, i] = d_i[i] @ np.linalg.lstsq(d_i[keep], a_obs[keep, j], rcond=None)[0] - a_obs[i, j]
            stale[j, i] = d_all[i] @ np.linalg.lstsq(d_all[keep], a_obs[keep, j], rcond=None)[0] - a_obs[i, j]
    assert cal.report["eq12_loo_refits_c"] is True
    for j, comp in enumerate(("ID", "IG", "IS")):
        got = np.array([cal.report["eq12"][comp]["loo_errors"][f"v{k}"] for k in range(n)])
        assert got == pytest.approx(expected[j], rel=1e-9, abs=1e-12)
    # The two differ on these data (the test would not notice the old behaviour otherwise).
    assert not np.allclose(expected, stale, rtol=1e-2, atol=0)
    # With c kept there is nothing to refit.
    assert calibrate(scales, ind, c=TRUE_C).report["eq12_loo_refits_c"] is False


# --- flags --------------------------------------------------------------------------------

def test_a_i_reaches_the_table(capsys):
    assert main(["metric", "--x-d", "0.8", "--x-hg", "0", "--x-lg", "0.2", "--a-i", "5"]) == 0
    out = capsys.readouterr().out
    assert "D 5.0000" in out and "D 0.0000" not in out


@pytest.mark.parametrize("flag", ["--a-i", "--x-d", "--x-lg", "--x-s"])
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_float_flags_are_refused(capsys, flag, value):
    argv = {"--x-d": "0.8", "--x-hg": "0", "--x-lg": "0.2"}
    argv[flag] = value
    flat = ["metric", "--json"] + [f"{k}={v}" for k, v in argv.items()]
    pic_refuses(capsys, flat, flag, "finite")


# --- indicators off the simplex, masks --------------------------------------------------

def test_evaluate_refuses_indicators_off_the_simplex():
    with pytest.raises(MetricInputError, match=r"x_d \+ x_hg \+ x_lg \+ x_s = 2, must be 1 \(within 1e-06\)"):
        evaluate(Indicators(0.5, 0.5, 0.5, 0.5), "office")
    with pytest.raises(MetricInputError, match="x_hg = -0.1 is outside"):
        evaluate(Indicators(0.6, -0.1, 0.3, 0.2), "office")
    with pytest.raises(MetricInputError, match="x_lg = nan is not finite"):
        evaluate(Indicators(0.6, 0.1, float("nan"), 0.3), "office")
    with pytest.raises(MetricInputError, match="expected metric.Indicators"):
        evaluate((0.6, 0.1, 0.2, 0.1), "office")
    # Rounding-sized departures pass; the bound is SUM_TOLERANCE.
    assert SUM_TOLERANCE == 1e-6
    evaluate(Indicators(0.6, 0.1, 0.2, 0.1 + 0.5e-6), "office")
    with pytest.raises(MetricInputError, match="must be 1"):
        evaluate(Indicators(0.6, 0.1, 0.2, 0.1 + 2e-6), "office")


@pytest.mark.parametrize("fn", [image_reflectivities, pixel_reflectivities, lobe_counts])
def test_masks_and_weights_must_match_the_image_shape_exactly(fn):
    rho = np.full((4, 6, 3), 0.2)
    good = np.ones((4, 6), bool)
    fn(rho, rho, rho, rho, mask=good, weights=np.ones((4, 6)))
    for bad in (good.T, good.reshape(-1), good.reshape(2, 12)):
        with pytest.raises(MetricInputError, match=r"mask: shape .* does not match the G-buffer \(4, 6\)"):
            fn(rho, rho, rho, rho, mask=bad)
        with pytest.raises(MetricInputError, match=r"weights: shape .* does not match the G-buffer \(4, 6\)"):
            fn(rho, rho, rho, rho, weights=bad.astype(float))


@pytest.mark.parametrize("reader,good,bad", [("read_json", '{"a": 1}', '{"a": '),
                                             ("read_toml", 'a = 1', 'a = '),
                                             ("read_csv_rows", 'a,b\n1,2\n', '"a\n')])
def test_every_input_file_fails_in_one_line_naming_it(tmp_path, reader, good, bad):
    """metric.files: the one reader of the metric's JSON, TOML and CSV inputs."""
    from metric import files

    read = getattr(files, reader)
    (tmp_path / "good").write_text(good)
    assert read(tmp_path / "good")
    (tmp_path / "bad").write_text(bad)
    (tmp_path / "latin").write_bytes(b"\xff\xfe\x00")
    for path, needle in ((tmp_path / "missing", "no such file"), (tmp_path, "is a directory"),
                         (tmp_path / "latin", "not valid"), (tmp_path / "bad", "not valid")):
        with pytest.raises(MetricInputError) as info:
            read(path)
        message = str(info.value)
        assert len(message.splitlines()) == 1 and str(path) in message and needle in message, message
