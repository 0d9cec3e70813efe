"""The metric-side commands' outputs: every output path is checked before any work, with
one line and exit 2; pic never replaces what it did not write (without --force)."""
import importlib
import json
import os

import numpy as np
import pytest

from app.cli import main
from app.files.outputs import MARKER, SIGNATURE
from metric import load_params
from metric.calibration import read_indicators_csv
from test_metric_cli import write_experiment
from cli_checks import file_tree, pic_refuses

UNWRITABLE_DIR = "/proc/pic-no-such-dir"  # not writable even by root


@pytest.fixture
def experiment(tmp_path):
    ranks, ind, _, _ = write_experiment(tmp_path, 6, 20, seed=3)
    return ranks, ind


@pytest.fixture
def no_rendering(monkeypatch):
    render_module = importlib.import_module("tracer.render")  # tracer.render is the function

    def refuse(*args, **kwargs):
        raise AssertionError("rendered before the output was checked")

    monkeypatch.setattr(render_module, "render", refuse)
    monkeypatch.setattr(render_module, "render_gbuffer", refuse)


# --- pic stimuli: a directory -------------------------------------------------------------

def stimuli(out, *extra):
    return ["stimuli", "--scene", "cornell", "--spp", "1", "--res", "8x8", "--out", str(out), "--quiet", *extra]


def test_stimuli_leaves_a_foreign_directory_alone(capsys, tmp_path, no_rendering):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.txt").write_text("x")
    before = file_tree(tmp_path)
    pic_refuses(capsys, stimuli(precious), "--out", "precious", "not written by pic", "--force")
    assert file_tree(tmp_path) == before and sorted(os.listdir(tmp_path)) == ["precious"]


def test_stimuli_refuses_a_file_the_current_directory_and_unwritable_places(capsys, tmp_path, monkeypatch,
                                                                              no_rendering):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    pic_refuses(capsys, stimuli(afile), "afile", "is a file")
    assert afile.read_text() == "keep" and sorted(os.listdir(tmp_path)) == ["afile"]
    monkeypatch.chdir(tmp_path)
    pic_refuses(capsys, stimuli("."), "current directory")
    pic_refuses(capsys, stimuli(f"{UNWRITABLE_DIR}/stim"), "--out", "cannot write there")
    pic_refuses(capsys, stimuli("/sys/pic-stim"), "--out", "cannot write there")


def test_stimuli_replaces_its_own_output_and_force_replaces_a_foreign_one(capsys, tmp_path):
    out = tmp_path / "stim"
    assert main(stimuli(out)) == 0
    assert (out / MARKER).is_file() and json.loads((out / "manifest.json").read_text())["written_by"] == \
        "pic stimuli"
    assert (out / "indicators.csv").read_text().startswith(f"# {SIGNATURE} stimuli")
    assert read_indicators_csv(out / "indicators.csv")  # the comment line is skipped
    (out / "notes.txt").write_text("the user's")
    assert main(stimuli(out)) == 0  # rerunning the same command works, and keeps the user's file
    assert (out / "notes.txt").read_text() == "the user's"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("x")
    assert main(stimuli(foreign, "--force")) == 0
    assert not (foreign / "notes.txt").exists() and (foreign / MARKER).is_file()
    capsys.readouterr()
    leftovers = [p for p in os.listdir(tmp_path) if p.startswith(".")]
    assert leftovers == []


# --- pic scale ------------------------------------------------------------------------------

def test_scale_checks_out_before_reading(capsys, tmp_path, experiment, monkeypatch):
    ranks, _ = experiment
    missing = tmp_path / "missing.csv"
    # The output is checked first: the error names --out, not the missing input.
    pic_refuses(capsys, ["scale", "--ranks", str(missing), "--out", f"{UNWRITABLE_DIR}/s.json"],
                   "--out", "cannot write there")
    pic_refuses(capsys, ["scale", "--ranks", str(ranks), "--out", "/sys/pic-s.json"], "cannot write there")
    monkeypatch.chdir(tmp_path)
    pic_refuses(capsys, ["scale", "--ranks", str(ranks), "--out", "."], "--out .", "is a directory")
    mine = tmp_path / "mine.json"
    mine.write_text('{"my": "data"}')
    pic_refuses(capsys, ["scale", "--ranks", str(ranks), "--out", str(mine)], "not written by pic", "--force")
    assert mine.read_text() == '{"my": "data"}'
    assert main(["scale", "--ranks", str(ranks), "--out", str(mine), "--force"]) == 0
    doc = json.loads(mine.read_text())
    assert doc["written_by"] == "pic scale" and len(doc["sets"]) == 6
    assert main(["scale", "--ranks", str(ranks), "--out", str(mine)]) == 0  # its own file: replaced


