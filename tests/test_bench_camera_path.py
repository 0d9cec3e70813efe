"""`pic bench --camera-path`: frames along a path on a wall clock, scored against references of
their poses; every output written; bad input is one line and writes nothing."""
from __future__ import annotations

import csv
import json
import math

import pytest

from app.cli import main
from cli_checks import one_line_error

PATH = """t,eye_x,eye_y,eye_z,look_x,look_y,look_z,up_x,up_y,up_z,fov
0.0,278,273,-800,278,273,0,0,1,0,39.3
0.2,278,273,-800,278,273,0,0,1,0,39.3
0.5,300,273,-780,278,273,0,0,1,0,39.3
1.0,300,273,-780,278,273,0,0,1,0,39.3
"""


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("PIC_CACHE_DIR", str(d))
    return d


@pytest.fixture()
def path_file(tmp_path):
    p = tmp_path / "path.csv"
    p.write_text(PATH)
    return p


def test_a_run_along_a_path_writes_frames_summary_and_plot(tmp_path, cache, path_file, capsys):
    out = tmp_path / "b"
    rc = main(["bench", "--scene", "cornell", "--camera-path", str(path_file), "--res", "16x16", "--fps", "10",
               "--repeats", "1", "--reference-spp", "16", "--policies", "full,full-reproject", "--out", str(out),
               "--quiet"])
    assert rc == 0
    for name in ("bench.json", "frames.csv", "summary.txt", "cornell-path.png", ".pic-output"):
        assert (out / name).is_file(), name
    with (out / "frames.csv").open() as f:
        rows = list(csv.DictReader(f))
    frames = {r["frame"] for r in rows}
    assert len(frames) == 11 and {r["policy"] for r in rows} == {"full", "full-reproject"}
    moving = [r for r in rows if r["moving"] == "1"]
    assert moving and len(moving) < len(rows)
    for r in rows:
        assert 0.0 <= float(r["flip"]) <= 1.0  # every frame scored (--score-every 1)
        assert float(r["wall_s"]) > 0
    # a move carries history only with reprojection
    kept = [r["history_kept"] for r in rows if r["policy"] == "full-reproject" and r["history_kept"]]
    assert kept and all(0.0 <= float(k) <= 1.0 for k in kept)
    assert not [r for r in rows if r["policy"] == "full" and r["history_kept"]]
    doc = json.loads((out / "bench.json").read_text())
    assert doc["mode"] == "camera-path" and doc["config"]["frames"] == 11
    assert doc["references"]["poses"] >= 2  # the stops' poses and each moving frame's
    for p in ("full", "full-reproject"):
        s = doc["summary"][p]
        assert 0.0 < s["mean_flip_moving"] <= 1.0 and 0.0 < s["final_flip"] <= 1.0
    assert [round(s["start"], 6) for s in doc["stops"]] == [0.0, 0.5]
    assert all(0.0 < s["flip_1s"] < 1.0 for s in doc["stops"])
    assert "FLIP moving" in (out / "summary.txt").read_text()


def test_the_frames_follow_the_wall_clock():
    from app.measure import camera_bench as cb
    from tracer.camera_path import CameraPath

    path = CameraPath.from_csv(PATH)
    plan = cb.plan_frames(path, 10.0, 8, 8, score_every=3)
    assert [round(f.t, 6) for f in plan] == [round(0.1 * i, 6) for i in range(11)]
    assert [f.scored for f in plan] == [i % 3 == 0 or i == 10 for i in range(11)]
    moved = [f.index for f in plan if f.moved]
    assert moved == [3, 4, 5]  # the path moves from 0.2 s to 0.5 s
    assert not any(f.moving for f in plan if f.t > 0.5 + 1e-9)


def test_summary_reads_the_time_to_each_stops_target():
    from app.measure import camera_bench as cb

    rows = [{"policy": "p", "repeat": 0, "t": t, "moving": int(m), "scored": 1, "flip": f, "flicker": math.nan,
             "wall_s": 0.1} for t, m, f in ((0.0, 0, 0.5), (0.1, 1, 0.6), (0.2, 0, 0.4), (0.3, 0, 0.2), (0.4, 0, 0.1))]
    stops = [{"start": 0.2, "end": 0.4, "flip_1s": 0.25}]
    s = cb.summarise(rows, ["p"], stops)["p"]
    assert s["seconds_to_still_full_1s"] == [pytest.approx(0.1)]
    assert s["mean_flip_moving"] == pytest.approx(0.6) and s["final_flip"] == pytest.approx(0.1)
    assert s["mean_flip_still"] == pytest.approx((0.5 + 0.4 + 0.2 + 0.1) / 4)


@pytest.mark.parametrize("bad,what", [
    (["--policies", "uniform"], "--policies"),
    (["--score-every", "0"], "--score-every"),
    (["--fps", "0"], "--fps"),
    (["--all"], "--camera-path"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, cache, path_file, capsys, bad, what):
    out = tmp_path / "b"
    scene = [] if "--all" in bad else ["--scene", "cornell"]
    rc = main(["bench", *scene, "--camera-path", str(path_file), "--res", "8x8", "--out", str(out), "--quiet", *bad])
    assert rc == 2
    assert what in one_line_error(capsys)
    assert not out.exists()


@pytest.mark.parametrize("text,what", [
    (PATH.replace(",fov", ""), "fov"),
    (PATH.replace("0.5,300", "0.1,300"), "increas"),
    (PATH.replace("-780,278", "nan,278"), "finite"),
    (PATH.splitlines()[0] + "\n", "row"),
])
def test_a_bad_camera_path_is_one_line_naming_the_file(tmp_path, cache, capsys, text, what):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    out = tmp_path / "b"
    rc = main(["bench", "--scene", "cornell", "--camera-path", str(p), "--res", "8x8", "--out", str(out), "--quiet"])
    assert rc == 2
    err = one_line_error(capsys)
    assert "bad.csv" in err and what in err.lower()
    assert not out.exists()
