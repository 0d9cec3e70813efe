"""Held-out-scene validation: rank correlation of predicted Q with the observer's order."""
import json
import math

import numpy as np
import pytest
from scipy import stats

from app.cli import main
from metric import Indicators, validate
from metric.params import MetricParams, save_params
from metric.pool import pool_from_scales
from metric.validation import predicted_q, rank_correlation, validation_markdown
from test_metric_pooled import NAMES, TRUE_W, experiment, quiet, synthetic_truth, observe, write_pool_dir

# r2 in [0.94, 0.99]: the observer's order is (almost) additive, so the true parameters
# should order the nine images as the observer does up to the observer's noise.
HIGH_R2_C = np.array([0.99, -0.02, -0.05, -0.04])


def no_nan(text):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))


def test_rank_correlation_ties_and_constants():
    assert rank_correlation([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert rank_correlation([3, 2, 1], [10, 20, 30]) == pytest.approx(-1.0)
    tied = [0, 0, 1, 2]  # an importance of 0 makes two composites tie
    assert rank_correlation(tied, [1, 2, 3, 4]) == pytest.approx(stats.spearmanr(tied, [1, 2, 3, 4]).statistic)
    assert rank_correlation([1, 1, 1], [1, 2, 3]) is None  # constant prediction: undefined, not NaN
    assert rank_correlation([1, 2, 3], [5, 5, 5]) is None
    assert rank_correlation([1, np.nan, 3], [1, 2, 3]) is None


def test_predicted_q_of_the_composites_and_gold():
    imp = {"ID": 0.5, "IG": 0.25, "IS": 0.0}
    q = dict(zip(NAMES, predicted_q(imp, NAMES)))
    assert q["D"] == 0.0 and q["D+IS"] == 0.0 and q["D+ID+IG"] == 0.75 and q["gold"] == q["D+ID+IG+IS"]
    q_h = dict(zip(NAMES, predicted_q({**imp, "H": 0.125}, NAMES)))
    assert q_h["gold"] == 0.875 and q_h["D+ID+IG+IS"] == 0.75
    # Sums that differ only by rounding tie.
    assert len(set(predicted_q({"ID": 0.1, "IG": 0.2, "IS": 0.3}, ["D+ID+IG+IS", "gold"]))) == 1


def truth_file(tmp_path, c=HIGH_R2_C, w=TRUE_W, name="truth"):
    return str(save_params(MetricParams(name, c, w[:3], w_h=w[3]), tmp_path / f"{name}.toml"))


def test_true_parameters_order_the_images_as_the_observer(tmp_path):
    _, data = experiment(11, per_scene=8, subjects=1000, c=HIGH_R2_C)
    truth = truth_file(tmp_path)
    for s in data.sets:
        s.metric_params = truth  # the "paper" column evaluates the true parameters
        s.luminance_share = {"D": 0.5, "ID": 0.2, "IG": 0.12, "IS": 0.1, "H": 0.08}
    result = quiet(validate, data)
    json.dumps(result, allow_nan=False)
    paper, pooled = result["overall"]["paper"], result["overall"]["pooled"]
    assert paper["median_rho"] >= 0.95 and paper["undefined_rho"] == 0
    assert pooled["median_rho"] >= 0.9 and pooled["zero_importance"] == 0
    assert result["goals"]["median_rho"]["met"] and result["goals"]["no_zero_importance"]["met"]
    assert result["goals"]["gradients"]["met"]  # far below the office set's thousands
    assert set(result["per_scene"]) == {"attic", "barn", "cellar"}
    # Every fold was fitted without its scene: 2 training scenes, lambda from LOSO on them.
    for scene, fold in result["folds"].items():
        assert fold["lambda_choice"] == "leave-one-scene-out on the other scenes" and fold["h_row"]
    shipped = result["shipped_views"]
    assert shipped["set_names"] and all(n.endswith("/v0") for n in shipped["set_names"])
    assert shipped["sets"] == len(shipped["set_names"])
    row = result["sets"][0]
    assert set(row["pooled"]["importance"]) == {"ID", "IG", "IS", "H"} and set(row["paper"]["q"]) == set(NAMES)
    md = validation_markdown(result)
    assert "| held-out scene |" in md and "Shipped views (variant 0)" in md and "median_rho" in md


def test_zero_importance_and_constant_predictions_are_flagged_not_nan(tmp_path):
    _, data = experiment(12, per_scene=5, subjects=50)
    zero = str(save_params(MetricParams("zero", np.array([0.5, 0, 0, 0]), np.zeros((3, 5))), tmp_path / "z.toml"))
    for s in data.sets:
        s.metric_params = zero  # every importance 0: all nine Q equal
        s.luminance_share = {"D": 0.4, "ID": 0.3, "IG": 0.1, "IS": 0.05, "H": 0.15}
    # One set lacks its specular lobe: IS absent, exactly 0 for every parameter set.
    first = data.sets[0]
    x = first.indicators
    first.indicators = Indicators(x.x_d + x.x_s, x.x_hg, x.x_lg, 0.0)
    result = quiet(validate, data)
    text = json.dumps(result, allow_nan=False)
    assert "NaN" not in text
    paper = result["overall"]["paper"]
    assert paper["median_rho"] is None and paper["undefined_rho"] == len(data.sets)
    assert paper["constant_prediction"] == len(data.sets)
    # ID (30 %) and IG (10 %) get 0 in every set; H (15 %) is not modelled by that set.
    assert paper["zero_importance"] == 2 * len(data.sets) and paper["not_modelled"] == len(data.sets)
    assert result["sets"][0]["paper"]["rho"] is None
    # The absent IS is 0 for the pooled fit too, but with a 5 % share it is not flagged.
    assert result["sets"][0]["pooled"]["importance"]["IS"] == 0.0
    assert not any("IS" in f for f in result["sets"][0]["pooled"]["zero_importance"])
    assert "n/a" in validation_markdown(result)


def test_validate_cli_writes_markdown_and_json(capsys, tmp_path):
    rng = np.random.default_rng(13)
    truth = synthetic_truth(rng, 6, c=HIGH_R2_C)
    obs = write_pool_dir(tmp_path / "observe", truth, observe(truth, 60, rng))
    md, rep = tmp_path / "validation.md", tmp_path / "validation.json"
    argv = ["calibrate", "--pool", str(obs), "--validate", "--out-md", str(md), "--report", str(rep)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "median rho pooled" in out and "goal median_rho" in out and f"wrote {md}" in out
    doc = no_nan(rep.read_text())
    assert doc["written_by"] == "pic calibrate" and "pooled" not in doc
    v = doc["validation"]
    assert {r["paper"]["params"] for r in v["sets"]} == {"office"}
    assert all(r["pooled"]["rho_flip"] is not None for r in v["sets"])  # FLIP given by observe
    text = md.read_text()
    assert text.startswith("# written by pic calibrate") and "| held-out scene |" in text
    # Rerun replaces the files pic wrote; --out alongside also writes the pooled set.
    assert main(argv + ["--out", str(tmp_path / "pooled.toml"), "--json"]) == 0
    doc = no_nan(capsys.readouterr().out)
    assert "pooled" in doc and "validation" in doc and (tmp_path / "pooled.toml").is_file()
    assert math.isfinite(doc["validation"]["goals"]["gradients"]["office"])
    assert main(["calibrate", "--pool", str(obs), "--out-md", str(tmp_path / "x.md"),
                 "--out", str(tmp_path / "y.toml")]) == 2
    assert "--out-md: only with --validate" in capsys.readouterr().err
    assert not (tmp_path / "x.md").exists() and not (tmp_path / "y.toml").exists()


def test_validation_needs_two_scenes(tmp_path):
    _, data = experiment(14, per_scene=8)
    one = pool_from_scales({s.name: s.scale for s in data.sets if s.scene == "attic"},
                           {s.name: s.indicators for s in data.sets})
    from metric import MetricInputError

    with pytest.raises(MetricInputError, match="at least 2 scenes"):
        validate(one)
