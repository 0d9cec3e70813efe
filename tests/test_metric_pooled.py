"""Pooled calibration: eq 4 with H per set, ridge fits of eqs 13 and 12 over scenes,
leave-one-scene-out, the H row of a parameter set, and `pic calibrate --pool`."""
import json
import warnings

import numpy as np
import pytest
from scipy import stats

from app.cli import main
from metric import Indicators, MetricInputError, MetricWarning, evaluate, evaluate_h, load_params
from metric import params as params_module
from metric.calibration import calibrate, fit_view
from metric.model import COMPOSITES, estimate_r2, importance_eq12
from metric.params import MetricParams, save_params
from metric.pool import fit_set, pool_from_scales
from metric.pooled import pooled_calibration
from metric.ridge import build_design, loso, predict, ridge
from metric.scaling import counts_from_rank_matrix, scale
from test_metric_scaling import thurstone_ranks
from cli_checks import pic_refuses

NAMES = list(COMPOSITES)  # the eight composites, then gold
INCLUSION = np.array([COMPOSITES[n] for n in NAMES[:8]], dtype=np.float64)
# The three-way interaction contrast: orthogonal to eq 4's columns (1, ID, IG, IS) over the
# eight composites, so adding it lowers eq 4's r2 without moving a_i or the importances.
INTERACTION = np.prod(2.0 * INCLUSION - 1.0, axis=1)
TRUE_C = np.array([0.95, -0.2, -0.5, -0.4])
TRUE_W = np.array([  # rows ID, IG, IS, H; columns w_1, w_2, w_d, w_hg, w_lg
    [0.2, 0.3, 1.0, 0.3, 0.6],
    [0.1, 0.1, 0.1, 0.8, 0.5],
    [0.05, 0.1, 0.05, 0.2, 0.4],
    [0.05, 0.1, 0.1, 0.1, 0.2],
])
# Each scene's views cover a different part of indicator space (Dirichlet concentrations).
SCENE_ALPHA = {"attic": [6, 2, 2, 1], "barn": [3, 1, 4, 2], "cellar": [4, 4, 1, 1]}


def true_scale(a4, r2, a_i=0.0):
    """Nine scale values (composites, gold) whose eq 4 fit has importances a4[:3] and r2 = r2
    exactly; gold = D+ID+IG+IS + a_H."""
    main_effects = a_i + INCLUSION @ a4[:3]
    ss = np.sum((main_effects - main_effects.mean()) ** 2)
    size = np.sqrt(ss * (1.0 / r2 - 1.0) / np.sum(INTERACTION**2))
    return np.append(main_effects + size * INTERACTION, a_i + a4[:3].sum() + a4[3])


def synthetic_truth(rng, per_scene, c=TRUE_C, w=TRUE_W, alpha=SCENE_ALPHA):
    """[(set name, scene, x4, r2, a4)] from known parameters (eqs 13 and 12)."""
    out = []
    for scene, concentration in alpha.items():
        x4 = rng.dirichlet(concentration, per_scene)
        r2 = estimate_r2(x4[:, :3], c)
        assert np.all((r2 > 0) & (r2 <= 1))
        a = importance_eq12(x4[:, :3], r2, w)
        assert np.all(a > 0)
        out += [(f"{scene}/view{k}/v{k % 2}", scene, x4[k], r2[k], a[k]) for k in range(per_scene)]
    return out


def observe(truth, subjects, rng):
    """Case V observers rank the nine images of every set; rank matrices per set."""
    return {name: thurstone_ranks(true_scale(a4, r2), subjects, rng) for name, _, _, r2, a4 in truth}


def pool(truth, ranks):
    scales = {n: dict(zip(NAMES, scale(counts_from_rank_matrix(n, NAMES, m)).values)) for n, m in ranks.items()}
    indicators = {name: Indicators(*x4, False) for name, _, x4, _, _ in truth}
    return pool_from_scales(scales, indicators, {name: scene for name, scene, *_ in truth})


