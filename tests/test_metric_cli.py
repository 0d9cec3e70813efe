"""`pic metric`, `pic scale`, `pic calibrate`, `pic stimuli` through app.cli.main."""
import json

import numpy as np
import pytest

from app.cli import main
from metric import load_params
from metric.model import COMPOSITES, estimate_r2, importance_eq12
from test_metric_calibration import TRUE_C, TRUE_W, view_scale_values
from test_metric_scaling import thurstone_ranks
from cli_checks import pic_refuses

NAMES = list(COMPOSITES)


def run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_metric_from_given_indicators(capsys):
    doc = run_json(capsys, ["metric", "--x-d", "0.8", "--x-hg", "0", "--x-lg", "0.2", "--params", "office", "--json"])
    view = doc["views"]["cli"]
    assert view["r2"] == pytest.approx(6.07 - 5.26 * 0.8 - 4.74 * 0.2)
    assert set(view["quality"]) == set(NAMES)
    # x_s = 0: no specular lobe, so IS is absent (importance exactly 0), not a clamp.
    assert view["importance"]["IS"] == 0.0 and view["flags"] == ["absent:IS"]
    assert view["present"] == {"ID": True, "IG": True, "IS": False} and not view["extrapolated"]
    assert set(view["sensitivity"]["ID"]) == {"d_x_d", "d_x_hg", "d_x_lg"}
    assert main(["metric", "--x-d", "0.5", "--x-hg", "0.2", "--x-lg", "0.2", "--params", "kitchen"]) == 0
    table = capsys.readouterr().out
    assert "params kitchen" in table and "d/dx_hg" in table and "gold" in table


def test_metric_bad_input(capsys, tmp_path):
    pic_refuses(capsys, ["metric", "--x-d", "0.9", "--x-hg", "0.2", "--x-lg", "0.1"], "exceeds 1")
    pic_refuses(capsys, ["metric", "--x-d", "0.9"], "--x-hg")
    pic_refuses(capsys, ["metric", "--x-d", "0.5", "--x-hg", "0", "--x-lg", "0", "--params", "attic"],
                      "no parameter set named 'attic'")
    bad = tmp_path / "p.toml"
    bad.write_text('name = "p"\n[r2]\nc_1 = 1\n')
    pic_refuses(capsys, ["metric", "--x-d", "0.5", "--x-hg", "0", "--x-lg", "0", "--params", str(bad)],
                      "p.toml", "r2.c_d")


def test_metric_bench(capsys):
    doc = run_json(capsys, ["metric", "--bench", "--size", "64", "--repeats", "5", "--json"])
    assert doc["size"] == 64 and doc["median_ms"] > 0


def write_experiment(tmp_path, n_views, subjects, seed=0, x_hg_zero=False):
    """Ranks CSV and indicators CSV of a synthetic experiment (Case V observers)."""
    rng = np.random.default_rng(seed)
    x = rng.dirichlet([6, 2, 2, 1], n_views)
    if x_hg_zero:
        x[:, 0] += x[:, 1]
        x[:, 1] = 0.0
    r2 = estimate_r2(x[:, :3], TRUE_C)
    a = importance_eq12(x[:, :3], r2, TRUE_W)
    lines = ["subject,set,image,rank"]
    for v in range(n_views):
        ranks = thurstone_ranks(view_scale_values(0.0, a[v]), subjects, rng)
        for s, row in enumerate(ranks):
            lines += [f"s{s},v{v},{name},{int(r)}" for name, r in zip(NAMES, row)]
    ranks_csv = tmp_path / "ranks.csv"
    ranks_csv.write_text("\n".join(lines) + "\n")
    ind_csv = tmp_path / "ind.csv"
    ind_csv.write_text("view,x_d,x_hg,x_lg,x_s\n" + "".join(
        f"v{v},{float(x[v, 0])!r},{float(x[v, 1])!r},{float(x[v, 2])!r},{float(x[v, 3])!r}\n" for v in range(n_views)))
    return ranks_csv, ind_csv, x, a


