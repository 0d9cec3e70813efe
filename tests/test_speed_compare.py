"""`pic speed --compare mitsuba`: the equal-time comparison runs end to end, its noise
subtraction is unbiased, and without Mitsuba it says so in one line (no timing is asserted)."""
import json
import math
import sys

import numpy as np
import pytest

from app.cli import main
from app.cli.commands.speed import MISSING_MITSUBA
from app.measure.speed import loglog_at, relmse_corrected, time_to_reach


def _mitsuba_llvm():
    try:
        from app.measure.mitsuba_scene import import_mitsuba

        return import_mitsuba(("llvm_ad_rgb",))
    except ImportError as exc:
        pytest.skip(f"mitsuba llvm_ad_rgb not importable ({exc}); install with pip install -e '.[test]'")


def _finite_positive(row, keys):
    return all(isinstance(row[k], float) and math.isfinite(row[k]) and row[k] > 0 for k in keys)


def test_compare_prints_both_renderers_with_finite_numbers(tmp_path, capfd):
    _mitsuba_llvm()
    out, cache = tmp_path / "compare.json", tmp_path / "cache"
    args = ["speed", "--compare", "mitsuba", "--scenes", "cornell", "--res", "32x32", "--seconds", "0.15",
            "--repeats", "2", "--reference-spp", "1024", "--cache", str(cache)]
    assert main(args + ["--json", str(out)]) == 0
    table = capfd.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["written_by"].startswith("pic speed")
    rows = doc["rows"]
    assert [r["renderer"] for r in rows] == ["pic gold", "pic gold (separate)", "pic gold (shared-primary)", "pic full",
                                            "mitsuba llvm_ad_rgb"]
    assert "llvm_ad_rgb, Dr.Jit" in table.splitlines()[0]  # the thread line
    for r in rows:
        assert r["renderer"] in table and r["scene"] == "cornell" and r["resolution"] == [32, 32]
        assert _finite_positive(r, ("spp", "samples_per_s", "relmse", "relmse_se", "relmse_raw", "flip",
                                    "efficiency", "ratio", "relmse_x_spp", "time_ratio", "warmup_s"))
        assert r["relmse"] < r["relmse_raw"]  # the reference's own noise is subtracted
        assert r["efficiency"] == pytest.approx(1.0 / (r["relmse"] * r["seconds"]))
        assert r["slope"] < 0  # more samples, less error
        assert len(r["repeats"]) == 2
        for run in r["repeats"]:
            cps = run["checkpoints"]
            assert [c["spp"] for c in cps] == [2 ** i for i in range(len(cps))]  # doubling
            assert cps[-1]["seconds"] >= 0.15 > (cps[-2]["seconds"] if len(cps) > 1 else 0.0)
        ref = r["reference"]
        assert ref["spp"] == 1024 and ref["relmse_subtracted"] > 0 and not ref["cached"]
    assert rows[-1]["ratio"] == 1.0 and rows[-1]["time_ratio"] == pytest.approx(1.0)
    # A rerun finds the reference in the cache.
    assert main(args + ["--pic", "full", "--repeats", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [r["renderer"] for r in doc["rows"]] == ["pic full", "mitsuba llvm_ad_rgb"]
    assert doc["rows"][0]["reference"]["cached"]
    # Mitsuba's ldsampler rounds a pass up to a square power of two: the passes are counted
    # (and weighted) by what was rendered, without Mitsuba's warning at each rounded pass
    # (its logger writes to the file descriptors).  pic with the independent sampler is labelled so.
    capfd.readouterr()
    assert main(args + ["--pic", "full", "--repeats", "1", "--sampler", "independent", "--mitsuba-sampler",
                        "ldsampler", "--json", str(out)]) == 0
    printed = capfd.readouterr()
    assert "mitsuba llvm_ad_rgb [ldsampler]" in printed.out
    assert "rounding to" not in printed.out + printed.err
    rows = json.loads(out.read_text())["rows"]
    assert [r["renderer"] for r in rows] == ["pic full [independent]", "mitsuba llvm_ad_rgb [ldsampler]"]
    spp = [c["spp"] for c in rows[1]["repeats"][0]["checkpoints"]]
    steps = np.diff([0] + spp)
    assert len(spp) >= 3 and all(s > 0 and 4 ** round(math.log(s, 4)) == s for s in steps), spp
    assert _finite_positive(rows[1], ("relmse", "efficiency", "relmse_x_spp"))


def test_compare_against_mitsuba_scalar_variant(tmp_path, capsys):
    """--mitsuba-variant scalar_rgb: Mitsuba's one-path-at-a-time C++ renders the same scene,
    labelled by the variant it really ran (the thread line and the row)."""
    pytest.importorskip("mitsuba")
    out = tmp_path / "compare.json"
    assert main(["speed", "--compare", "mitsuba", "--mitsuba-variant", "scalar_rgb", "--scenes", "cornell",
                 "--res", "16x16", "--seconds", "0.1", "--repeats", "1", "--reference-spp", "256",
                 "--pic", "full", "--cache", str(tmp_path / "cache"), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "scalar_rgb, Dr.Jit" in table.splitlines()[0]
    rows = json.loads(out.read_text())["rows"]
    assert [r["renderer"] for r in rows] == ["pic full", "mitsuba scalar_rgb"]
    for r in rows:
        assert _finite_positive(r, ("spp", "samples_per_s", "relmse", "flip", "efficiency", "ratio"))
    assert rows[-1]["ratio"] == 1.0
    with pytest.raises(SystemExit) as exit_:  # argparse: only the variants compared here
        main(["speed", "--compare", "mitsuba", "--mitsuba-variant", "cuda_ad_rgb", "--res", "16x16"])
    assert exit_.value.code == 2 and "invalid choice: 'cuda_ad_rgb'" in capsys.readouterr().err


def test_compare_scene_choice_and_bad_arguments(capsys):
    _mitsuba_llvm()
    from app.measure.mitsuba_scene import load_compare_scene
    from tracer import lobes as L

    glossy = load_compare_scene("cornell-glossy")  # the Phong block as GGX alpha 0.2
    tall = glossy.materials[glossy.material_names.index("tall_block")]
    assert glossy.name == "cornell-glossy-ggx" and tall[L.GLOSSY_MODEL] == L.GGX and tall[L.ALPHA_X] == 0.2
    base = ["speed", "--compare", "mitsuba", "--res", "16x16"]
    for extra, word in ((["--scenes", "office"], "smooth shading normals"), (["--pic", "gold,xx"], "xx"),
                        (["--spp", "8"], "--spp"), (["--seconds", "0"], "--seconds"),
                        (["--scenes", "nosuch"], "nosuch")):
        assert main(base + extra) == 2, extra
        err = capsys.readouterr()
        assert len(err.err.strip().splitlines()) == 1 and word in err.err and err.out == "", extra


def test_without_mitsuba_one_line_and_exit_2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba -> ImportError
    assert main(["speed", "--compare", "mitsuba", "--res", "16x16"]) == 2
    err = capsys.readouterr()
    assert err.err.strip() == MISSING_MITSUBA and err.out == ""
    assert MISSING_MITSUBA == "pic speed: --compare mitsuba needs the test extra (pip install -e .[test])"


@pytest.mark.parametrize("noise", ["gaussian", "gamma"])
def test_noise_subtraction_is_unbiased(noise):
    """Independent noisy images x (the render) and a, b (the reference's halves) of a known
    truth mu: the corrected relMSE equals the exact mean((x - mu)^2 / (r^2 + eps)) within its
    measured standard error, on every seed, while the uncorrected one is off by the reference's
    variance (many standard errors)."""
    rng = np.random.default_rng(7)
    shape = (128, 128, 3)
    mu = rng.uniform(0.05, 2.0, shape)
    sx, sr = 0.1 * mu, 0.04 * mu  # r = (a + b) / 2 has sd sr, each half sqrt(2) sr

    def noisy(sd):
        if noise == "gaussian":
            return mu + sd * rng.standard_normal(shape)
        k = (mu / sd) ** 2  # gamma with mean mu and sd sd: skewed, like Monte Carlo means
        return rng.gamma(k, mu / k)

    misses = []
    for _ in range(8):
        x, a, b = noisy(sx), noisy(np.sqrt(2) * sr), noisy(np.sqrt(2) * sr)
        rel, se, raw = relmse_corrected(x, a, b)
        r = 0.5 * (a + b)
        exact = float(np.mean((x - mu) ** 2 / (r * r + 0.01)))
        misses.append((rel - exact) / se)
        print(f"{noise}: corrected {rel:.5f} exact {exact:.5f} se {se:.5f} raw {raw:.5f}")
        assert abs(rel - exact) < 3.0 * se, (rel, exact, se)
        assert (raw - exact) / se > 10.0  # the bias the subtraction removes
    assert abs(np.mean(misses)) < 3.0 / np.sqrt(len(misses))  # no drift over seeds either


def test_noise_subtraction_is_the_bench_form():
    """relmse_corrected is bench.Scorer's relative MSE (same subtraction, same eps)."""
    from app.measure import bench

    rng = np.random.default_rng(3)
    mu = rng.uniform(0.0, 3.0, (24, 24, 3))
    a, b = (mu + 0.2 * rng.standard_normal(mu.shape) for _ in range(2))
    ref = bench.Reference({"D": a.astype(np.float32)}, {"D": b.astype(np.float32)}, 2, None)
    x = mu + 0.3 * rng.standard_normal(mu.shape)
    scored = bench.Scorer(ref, use_gl=False).score(x)
    rel, _, raw = relmse_corrected(x, a.astype(np.float32), b.astype(np.float32))
    assert rel == pytest.approx(scored["relmse"], rel=1e-9) and raw == pytest.approx(scored["relmse_raw"])


def test_loglog_interpolation_and_time_to_reach():
    ts = [0.5, 1.0, 2.0, 4.0]
    ys = [3.0 / t for t in ts]  # relMSE ~ 1/t
    assert loglog_at(ts, ys, 3.0) == pytest.approx(1.0)
    assert loglog_at(ts, ys, 8.0) == pytest.approx(3.0 / 8.0)  # extrapolated along the last two
    assert loglog_at(ts, ys, 0.25) == pytest.approx(12.0)
    run = {"seconds": 4.0, "relmse": 0.75, "slope": -1.0}
    assert time_to_reach(run, 0.75 / 5.8) == pytest.approx(4.0 * 5.8)
    assert time_to_reach({**run, "slope": 0.1}, 0.1) == math.inf