def experiment(seed, per_scene=20, subjects=200, **kw):
    rng = np.random.default_rng(seed)
    truth = synthetic_truth(rng, per_scene, **kw)
    return truth, pool(truth, observe(truth, subjects, rng))


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetricWarning)
        return fn(*args, **kwargs)


# ------------------------------------------------------------------ eq 4 with H; ridge

def test_fit_set_is_the_nine_image_least_squares_with_an_h_column():
    rng = np.random.default_rng(0)
    values = rng.normal(0, 1, 9)
    fit = fit_set("s", dict(zip(NAMES, values)))
    design = np.column_stack([np.ones(9), np.vstack([INCLUSION, [1, 1, 1]]), np.eye(9)[8]])
    coef = np.linalg.lstsq(design, values, rcond=None)[0]
    assert fit.a_i == pytest.approx(coef[0], abs=1e-12)
    assert fit.importance == pytest.approx(coef[1:], abs=1e-12)
    # a_i, a_ID, a_IG, a_IS and r2 are those of eq 4 on the eight composites (fit_view unchanged).
    eight = fit_view("s", dict(zip(NAMES[:8], values[:8])))
    assert fit.importance[:3] == pytest.approx(eight.importance, abs=1e-12) and fit.r2 == eight.r2
    assert fit.images == 9 and fit.has_h
    no_gold = fit_set("s", dict(zip(NAMES[:8], values[:8])))
    assert not no_gold.has_h and np.isnan(no_gold.importance[3]) and no_gold.as_dict()["a_H"] is None


def test_ridge_lambda_zero_is_least_squares_and_the_penalty_shrinks():
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1, (30, 3)) * [1.0, 10.0, 0.1]
    y = 1.0 + x @ [0.5, -0.2, 3.0] + rng.normal(0, 0.1, 30)
    ols = np.linalg.lstsq(np.column_stack([np.ones(30), x]), y, rcond=None)[0]
    f = ridge(x, y, 0.0)
    assert np.append(f.intercept, f.slopes) == pytest.approx(ols, abs=1e-10)
    # Standardised: the penalty acts alike on every column whatever its units.
    shrunk = ridge(x, y, 1.0)
    z_slopes = shrunk.slopes * x.std(axis=0)
    assert np.all(np.abs(z_slopes) < np.abs(f.slopes * x.std(axis=0)))
    huge = ridge(x, y, 1e12)
    assert np.abs(huge.slopes).max() < 1e-9 and huge.intercept == pytest.approx(y.mean())
    x[:, 1] = 2.0  # constant: aliased with the intercept, weight 0
    g = ridge(x, y, 0.0)
    assert g.slopes[1] == 0.0 and not g.live[1] and g.live[[0, 2]].all()


def test_lambda_zero_equals_the_unregularised_calibrate():
    rng = np.random.default_rng(2)
    truth = synthetic_truth(rng, 6)
    scales = {n: dict(zip(NAMES, true_scale(a4, r2) + rng.normal(0, 0.05, 9))) for n, _, _, r2, a4 in truth}
    ind = {n: Indicators(*x4, False) for n, _, x4, _, _ in truth}
    data = pool_from_scales(scales, ind)
    pooled = quiet(pooled_calibration, data, ridge_lambda=0.0)
    single = quiet(calibrate, scales, ind)
    assert pooled.params.c == pytest.approx(single.params.c, abs=1e-9)
    assert pooled.params.w == pytest.approx(single.params.w, abs=1e-8)
    assert pooled.report["ridge"]["lambda"] == 0.0 and pooled.params.has_h


# ------------------------------------------------------------------ recovery, CV, refusals