def test_scale_inputs_that_are_directories_or_missing(capsys, tmp_path):
    pic_refuses(capsys, ["scale", "--ranks", str(tmp_path)], str(tmp_path), "is a directory")
    pic_refuses(capsys, ["scale", "--matrix", str(tmp_path)], "is a directory")
    pic_refuses(capsys, ["scale", "--ranks", str(tmp_path / "none.csv")], "none.csv", "no such file")


# --- pic calibrate ---------------------------------------------------------------------------

def test_calibrate_checks_out_and_report_before_any_work(capsys, tmp_path, experiment):
    ranks, ind = experiment
    missing = str(tmp_path / "missing.csv")
    base = ["calibrate", "--ranks", missing, "--indicators", str(ind)]
    pic_refuses(capsys, base + ["--out", f"{UNWRITABLE_DIR}/fit.toml"], "--out", "cannot write there")
    pic_refuses(capsys, base + ["--out", str(tmp_path / "fit.json")], "--out", "should end in .toml")
    pic_refuses(capsys, base + ["--out", str(tmp_path / "fit.toml"), "--report", "/sys/pic-r.json"],
                   "--report", "cannot write there")
    pic_refuses(capsys, base + ["--out", str(tmp_path / "f.toml"), "--report", str(tmp_path / "f.toml")],
                   "--report", "same file as --out")
    pic_refuses(capsys, base + ["--out", str(tmp_path), "--report", str(tmp_path / "r.json")], "--out")
    pic_refuses(capsys, base + ["--out", str(tmp_path / "fit.toml"), "--report", str(tmp_path)],
                   "--report", "is a directory")
    mine = tmp_path / "mine.toml"
    mine.write_text("# my notes\n")
    pic_refuses(capsys, base + ["--out", str(mine)], "not written by pic")
    assert mine.read_text() == "# my notes\n"
    assert not (tmp_path / "fit.toml").exists()


def test_calibrate_writes_signed_files_that_read_back(capsys, tmp_path, experiment):
    ranks, ind = experiment
    out, report = tmp_path / "fit.toml", tmp_path / "report.json"
    argv = ["calibrate", "--ranks", str(ranks), "--indicators", str(ind), "--c", "office", "--out", str(out),
            "--report", str(report)]
    assert main(argv) == 0
    assert out.read_text().splitlines()[0].startswith(f"# {SIGNATURE} calibrate")
    assert np.all(np.isfinite(load_params(out).w))
    assert json.loads(report.read_text())["written_by"] == "pic calibrate"
    assert main(argv) == 0  # both are pic's now: rerun replaces them
    capsys.readouterr()


def test_calibrate_inputs_that_are_directories(capsys, tmp_path, experiment):
    ranks, ind = experiment
    out = str(tmp_path / "fit.toml")
    pic_refuses(capsys, ["calibrate", "--ranks", str(tmp_path), "--indicators", str(ind), "--out", out],
                   "is a directory")
    pic_refuses(capsys, ["calibrate", "--scale", str(tmp_path), "--indicators", str(ind), "--out", out],
                   "is a directory")
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks), "--indicators", str(tmp_path), "--out", out],
                   "is a directory")
    pic_refuses(capsys, ["calibrate", "--ranks", str(ranks), "--indicators", str(ind), "--c",
                            str(tmp_path) + "/", "--out", out], "is a directory")


# --- pic metric --indicators-csv ------------------------------------------------------------

def test_metric_indicators_csv_is_checked_before_the_scene_is_loaded(capsys, tmp_path, no_rendering):
    # A scene that does not exist: the error is about the CSV, so it was checked first.
    scene = ["metric", "--scene", "no-such-scene"]
    pic_refuses(capsys, scene + ["--indicators-csv", f"{UNWRITABLE_DIR}/x.csv"], "--indicators-csv",
                   "cannot write there")
    pic_refuses(capsys, scene + ["--indicators-csv", str(tmp_path)], "--indicators-csv", "is a directory")
    mine = tmp_path / "mine.csv"
    mine.write_text("a,b\n1,2\n")
    pic_refuses(capsys, scene + ["--indicators-csv", str(mine)], "not written by pic")
    assert mine.read_text() == "a,b\n1,2\n"
    pic_refuses(capsys, ["metric", "--x-d", "1", "--x-hg", "0", "--x-lg", "0", "--params", str(tmp_path)],
                   "is a directory")


def test_metric_indicators_csv_round_trip_through_calibrate_reader(capsys, tmp_path):
    csv = tmp_path / "ind.csv"
    assert main(["metric", "--x-d", "0.6", "--x-hg", "0.1", "--x-lg", "0.2", "--indicators-csv", str(csv)]) == 0
    assert csv.read_text().startswith(f"# {SIGNATURE} metric")
    assert read_indicators_csv(csv)["cli"].x_lg == pytest.approx(0.2)
    assert main(["metric", "--x-d", "0.5", "--x-hg", "0.1", "--x-lg", "0.2", "--indicators-csv", str(csv)]) == 0
    assert read_indicators_csv(csv)["cli"].x_d == pytest.approx(0.5)
    capsys.readouterr()
