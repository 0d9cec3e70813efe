"""`pic bench`: a smoke run on a tiny budget writes every output; bad input writes nothing."""
import csv
import json
import re

import pytest

from app.cli import main
from cli_checks import one_line_error


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("PIC_CACHE_DIR", str(d))
    return d


def test_bench_smoke_run_writes_every_output(tmp_path, cache, capsys):
    out = tmp_path / "b"
    rc = main(["bench", "--scene", "cornell-glossy", "--budget", "0.2", "--repeats", "2", "--res", "16x16",
               "--reference-spp", "32", "--out", str(out), "--quiet"])
    assert rc == 0
    for name in ("bench.json", "bench.csv", "summary.txt", "cornell-glossy-main.png", ".pic-output"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "bench.json").read_text())
    assert doc["written_by"] == "pic bench" and not doc["interrupted"]
    policies = {"perceptual", "paper", "pooled", "balanced", "uniform", "full", "oracle"}
    with (out / "bench.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["policy"] for r in rows} == policies
    assert {"policy", "seconds", "flip", "rmse", "relmse"} <= set(rows[0])
    for r in rows:
        assert 0 <= float(r["flip"]) <= 1 and float(r["rmse"]) >= 0 and float(r["seconds"]) > 0
    assert {r["repeat"] for r in rows} == {"0", "1"}
    assert "full:main" not in doc["summary"] and "cornell-glossy:main" in doc["summary"]
    ref = doc["references"]["cornell-glossy:main"]
    assert ref["spp"] == 32 and ref["scoring"] in ("gl", "numpy")
    assert list(cache.glob("*.npz"))  # the reference is cached ...
    rc = main(["bench", "--scene", "cornell-glossy", "--budget", "0.1", "--repeats", "1", "--res", "16x16",
               "--reference-spp", "32", "--policies", "full", "--out", str(out), "--quiet"])
    assert rc == 0 and json.loads((out / "bench.json").read_text())["references"]["cornell-glossy:main"]["cached"]


def test_bench_interrupted_keeps_what_was_gathered(tmp_path, cache, monkeypatch, capsys):
    import app.measure.bench as bench

    calls = {"n": 0}
    real = bench.run_policy

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] > 1:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(bench, "run_policy", flaky)
    out = tmp_path / "b"
    rc = main(["bench", "--scene", "cornell-glossy", "--budget", "0.1", "--repeats", "1", "--res", "16x16",
               "--reference-spp", "16", "--policies", "full,balanced", "--out", str(out), "--quiet"])
    assert rc == 130
    doc = json.loads((out / "bench.json").read_text())
    assert doc["interrupted"] and {r["policy"] for r in doc["rows"]} == {"full"}
    assert (out / "bench.csv").read_text().startswith("scene,view,policy")


def test_bench_frame_rate_mode(tmp_path, cache, capsys):
    out = tmp_path / "f"
    rc = main(["bench", "--scene", "cornell-glossy", "--frame-rate", "20", "--seconds", "0.5", "--res", "16x16",
               "--out", str(out), "--quiet"])
    assert rc == 0
    doc = json.loads((out / "frame_rate.json").read_text())
    row = doc["rows"][0]
    assert row["target_ms"] == 50.0 and row["frames"] >= 3 and row["median_ms"] > 0
    assert (out / "frame_rate.csv").is_file()