def test_pooled_fit_recovers_known_parameters_within_the_replicate_spread():
    replicates, estimates = 12, []
    for seed in range(replicates):
        _, data = experiment(100 + seed, subjects=1000)
        cal = quiet(pooled_calibration, data, ridge_lambda=0.0, lambdas=(0.0,))
        estimates.append(np.concatenate([cal.params.c, cal.params.w.ravel(), cal.params.w_h]))
    estimates = np.array(estimates)
    truth = np.concatenate([TRUE_C, TRUE_W.ravel()])
    # Mean over replicates against the truth, t-test per coefficient with the replicates' own
    # spread, Bonferroni over the 24 coefficients for a family-wise false-alarm rate of 1e-3.
    se = estimates.std(axis=0, ddof=1) / np.sqrt(replicates)
    t_max = stats.t.ppf(1 - 1e-3 / (2 * truth.size), replicates - 1)
    assert np.all(np.abs(estimates.mean(axis=0) - truth) < t_max * se)
    assert np.all(se > 0)


def test_the_fitted_set_predicts_the_true_importances_and_reports_its_fit():
    truth, data = experiment(7, subjects=400)
    cal = quiet(pooled_calibration, data)
    x = np.array([t[2] for t in truth])
    a_true = np.array([t[4] for t in truth])
    a_fit = predict(x[:, :3], np.ones((len(x), 4), bool), cal.params.c,
                    np.vstack([cal.params.w, cal.params.w_h]))
    assert np.corrcoef(a_fit[:, :3].ravel(), a_true[:, :3].ravel())[0, 1] > 0.95
    r = cal.report
    json.dumps(r, allow_nan=False)
    assert set(r["loso"]["per_scene"]) == set(SCENE_ALPHA)
    assert [p["lambda"] for p in r["ridge"]["cv_curve"]] == r["ridge"]["grid"]
    best = min(p["rms"] for p in r["ridge"]["cv_curve"])
    assert r["loso"]["rms"] == pytest.approx(best) and r["ridge"]["lambda"] == r["ridge"]["lambda_cv_best"]
    for comp in ("ID", "IG", "IS", "H"):
        assert r["eq12"][comp]["condition_number"] > 1 and r["eq12"][comp]["rows"] == len(truth)
    assert set(r["eq11"]) >= {"ID", "IG", "IS", "lambda", "cv_curve"}
    lo, hi = cal.params.fitted_region["x_s"]
    assert lo == pytest.approx(x[:, 3].min()) and hi == pytest.approx(x[:, 3].max())
    assert r["gradients"]["max"]["max"] < 10 and set(r["gradients"]["sets"]) == set(r["sets"])
    assert r["h"]["fitted"] and r["h"]["t_test_a_h_zero"]["p"] < 1e-6  # a_H ~ 0.1-0.2 in truth
    assert r["h"]["loso_gold_error_rms"]["with_h"] < r["h"]["loso_gold_error_rms"]["without_h"]
    assert r["h"]["matters"]


def test_ridge_is_chosen_when_the_design_is_collinear_and_noisy():
    # Few sets, narrow indicator spread, few subjects: least squares overfits.
    alpha = {"attic": [60, 20, 20, 10], "barn": [50, 20, 25, 10], "cellar": [55, 25, 15, 10],
             "depot": [50, 25, 20, 12]}
    _, data = experiment(3, per_scene=6, subjects=30, alpha=alpha)
    cal = quiet(pooled_calibration, data)
    curve = {p["lambda"]: p["rms"] for p in cal.report["ridge"]["cv_curve"]}
    assert cal.lam > 0 and curve[cal.lam] < curve[0.0]
    fixed = quiet(pooled_calibration, data, ridge_lambda=0.0)
    assert fixed.lam == 0.0 and fixed.report["loso"]["rms"] == pytest.approx(curve[0.0])