def test_scale_then_calibrate_round_trip(capsys, tmp_path):
    ranks_csv, ind_csv, x, a = write_experiment(tmp_path, 8, 300)
    scale_json = tmp_path / "scale.json"
    assert main(["scale", "--ranks", str(ranks_csv), "--out", str(scale_json)]) == 0
    capsys.readouterr()
    doc = json.loads(scale_json.read_text())
    assert set(doc["sets"]) == {f"v{v}" for v in range(8)}
    for entry in doc["sets"].values():
        assert min(entry["scale"].values()) == 0.0 and set(entry["scale"]) == set(NAMES)
    out = tmp_path / "fit.toml"
    report = run_json(capsys, ["calibrate", "--scale", str(scale_json), "--indicators", str(ind_csv),
                               "--c", "office", "--exclude", "v7", "--name", "synthetic", "--out", str(out),
                               "--json"])
    assert report["views"] == [f"v{v}" for v in range(7)] and report["excluded"] == ["v7"]
    fitted = load_params(out)
    assert fitted.name == "synthetic" and fitted.c.tolist() == load_params("office").c.tolist()
    assert np.all(np.isfinite(fitted.w))
    for comp in ("ID", "IG", "IS"):
        fit = report["eq12"][comp]
        assert fit["condition_number"] is not None and fit["rank"] == 5
        assert set(fit["loo_errors"]) == set(report["views"])
    # Per-view importances follow the truth (300 subjects per view).
    got = np.array([[report["view_fits"][f"v{v}"][f"a_{c}"] for c in ("ID", "IG", "IS")] for v in range(7)])
    assert np.corrcoef(got.ravel(), a[:7].ravel())[0, 1] > 0.95
    # The same from the ranks directly, fitting c too.
    assert main(["calibrate", "--ranks", str(ranks_csv), "--indicators", str(ind_csv),
                 "--out", str(tmp_path / "fit2.toml")]) == 0
    assert "eq 13" in capsys.readouterr().out


def test_calibrate_singular_design_warns(capsys, tmp_path):
    ranks_csv, ind_csv, _, _ = write_experiment(tmp_path, 6, 50, seed=1, x_hg_zero=True)
    assert main(["calibrate", "--ranks", str(ranks_csv), "--indicators", str(ind_csv), "--c", "kitchen",
                 "--out", str(tmp_path / "fit.toml")]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "x_hg is zero in every view" in err
    assert np.all(load_params(tmp_path / "fit.toml").w[:, 3] == 0.0)


def test_calibrate_and_scale_bad_input(capsys, tmp_path):
    ranks_csv, ind_csv, _, _ = write_experiment(tmp_path, 3, 20, seed=2)
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks_csv), "--indicators", str(ind_csv),
                               "--out", str(tmp_path / "f.toml")], "3 views for 4 parameters")
    dup = tmp_path / "dup.csv"
    dup.write_text("subject,set,image,rank\na,v0,D,1\na,v0,D+ID,2\na,v0,D,3\n")
    pic_refuses(capsys, ["scale", "--ranks", str(dup)], "dup.csv", "row 4", "ranks image 'D' twice")
    malformed = tmp_path / "bad.csv"
    malformed.write_text("subject,set,image\na,v0,D\n")
    pic_refuses(capsys, ["scale", "--ranks", str(malformed)], "bad.csv", "row 1", "rank")
    unknown = tmp_path / "unknown.csv"
    unknown.write_text("subject,set,image,rank\n" + "".join(
        f"{subject},v0,{n},{k + 1}\n" for subject in "ab" for k, n in enumerate(NAMES[:-1] + ["silver"])))
    pic_refuses(capsys, ["calibrate", "--ranks", str(unknown), "--indicators", str(ind_csv),
                               "--out", str(tmp_path / "f.toml")], "unknown.csv", "unknown item 'silver'")
    missing_view = tmp_path / "ind2.csv"
    missing_view.write_text("view,x_d,x_hg,x_lg\nv0,0.5,0.2,0.2\n")
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks_csv), "--indicators", str(missing_view),
                               "--out", str(tmp_path / "f.toml")], "ind2.csv", "no indicators for view 'v1'")
    bad_ind = tmp_path / "ind3.csv"
    bad_ind.write_text("view,x_d,x_hg,x_lg\nv0,0.5,0.6,0.2\n")
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks_csv), "--indicators", str(bad_ind),
                               "--out", str(tmp_path / "f.toml")], "ind3.csv", "row 2", "exceeds 1")
    matrix = tmp_path / "m.csv"
    matrix.write_text("a,b\n0.5,1\n0,0.5\n")
    pic_refuses(capsys, ["scale", "--matrix", str(matrix)], "m.csv", "--judgements")
    doc = run_json(capsys, ["scale", "--matrix", str(matrix), "--judgements", "10"])
    assert np.isfinite(doc["sets"]["m"]["scale"]["b"])