def test_bench_denoise_adds_the_denoised_policies_and_counts_the_denoiser_in_the_clock(tmp_path, cache, capsys):
    out = tmp_path / "d"
    rc = main(["bench", "--scene", "cornell-glossy", "--budget", "0.2", "--repeats", "1", "--res", "32x24",
               "--reference-spp", "32", "--policies", "full", "--denoise", "--out", str(out), "--quiet"])
    assert rc == 0
    with (out / "bench.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["policy"] for r in rows} == {"full", "full+denoise", "components+denoise", "perceptual+denoise"}
    doc = json.loads((out / "bench.json").read_text())
    assert doc["config"]["denoise"] == "fast"
    for r in rows:
        dn = float(r["denoise_s"])
        assert (dn > 0) == r["policy"].endswith("+denoise")
    # a denoised row's clock is its session's (the checkpoint, as the full tracer's, to within
    # a frame's end: --fps 10) plus its denoise
    by = {(r["policy"], r["checkpoint"]): r for r in rows}
    for (policy, cp), r in by.items():
        traced = float(r["seconds"]) - float(r["denoise_s"])
        assert abs(traced - float(by[("full", cp)]["seconds"])) < 0.12, (policy, cp)


@pytest.mark.parametrize("bad,what", [
    (["--denoise", "best"], "--denoise"),
    (["--denoise", "--frame-rate", "10"], "--denoise"),
    (["--policies", "best"], "--policies"),
    (["--view", "nope"], "nope"),
    (["--importance", "magic"], "--importance"),
    (["--budget", "0"], "--budget"),
    (["--budget", "-1"], "--budget"),
    (["--fps", "0"], "--fps"),
    (["--fps", "-5"], "--fps"),
    (["--frame-rate", "0"], "--fps"),
])
def test_bench_bad_input_is_one_line_and_writes_nothing(tmp_path, cache, capsys, bad, what):
    out = tmp_path / "b"
    rc = main(["bench", "--scene", "cornell-glossy", "--res", "8x8", "--out", str(out), "--quiet", *bad])
    assert rc == 2
    assert what in one_line_error(capsys)
    assert not out.exists() and not list(tmp_path.glob(".b.*"))


def test_bench_unknown_scene(tmp_path, cache, capsys):
    assert main(["bench", "--scene", "nowhere", "--out", str(tmp_path / "b")]) == 2
    assert "nowhere" in capsys.readouterr().err


def test_extrapolating_a_nearly_flat_run_is_out_of_reach_not_an_overflow():
    from app.measure.bench import time_to_reach

    # FLIP falls by one part in 1e6 between the last two checkpoints: the power law through
    # them reaches a level 10 % lower only after e^(huge) seconds.
    rows = [{"seconds": 0.1, "flip": 0.5}, {"seconds": 0.2, "flip": 0.5 * (1 - 1e-6)}]
    assert time_to_reach(rows, 0.45, extrapolate=True) == float("inf")
    rows = [{"seconds": 0.1, "flip": 0.5}, {"seconds": 0.2, "flip": 0.4}]
    assert 0.2 < time_to_reach(rows, 0.3, extrapolate=True) < 1.0


def _finished_bars(stderr: str) -> list[str]:
    """The last state of every progress bar tqdm closed (each ends its line with a newline)."""
    return [line.rsplit("\r", 1)[-1] for line in stderr.split("\n") if "|" in line]


def test_bench_progress_is_one_wall_time_bar_per_stage_without_warnings(tmp_path, cache, capsys, monkeypatch):
    # The defect guarded against: one bar counted budget seconds over the whole run (0 % while
    # the reference rendered), and rounded increments ran past its total (TqdmWarning: clamping frac).
    import warnings

    from tqdm import TqdmWarning

    import app.measure.bench as bench

    real = bench.run_policy

    def overshooting(*a, **k):  # checkpoint seconds whose 3-decimal rounding overshoots the budget
        rows = real(*a, **k)
        tick = k.get("on_checkpoint")
        if tick is not None:
            for i in range(1, 40):
                tick({**rows[-1], "seconds": 0.0115 * i})
        return rows

    monkeypatch.setattr(bench, "run_policy", overshooting)
    out = tmp_path / "b"
    with warnings.catch_warnings():
        warnings.simplefilter("error", TqdmWarning)
        rc = main(["bench", "--scene", "cornell-glossy", "--budget", "0.2", "--repeats", "2", "--res", "16x16",
                   "--reference-spp", "16", "--policies", "full,balanced", "--out", str(out)])
    assert rc == 0
    bars = _finished_bars(capsys.readouterr().err)
    stages = [re.match(r"cornell-glossy:main (\w+).*?: +\d+%\|", b) for b in bars]
    assert [m.group(1) if m else b for m, b in zip(stages, bars)] == ["reference", "full", "balanced"], bars
    assert all("100%" in b for b in bars), bars
    # the policy bars count wall seconds: at least the two repeats' budgets
    for b in bars[1:]:
        done = float(b.split("|")[2].split("/")[0])
        assert done >= 2 * 0.2, b