def test_underdetermined_or_single_scene_designs_are_refused():
    _, data = experiment(4, per_scene=2)
    two_scenes = pool_from_scales({s.name: s.scale for s in data.sets if s.scene != "cellar"},
                                  {s.name: s.indicators for s in data.sets})
    with pytest.raises(MetricInputError, match=r"eq 12 \(ID\): 4 sets where ID is present for 5 parameters"):
        pooled_calibration(two_scenes)
    _, data = experiment(4, per_scene=8)
    one = pool_from_scales({s.name: s.scale for s in data.sets if s.scene == "barn"},
                           {s.name: s.indicators for s in data.sets})
    with pytest.raises(MetricInputError, match="at least 2 scenes.*found 1: barn"):
        pooled_calibration(one)
    with pytest.raises(MetricInputError, match="ridge lambda"):
        pooled_calibration(data, ridge_lambda=-1)


def test_leave_one_scene_out_never_sees_the_held_out_scene():
    _, data = experiment(5, per_scene=8, subjects=100)
    rng = np.random.default_rng(6)
    changed = pool_from_scales(
        {s.name: ({k: v + rng.normal(0, 1) for k, v in s.scale.items()} if s.scene == "barn" else s.scale)
         for s in data.sets},
        {s.name: s.indicators for s in data.sets})
    for lam in (0.0, 0.1):
        a, b = loso(build_design(data), lam), loso(build_design(changed), lam)
        assert np.array_equal(a.folds["barn"].c, b.folds["barn"].c)
        assert np.array_equal(a.folds["barn"].w, b.folds["barn"].w)
        held = np.array([s.scene == "barn" for s in data.sets])
        assert np.array_equal(a.predicted[held], b.predicted[held])
        assert not np.allclose(a.errors[held, :3], b.errors[held, :3])  # the observations did change
        for other in ("attic", "cellar"):  # folds that train on barn see the change
            assert not np.allclose(a.folds[other].w, b.folds[other].w)


# ------------------------------------------------------------------ the H row

def test_h_row_round_trip_and_evaluate_h(tmp_path):
    p = MetricParams("with-h", TRUE_C, TRUE_W[:3], w_h=TRUE_W[3],
                     provenance={"command": "pic calibrate --pool d", "ridge_lambda": 0.01,
                                 "observe": {"observer": "flip", "seed": 3, "scenes": ["a", "b"]}})
    q = load_params(save_params(p, tmp_path / "h.toml"))
    assert q.w_h.tolist() == TRUE_W[3].tolist() and q.has_h and q.w.tolist() == TRUE_W[:3].tolist()
    assert q.provenance == p.provenance
    x = Indicators(0.5, 0.2, 0.2, 0.1)
    assert not load_params("office").has_h and evaluate_h(x, load_params("office")) is None
    h = evaluate_h(x, q)
    r2 = estimate_r2(x.free(), TRUE_C)
    assert h.importance == pytest.approx(importance_eq12(x.free(), r2, TRUE_W[3:])[0], abs=1e-14)
    # The three-component result is the same with or without the H row.
    no_h = MetricParams("no-h", TRUE_C, TRUE_W[:3])
    assert evaluate(x, q).importance.tolist() == evaluate(x, no_h).importance.tolist()
    # Gradient against central differences (x_s takes up each change).
    eps = 1e-6
    for k in range(3):
        up, down = x.as_array(), x.as_array()
        up[k] += eps
        up[3] -= eps
        down[k] -= eps
        down[3] += eps
        fd = (evaluate_h(Indicators(*up), q).importance - evaluate_h(Indicators(*down), q).importance) / (2 * eps)
        assert h.gradient[k] == pytest.approx(fd, rel=1e-6)
    # No indirect component at all: H is absent; a negative eq 12 value is clamped and flagged.
    assert evaluate_h(Indicators(0.0, 0.0, 0.0, 1.0, lobes=(False, False, False, False)), q).flags == ["absent:H"]
    neg = MetricParams("neg", TRUE_C, TRUE_W[:3], w_h=-TRUE_W[3])
    res = evaluate_h(x, neg)
    assert res.importance == 0.0 and res.flags == ["importance_clamped:H"] and not res.gradient.any()


