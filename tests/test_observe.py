"""`pic observe`: the machine observer (FLIP + Case V noise), the command on a tiny run, its cache
and its refusals.  The dask executor is tested in test_observe_dask.py."""
import csv
import json

import numpy as np
import pytest

from app.cli import main
from app.observe.jobs import RenderSpec, job_seed
from app.observe.observer import judge_stimuli, rank_scores, score_images
from metric.model import COMPOSITES
from cli_checks import one_line_error

NAMES = list(COMPOSITES)


# ---------------------------------------------------------------------------- the observer
def reference_image(h=48, w=48):
    """A smooth HDR image with some structure (a gradient, a bright disc, stripes)."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    base = 0.2 + 0.6 * x[..., None] * np.array([1.0, 0.8, 0.6])
    disc = ((x - 0.6) ** 2 + (y - 0.4) ** 2 < 0.03)[..., None] * np.array([3.0, 2.5, 2.0])
    stripes = (0.1 * (np.sin(40 * y) > 0))[..., None]
    return base + disc + stripes


def degraded_set(kind):
    ref = reference_image()
    rng = np.random.default_rng(1)
    images = {}
    if kind == "noise":
        for i, sigma in enumerate((0.02, 0.05, 0.1, 0.2, 0.4)):
            images[f"n{i}"] = np.maximum(ref + sigma * rng.standard_normal(ref.shape), 0.0)
    else:
        from scipy.ndimage import gaussian_filter

        for i, sigma in enumerate((0.5, 1.0, 2.0, 4.0)):
            images[f"b{i}"] = gaussian_filter(ref, (sigma, sigma, 0))
    return ref, images


@pytest.mark.parametrize("observer", ["hdr-flip", "ldr-flip"])
@pytest.mark.parametrize("kind", ["noise", "blur"])
def test_observer_orders_a_known_degradation(observer, kind):
    ref, images = degraded_set(kind)
    exposure = 0.5
    scores, params = score_images(images, exposure, ref, exposure, observer=observer, ppd=67.0)
    values = [scores[n] for n in images]  # images are in increasing degradation
    assert all(np.diff(values) > 0), scores
    assert params["ppd"] == 67.0
    if observer == "hdr-flip":  # the exposure range is made explicit, computed once from the reference
        assert params["startExposure"] <= params["stopExposure"] and params["numExposures"] >= 2
    # Noise 0: exactly that order, rank 1 = lowest quality = the most degraded image.
    ranks = rank_scores(scores, 0.0, np.random.default_rng(5))
    assert [ranks[n] for n in images] == [float(r) for r in range(len(images), 0, -1)]
    # The reference itself scores 0.
    same, _ = score_images({"ref": ref}, exposure, ref, exposure, observer=observer)
    assert same["ref"] == pytest.approx(0.0, abs=1e-6)


def test_observer_noise_shuffles_and_is_seeded():
    scores = {f"i{k}": 0.1 + 0.01 * k for k in range(9)}
    exact = [rank_scores(scores, 0.0, np.random.default_rng(s)) for s in range(20)]
    assert all(r == exact[0] for r in exact)
    assert [exact[0][f"i{k}"] for k in range(9)] == [9.0 - k for k in range(9)]
    noisy = [rank_scores(scores, 1.0, np.random.default_rng(s)) for s in range(20)]
    assert sum(r != exact[0] for r in noisy) >= 18  # a large noise shuffles (almost) every ranking
    assert rank_scores(scores, 1.0, np.random.default_rng(3)) == noisy[3]  # same seed, same ranking
    # Small noise relative to the spacing keeps the order; preference of a pair is graded in between.
    assert rank_scores(scores, 1e-4, np.random.default_rng(0)) == exact[0]
    first_better = np.mean([rank_scores({"a": 0.10, "b": 0.11}, 0.01, np.random.default_rng(s))["a"] == 2.0
                            for s in range(400)])
    assert 0.65 < first_better < 0.87  # Phi(0.01 / (0.01 sqrt 2)) = 0.76
    with pytest.raises(ValueError):
        rank_scores(scores, -1.0)


def test_rank_ties_get_the_average_rank():
    ranks = rank_scores({"D": 0.3, "D+IG": 0.3, "gold": 0.1}, 0.0)
    assert ranks == {"D": 1.5, "D+IG": 1.5, "gold": 3.0}


def test_judge_stimuli_gold_equal_to_the_reference_is_best():
    rng = np.random.default_rng(2)
    shape = (24, 24, 3)
    albedo = np.full(shape, 0.5) * np.array([0.9, 0.7, 0.6])
    comps = {"D": reference_image(24, 24), "ID": 0.3 + 0.05 * rng.random(shape),
             "IG": 0.05 * rng.random(shape), "IS": np.zeros(shape), "H": 0.01 * rng.random(shape)}
    gold = sum(comps.values())
    for exposure in ("reference", "subject"):
        out = judge_stimuli(comps, albedo, gold, observer="hdr-flip", exposure=exposure)
        assert list(out["flip"]) == NAMES
        assert out["flip"]["gold"] == pytest.approx(0.0, abs=1e-6)
        assert min(out["flip"], key=out["flip"].get) == "gold"
        assert out["exposure"] == pytest.approx(out["reference_exposure"])  # same gold, same exposure
        # IS is zero, so D+IS is D (after the same equalisation): the same score.
        assert out["flip"]["D+IS"] == pytest.approx(out["flip"]["D"])
    with pytest.raises(ValueError):
        judge_stimuli(comps, albedo, gold, exposure="max")


def test_job_seeds_are_deterministic_and_distinct():
    seeds = {job_seed(0, "cornell", "main", v, s) for v in range(3) for s in (1, 2, 3, "reference")}
    assert len(seeds) == 12
    assert job_seed(0, "cornell", "main", 1, 2) == job_seed(0, "cornell", "main", 1, 2)
    assert job_seed(1, "cornell", "main", 1, 2) != job_seed(0, "cornell", "main", 1, 2)
    spec = RenderSpec("cornell", "cornell", "main", 0, 0, "subject-1", 2, (16, 16), 7)
    assert spec.label == "cornell-main-v0-subject-1-16x16-2spp"


# ---------------------------------------------------------------------------- the command
TINY = ["observe", "--subjects", "2", "--spp", "2", "--res", "16x16", "--quiet"]
TWO_SCENES = ["--scenes", "cornell", "cornell-glossy"]
SETS = [f"{scene}/main/v{i}" for scene in ("cornell", "cornell-glossy") for i in range(5)]


def observe(capsys, out, cache, *extra, variants=5, scenes=("cornell",)):
    assert main(TINY + ["--scenes", *scenes, "--variants", str(variants), "--out", str(out),
                        "--cache", str(cache), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """cornell and cornell-glossy, variants 0-4 (10 sets: eq 12 needs 5 views, the pooled fit 2
    scenes and 5 sets per present component), 2 subjects, 16x16, spp 2 (reference 16)."""
    root = tmp_path_factory.mktemp("observe")
    out, cache = root / "obs", root / "cache"
    argv = TINY + TWO_SCENES + ["--variants", "5", "--out", str(out), "--cache", str(cache), "--json"]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(argv) == 0
    return {"root": root, "out": out, "cache": cache, "argv": argv, "summary": json.loads(buf.getvalue())}


def read_ranks(out):
    with open(out / "ranks.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_observe_tiny_run_files(tiny_run):
    out, summary = tiny_run["out"], tiny_run["summary"]
    assert summary["sets"] == 10 and summary["run"]["renders"] == 30 and summary["run"]["judgements"] == 20
    assert sorted(p.name for p in out.iterdir()) == [".pic-output", "indicators.csv", "observations.json",
                                                     "ranks.csv"]
    rows = read_ranks(out)
    assert len(rows) == 10 * 2 * 9 and list(rows[0]) == ["subject", "set", "image", "rank"]
    assert list(dict.fromkeys(r["set"] for r in rows)) == SETS
    for s in SETS:
        for subject in ("1", "2"):
            got = {r["image"]: float(r["rank"]) for r in rows if r["set"] == s and r["subject"] == subject}
            assert set(got) == set(NAMES) and sorted(got.values()) == pytest.approx(list(range(1, 10)))

    doc = json.loads((out / "observations.json").read_text())
    assert doc["written_by"] == "pic observe"
    prov = doc["provenance"]
    for key in ("scenes", "views", "variants", "subjects", "spp", "reference_spp", "res", "observer", "ppd",
                "observer_noise", "seed", "pic_version"):
        assert key in prov, key
    assert prov["reference_spp"] == 16 and prov["res"] == [16, 16] and prov["observer"] == "hdr-flip"
    assert prov["views"] == {"cornell": ["main"], "cornell-glossy": ["main"]} and prov["variants"] == 5
    assert list(doc["sets"]) == SETS
    entry = doc["sets"]["cornell/main/v0"]
    assert entry["variant"] == {"index": 0, "description": "shipped materials", "params": {}}
    assert entry["metric_params"] == "office" and entry["scene"] == "cornell" and entry["view"] == "main"
    assert entry["lobes"] == {"d": True, "hg": False, "lg": False, "s": False}  # cornell is diffuse
    assert entry["components_present"] == {"ID": True, "IG": False, "IS": False}
    assert set(entry["luminance_share"]) == {"D", "ID", "IG", "IS", "H"}
    assert entry["luminance_share"]["IG"] == 0.0 and 0.0 < entry["luminance_share"]["ID"] < 1.0
    assert list(entry["images"]) == NAMES
    for s in SETS:
        e = doc["sets"][s]
        assert sum(e["luminance_share"].values()) == pytest.approx(1.0)
        assert e["indicators"]["lobes"] == e["lobes"]
        for image in e["images"].values():
            per = image["flip_per_subject"]
            assert set(per) == {"1", "2"} and image["flip"] == pytest.approx(np.mean(list(per.values())))
    assert [doc["sets"][s]["variant"]["index"] for s in SETS] == list(range(5)) * 2
    assert doc["sets"]["cornell/main/v1"]["variant"]["params"]  # a drawn variant says what it drew

    with open(out / "indicators.csv") as f:
        lines = f.read().splitlines()
    assert lines[0].startswith("# written by pic observe") and lines[1] == "view,x_d,x_hg,x_lg,x_s"
    assert [line.split(",")[0] for line in lines[2:]] == SETS


def test_observe_output_feeds_scale_calibrate_and_pool(capsys, tiny_run):
    out, root = tiny_run["out"], tiny_run["root"]
    scale_out = root / "scale.json"
    assert main(["scale", "--ranks", str(out / "ranks.csv"), "--out", str(scale_out)]) == 0
    scale = json.loads(scale_out.read_text())
    assert list(scale["sets"]) == SETS and set(scale["sets"][SETS[0]]["scale"]) == set(NAMES)
    capsys.readouterr()
    fit = root / "fit.toml"
    assert main(["calibrate", "--ranks", str(out / "ranks.csv"), "--indicators", str(out / "indicators.csv"),
                 "--out", str(fit), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["views"] == SETS and "eq12" in report and fit.is_file()
    pooled = root / "pooled.toml"
    assert main(["calibrate", "--pool", str(out), "--out", str(pooled)]) == 0
    assert pooled.is_file()
    capsys.readouterr()


def test_observe_rerun_is_all_cached(capsys, tiny_run):
    out = tiny_run["out"]
    doc = json.loads((out / "observations.json").read_text())
    rows = read_ranks(out)
    assert main(tiny_run["argv"]) == 0  # the same --out: pic's own output is replaced
    again = json.loads(capsys.readouterr().out)
    assert again["run"]["renders"] == 0 and again["run"]["judgements"] == 0
    assert again["run"]["judgements_cached"] == 20
    assert json.loads((out / "observations.json").read_text()) == doc
    assert read_ranks(out) == rows


def test_observe_cache_keys_and_noise(capsys, tmp_path):
    cache = tmp_path / "cache"
    first = observe(capsys, tmp_path / "a", cache, variants=1)
    assert first["run"]["renders"] == 3
    # The observer's noise acts after the judgements: all cached, only the ranks change.
    exact = observe(capsys, tmp_path / "b", cache, "--observer-noise", "0", variants=1)
    assert exact["run"]["renders"] == 0 and exact["run"]["judgements"] == 0
    doc = json.loads((tmp_path / "b" / "observations.json").read_text())
    flips = {n: e["flip_per_subject"]["1"] for n, e in doc["sets"]["cornell/main/v0"]["images"].items()}
    with open(tmp_path / "b" / "ranks.csv", newline="") as f:
        ranks = {r["image"]: float(r["rank"]) for r in csv.DictReader(f) if r["subject"] == "1"}
    assert ranks == rank_scores(flips, 0.0)
    assert doc["provenance"]["observer_noise"] == 0.0
    # Another observer: new judgements of the same renders; another seed: new renders.
    ldr = observe(capsys, tmp_path / "c", cache, "--observer", "ldr-flip", variants=1)
    assert ldr["run"]["renders"] == 0 and ldr["run"]["judgements"] == 2
    seeded = observe(capsys, tmp_path / "d", cache, "--seed", "1", variants=1)
    assert seeded["run"]["renders"] == 3
    # The cache holds one file per render and per judgement.
    assert len(list((cache / "renders").glob("*.npz"))) == 6
    assert len(list((cache / "judgements").glob("*.json"))) == 6


def test_observe_views_and_summary_line(capsys, tmp_path):
    argv = ["observe", "--scenes", "cornell", "cornell-glossy", "--views", "main", "--variants", "1",
            "--subjects", "2", "--spp", "1", "--res", "8x8", "--no-cache", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    captured = capsys.readouterr()
    lines = [line for line in captured.out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("observed 2 sets x 2 subjects") and "wrote" in lines[0]
    doc = json.loads((tmp_path / "o" / "observations.json").read_text())
    assert list(doc["sets"]) == ["cornell/main/v0", "cornell-glossy/main/v0"]
    # SCENE:VIEW picks one scene's view; the output (pic's own) is replaced.
    assert main(argv[:3] + ["--views", "cornell:main"] + argv[6:] + ["--quiet"]) == 0
    doc = json.loads((tmp_path / "o" / "observations.json").read_text())
    assert list(doc["sets"]) == ["cornell/main/v0"]


def assert_refused(capsys, tmp_path, argv, *fragments):
    out = tmp_path / "refused"
    cache = tmp_path / "refused-cache"
    assert main(["observe", "--out", str(out), "--cache", str(cache), "--quiet"] + argv) == 2
    err = one_line_error(capsys)
    assert err.startswith("pic observe:"), err
    for fragment in fragments:
        assert fragment in err, err
    assert not out.exists() and not cache.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".refused")]  # no staging left


@pytest.mark.parametrize("argv,fragments", [
    (["--scenes", "attic", "--variants", "1", "--subjects", "2", "--spp", "1"], ["attic"]),
    (["--scenes", "cornell", "--views", "side", "--variants", "1", "--subjects", "2", "--spp", "1"],
     ["--views side", "main"]),
    (["--scenes", "cornell", "--views", "office:1", "--variants", "1", "--subjects", "2", "--spp", "1"],
     ["'office' is not one of --scenes"]),
    (["--scenes", "cornell", "cornell-glossy", "--views", "cornell:main", "--variants", "1", "--subjects", "2",
      "--spp", "1"], ["none of them is a view of scene cornell-glossy"]),
    (["--scenes", "cornell", "--observer", "psnr", "--variants", "1", "--subjects", "2", "--spp", "1"],
     ["--observer psnr", "hdr-flip"]),
    (["--scenes", "cornell", "--variants", "0", "--subjects", "2", "--spp", "1"], ["--variants"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "1", "--spp", "1"], ["--subjects", "2"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "2", "--spp", "0"], ["--spp"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "2", "--spp", "1", "--reference-spp", "0"],
     ["--reference-spp"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "2", "--spp", "1", "--res", "0x4"], ["--res"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "2", "--spp", "1", "--observer-noise", "-1"],
     ["--observer-noise"]),
    (["--scenes", "cornell", "--variants", "1", "--subjects", "2", "--spp", "1", "--workers", "0"],
     ["--workers"]),
])
def test_observe_bad_input(capsys, tmp_path, argv, fragments):
    assert_refused(capsys, tmp_path, argv, *fragments)


def test_observe_refuses_a_foreign_out_dir(capsys, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(TINY + ["--scenes", "cornell", "--variants", "1", "--out", str(out), "--no-cache"]) == 2
    assert "not written by pic" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me"
