"""Importance models of the session: ``auto`` falls back to ``pooled`` exactly where the scene's
own set extrapolates; a set with a fitted H row gives H its own weight."""
from dataclasses import replace

import numpy as np
import pytest

from app.errors import UsageError
from app.interactive.importance import ImportanceModel, check_model
from metric import Indicators, evaluate, load_params
from metric.params import params_to_toml
from metric.hybrid import evaluate_h

COMPONENTS = ("D", "ID", "IG", "IS", "H")


def _grid():
    for xd in np.linspace(0.0, 1.0, 11):
        for xhg in np.linspace(0.0, 1.0, 11):
            for xlg in np.linspace(0.0, 1.0, 11):
                xs = 1.0 - xd - xhg - xlg
                if xs >= -1e-9:
                    yield Indicators.from_values(xd, xhg, xlg, max(xs, 0.0))


def test_named_models_are_accepted_and_unknown_refused():
    for name in ("auto", "paper", "pooled", "equal"):
        assert check_model(name) == name
    with pytest.raises(UsageError, match="unknown model"):
        check_model("pooledd")


def test_auto_uses_the_scene_set_inside_its_data_and_pooled_outside():
    kitchen, pooled = load_params("kitchen"), load_params("pooled")
    auto = ImportanceModel("auto", "kitchen", COMPONENTS)
    inside = outside = 0
    for x in _grid():
        own = evaluate(x, kitchen)
        w = auto.weights(x)
        expected = pooled if own.extrapolated else kitchen
        assert w.params == expected.name
        res = evaluate(x, expected)
        present = x.present()
        for i, c in enumerate(("ID", "IG", "IS")):
            assert w.importance[c] == pytest.approx(float(res.importance[i]) if present[i] else 0.0)
        inside += not own.extrapolated
        outside += own.extrapolated
    assert inside > 10 and outside > 10  # both branches really taken on this grid


def test_paper_and_pooled_never_switch():
    paper = ImportanceModel("paper", "office", COMPONENTS)
    pooled = ImportanceModel("pooled", "office", COMPONENTS)
    x = Indicators.from_values(0.5, 0.2, 0.2, 0.1)
    assert paper.weights(x).params == "office"
    assert pooled.weights(x).params == load_params("pooled").name


def test_a_fitted_h_row_sets_the_h_weight(tmp_path):
    base = load_params("kitchen")
    with_h = replace(base, name="with-h", w_h=np.array([0.3, -0.1, 0.2, 0.5, 0.4]))
    path = tmp_path / "with-h.toml"
    path.write_text(params_to_toml(with_h), encoding="utf-8")
    model = ImportanceModel(str(path), "kitchen", COMPONENTS)
    x = Indicators.from_values(0.4, 0.3, 0.2, 0.1)
    w = model.weights(x)
    h = evaluate_h(x, load_params(path))
    assert h is not None and h.importance > 0
    assert w.weight["H"] == pytest.approx(h.importance)
    assert w.weight["D"] >= w.weight["H"]
    # Without an H row the heuristic (mean of the positive indirect importances) stays.
    plain = ImportanceModel("paper", "kitchen", COMPONENTS).weights(x)
    positive = [v for v in plain.importance.values() if v > 0]
    assert plain.weight["H"] == pytest.approx(np.mean(positive) if positive else 0.0)


def test_pic_metric_shows_the_h_row_of_the_pooled_set(capsys):
    import json

    from app.cli import main

    args = ["metric", "--x-d", "0.6", "--x-hg", "0.1", "--x-lg", "0.2", "--params", "pooled"]
    assert main(args) == 0
    text = capsys.readouterr().out
    h_line = [line for line in text.splitlines() if line.strip().startswith("H ")]
    x = Indicators.from_values(0.6, 0.1, 0.2, 0.1)
    h = evaluate_h(x, load_params("pooled"))
    assert len(h_line) == 1 and f"{h.importance:.6f}" in h_line[0]
    assert main(args + ["--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (view,) = doc["views"].values()
    assert view["H"]["importance"] == pytest.approx(h.importance)
    assert view["quality"]["gold"] == pytest.approx(view["quality"]["D+ID+IG+IS"] + h.importance)
    # The paper's sets have no H row: no H line, gold = D+ID+IG+IS.
    assert main(["metric", "--x-d", "0.6", "--x-hg", "0.1", "--x-lg", "0.2", "--params", "kitchen", "--json"]) == 0
    (view,) = json.loads(capsys.readouterr().out)["views"].values()
    assert "H" not in view and view["quality"]["gold"] == pytest.approx(view["quality"]["D+ID+IG+IS"])