def test_cv_scoring_predicts_as_evaluate_does():
    rng = np.random.default_rng(8)
    w4 = np.vstack([TRUE_W[:3] * [1, 1, -3, 1, 1], -TRUE_W[3]])  # some clamps
    c = np.array([1.3, -0.2, -1.5, -0.4])  # r2 leaves [0, 1] somewhere
    p = MetricParams("t", c, w4[:3], w_h=w4[3])
    x4 = rng.dirichlet([1, 1, 1, 1], 50)
    x4[:5, 3] = 0.0
    x4[:5] /= x4[:5].sum(axis=1, keepdims=True)
    views = [Indicators(*v) for v in x4]
    present = np.array([v.present() + (any(v.present()),) for v in views])
    got = predict(x4[:, :3], present, c, w4)
    want = np.array([np.append(evaluate(v, p).importance, evaluate_h(v, p).importance) for v in views])
    assert got == pytest.approx(want, abs=1e-12)


# ------------------------------------------------------------------ the command

def write_pool_dir(path, truth, ranks, *, metric_params="office", flip_rng=None):
    """A synthetic `pic observe` directory: ranks.csv, indicators.csv, observations.json."""
    path.mkdir(parents=True, exist_ok=True)
    lines = ["subject,set,image,rank"]
    for name, matrix in ranks.items():
        for s, row in enumerate(matrix):
            lines += [f"s{s},{name},{image},{int(r)}" for image, r in zip(NAMES, row)]
    (path / "ranks.csv").write_text("\n".join(lines) + "\n")
    (path / "indicators.csv").write_text("# written by pic observe test\nview,x_d,x_hg,x_lg,x_s\n" + "".join(
        f"{name},{float(x4[0])!r},{float(x4[1])!r},{float(x4[2])!r},{float(x4[3])!r}\n" for name, _, x4, _, _ in truth))
    flip_rng = flip_rng or np.random.default_rng(0)
    sets = {}
    for name, scene, x4, r2, a4 in truth:
        values = true_scale(a4, r2)
        share = np.append(1.0, a4) / (1.0 + a4.sum())
        flip = 0.3 - 0.05 * values + flip_rng.normal(0, 0.005, 9)
        sets[name] = {
            "scene": scene, "view": name.split("/")[1],
            "variant": {"index": int(name[-1]), "description": "synthetic", "params": {}},
            "metric_params": metric_params,
            "indicators": dict(zip(("x_d", "x_hg", "x_lg", "x_s"), map(float, x4))),
            "lobes": {"d": True, "hg": bool(x4[1] > 0), "lg": True, "s": True},
            "luminance_share": dict(zip(("D", "ID", "IG", "IS", "H"), map(float, share))),
            "images": {image: {"flip_mean": float(f), "flip_per_subject": [float(f)]}
                       for image, f in zip(NAMES, flip)},
        }
    provenance = {"scenes": sorted(SCENE_ALPHA), "views": 4, "variants": [{"index": 0}, {"index": 1}],
                  "subjects": len(next(iter(ranks.values()))), "spp": 64, "reference_spp": 1024,
                  "res": [64, 64], "observer": "synthetic Case V", "ppd": 67.0, "observer_noise": 0.5, "seed": 11}
    (path / "observations.json").write_text(json.dumps({"written_by": "pic observe", "provenance": provenance,
                                                        "sets": sets}))
    return path


def synthetic_pool_dir(tmp_path, per_scene=6, subjects=40, seed=9, **kw):
    rng = np.random.default_rng(seed)
    truth = synthetic_truth(rng, per_scene)
    return write_pool_dir(tmp_path / "observe", truth, observe(truth, subjects, rng), **kw)


def run_ok(capsys, argv):
    assert main(argv) == 0
    return capsys.readouterr()


def test_cli_pool_writes_a_loadable_set_with_provenance(capsys, tmp_path, monkeypatch):
    obs = synthetic_pool_dir(tmp_path)
    out = tmp_path / "assets" / "pooled.toml"
    out.parent.mkdir()
    report_path = tmp_path / "pooled.json"
    printed = run_ok(capsys, ["calibrate", "--pool", str(obs), "--out", str(out), "--report", str(report_path),
                              "--json"])
    report = json.loads(printed.out, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert report == json.loads(report_path.read_text())
    text = out.read_text()
    assert text.startswith("# written by pic calibrate") and "[provenance]" in text
    assert "[provenance.observe]" in text and "[importance.H]" in text
    params = load_params(out)
    assert params.name == "pooled" and params.has_h
    assert params.provenance["observe"]["observer"] == "synthetic Case V"
    assert params.provenance["observe"]["seed"] == 11 and params.provenance["sets"] == 18
    assert params.provenance["ridge_lambda"] == report["pooled"]["ridge"]["lambda"]
    assert params.provenance["command"].startswith("pic calibrate --pool ")
    assert set(params.fitted_region) == {"x_d", "x_hg", "x_lg", "x_s", "r2_hat"}
    # load_params("pooled") resolves the file once it sits in the parameter folder.
    monkeypatch.setattr(params_module, "PARAMS_DIR", out.parent)
    assert load_params("pooled").w_h.tolist() == params.w_h.tolist()
    # Summary mode, replacing the file pic wrote.
    printed = run_ok(capsys, ["calibrate", "--pool", str(obs), "--out", str(out), "--ridge", "0.01"])
    assert "ridge lambda 0.01 (fixed" in printed.out and "H:" in printed.out and f"wrote {out}" in printed.out
    assert load_params(out).provenance["ridge_choice"] == "fixed"


def test_cli_pool_bad_input_exits_2_and_writes_nothing(capsys, tmp_path):
    obs = synthetic_pool_dir(tmp_path, per_scene=1, subjects=10)
    out, rep = tmp_path / "p.toml", tmp_path / "p.json"
    base = ["calibrate", "--out", str(out), "--report", str(rep)]
    pic_refuses(capsys, base + ["--pool", str(obs)], "eq 13 (r2): 3 sets", "for 4 parameters")
    for missing in ("indicators.csv", "ranks.csv", "observations.json"):
        broken = tmp_path / f"no-{missing}"
        broken.mkdir()
        for f in ("ranks.csv", "indicators.csv", "observations.json"):
            if f != missing:
                (broken / f).write_bytes((obs / f).read_bytes())
        pic_refuses(capsys, base + ["--pool", str(broken)], f"missing {missing}")
    pic_refuses(capsys, base + ["--pool", str(tmp_path / "nowhere")], "no such directory")
    one = synthetic_pool_dir(tmp_path / "one", per_scene=8, subjects=10)
    lines = [l for l in (one / "ranks.csv").read_text().splitlines() if ",attic/" in l or l.startswith("subject")]
    (one / "ranks.csv").write_text("\n".join(lines) + "\n")
    pic_refuses(capsys, base + ["--pool", str(one)], "at least 2 scenes", "found 1: attic")
    pic_refuses(capsys, base + ["--pool", str(obs), "--ridge", "-1"], "--ridge -1")
    pic_refuses(capsys, base + ["--pool", str(obs), "--indicators", "x.csv"], "--indicators: not used")
    pic_refuses(capsys, ["calibrate", "--pool", str(obs)], "needs --out")
    pic_refuses(capsys, base + ["--ranks", str(obs / "ranks.csv"), "--ridge", "1"], "only with --pool")
    assert not out.exists() and not rep.exists()


def test_h_is_absent_where_observe_measured_no_h_light():
    _, data = experiment(15, per_scene=3, subjects=20)
    data.sets[0].luminance_share = {"D": 0.8, "ID": 0.2, "IG": 0.0, "IS": 0.0, "H": 0.0}
    data.sets[1].luminance_share = {"D": 0.8, "ID": 0.1, "IG": 0.0, "IS": 0.0, "H": 0.1}
    present = build_design(data).present
    assert not present[0, 3] and present[1:, 3].all() and present[:, :3].all()
