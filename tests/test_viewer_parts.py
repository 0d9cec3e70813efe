"""The viewer's parts that need no window: pie geometry and read-back, the readouts, the
CSV recorder, screenshot files and the loader thread."""
import json
import threading
import time

import numpy as np
import pytest

from app.errors import UsageError
from app.interactive.session import Session, Settings
from app.viewer import pie, record, screenshot, ui
from app.viewer.worker import Worker
from tracer import load_scene


@pytest.fixture(scope="module")
def snap():
    scene = load_scene("cornell-glossy")
    s = Session(scene, scene.view("main").with_resolution(16, 16), Settings(policy="perceptual", fps=50, importance="paper"))
    s.frame()
    return s.frame()


def test_slices_start_at_twelve_and_cover_the_circle():
    sl = pie.slices({"D": 2.0, "ID": 1.0, "IG": 0.0, "IS": 1.0, "H": float("nan")})
    assert [s.component for s in sl] == ["D", "ID", "IS"]
    assert sl[0].start_deg == 90.0 and sl[-1].end_deg == pytest.approx(450.0)
    assert [s.share for s in sl] == pytest.approx([0.5, 0.25, 0.25])
    assert pie.slices({"D": 0.0}) == [] and pie.slices(None) == []
    assert sum(pie.normalised({"D": -1, "ID": float("inf")}).values()) == 0.0


def test_measure_reads_the_slices_of_a_drawn_pie():
    # Draw a pie with numpy exactly as the viewer's convention says (counter-clockwise from 12).
    shares = {"D": 0.5, "ID": 0.2, "IG": 0.15, "IS": 0.03, "H": 0.07, "cache": 0.05}
    h = w = 301
    yy, xx = np.mgrid[0:h, 0:w]
    cx = cy = 150.0
    angle = (np.degrees(np.arctan2(cy - (yy + 0.5), (xx + 0.5) - cx)) - 90.0) % 360.0
    rgb = np.zeros((h, w, 3), np.uint8)
    start = 0.0
    for c in pie.SLICES:
        end = start + 360.0 * shares[c]
        rgb[(angle >= start) & (angle < end)] = pie.COLOURS[c]
        start = end
    rgb[np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) > 140] = 0
    got = pie.measure(rgb, pie.Geometry(cx, cy, 140.0))
    for c in pie.SLICES:
        assert got[c] == pytest.approx(shares[c], abs=2e-3), c


def test_colours_are_far_apart():
    cols = np.array(list(pie.COLOURS.values()), float)
    d = np.linalg.norm(cols[:, None] - cols[None], axis=2)
    assert d[~np.eye(len(cols), dtype=bool)].min() > 60


def test_metric_readout_and_stats_show_the_snapshot(snap):
    lines = [t for t, _ in ui.metric_lines(snap)]
    text = "\n".join(lines)
    assert "indicators x_d" in text and "r2" in text and "predicted Q" in text
    assert "importance ID" in text and "weights D" in text
    flagged = [(t, warn) for t, warn in ui.metric_lines(snap) if t.startswith("importance_clamped:ID")]
    assert flagged and flagged[0][1] and "clamped to 0" in flagged[0][0]
    assert len(lines) >= 6
    rows = dict(ui.stats_rows(snap, 12.5))
    assert rows["window frame"] == "12.5 ms" and "D " in rows["spp"] and "M" in rows["rays/s"]
    assert ui.metric_lines(None) == [("no frame yet", False)]
    assert ui.explain_flag("outside_fitted:x_hg").startswith("outside the range")
    assert ui.explain_flag("something_new") == ""


def test_pie_sources(snap):
    measured = ui.pie_shares(snap, "measured")
    assert sum(measured.values()) == pytest.approx(1.0)
    assert measured == pytest.approx(pie.normalised(snap.shares))
    planned = ui.pie_shares(snap, "planned")
    assert planned == pytest.approx(pie.normalised(snap.allocation.shares()))


def test_resolutions_offered():
    assert ui.resolutions_for(512, 512)[:3] == [(64, 64), (128, 128), (256, 256)]
    assert (512, 512) in ui.resolutions_for(512, 512)
    assert ui.resolutions_for(4, 2)[0] == (1, 1)


def test_recorder_writes_a_signed_csv_and_replaces_only_its_own(tmp_path, snap):
    path = tmp_path / "run.csv"
    rec = record.Recorder(path)
    rec.add(snap, window_frame=3, wall_s=0.5, ui_ms=20.0)
    rec.write()
    assert path.read_text().startswith("# written by pic view")
    rows = record.read(path)
    assert len(rows) == 1 and rows[0]["session_frame"] == str(snap.frame)
    assert float(rows[0]["share_D"]) == pytest.approx(snap.shares["D"], abs=1e-6)
    assert rows[0]["planned_D"] != ""
    assert set(record.COLUMNS) == set(rows[0])
    record.Recorder(path).write()  # pic wrote it: may be replaced
    foreign = tmp_path / "mine.csv"
    foreign.write_text("a,b\n")
    with pytest.raises(UsageError, match="not written by pic"):
        record.Recorder(foreign)


def test_screenshot_png_is_signed_and_foreign_files_are_kept(tmp_path):
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)
    path = screenshot.write_png_file(tmp_path / "shot.png", rgb)
    assert screenshot.png_written_by_pic(path)
    from PIL import Image

    back = np.asarray(Image.open(path))
    np.testing.assert_array_equal(back, rgb)  # row 0 at the top
    screenshot.write_png_file(path, rgb)  # ours: replaced
    other = tmp_path / "photo.png"
    Image.fromarray(rgb).save(other)
    with pytest.raises(UsageError, match="not written by pic"):
        screenshot.check_png_file(other)
    screenshot.check_png_file(other, force=True)
    with pytest.raises(UsageError, match="ending in .png"):
        screenshot.check_png_file(tmp_path / "shot.jpg")


def test_component_folder_has_every_component_and_the_window(tmp_path, snap):
    from app.files.imageio import read_exr

    rgb = np.full((8, 8, 3), 7, np.uint8)
    target = screenshot.next_screenshot_folder(tmp_path, "cornell-glossy", "main")
    out = screenshot.write_component_folder(target, snap, rgb, extra={"scene": "cornell-glossy"})
    names = sorted(p.name for p in out.iterdir())
    for c in snap.components:
        assert f"{c}.exr" in names
    assert {"gold.exr", "window.png", "snapshot.json", ".pic-output"} <= set(names)
    np.testing.assert_allclose(read_exr(out / "D.exr"), snap.mean["D"], rtol=1e-6)
    info = json.loads((out / "snapshot.json").read_text())
    assert info["frame"] == snap.frame and info["scene"] == "cornell-glossy"
    again = screenshot.next_screenshot_folder(tmp_path, "cornell-glossy", "main")
    assert again != out and not again.exists()
    assert screenshot.next_screenshot_folder(tmp_path, "/some/dir/my scene.obj", None).name.startswith("my-scene-free")


def test_worker_runs_the_newest_job_and_joins():
    w = Worker()
    gate = threading.Event()
    w.submit("slow", lambda: gate.wait(5) and "slow")
    time.sleep(0.05)
    for i in range(5):  # replaced one by the next while "slow" runs
        w.submit(("n", i), lambda i=i: i)
    gate.set()
    deadline = time.monotonic() + 5
    got = []
    while time.monotonic() < deadline and len(got) < 2:
        got += w.poll()
        time.sleep(0.01)
    assert [r.tag for r in got] == ["slow", ("n", 4)] and got[1].value == 4
    w.submit("boom", lambda: 1 / 0)
    while not (done := w.poll()):
        time.sleep(0.01)
    assert isinstance(done[0].error, ZeroDivisionError)
    assert w.close(5) and not any(t.name == "pic-viewer-loader" for t in threading.enumerate())


def _numbers_after(text: str, label: str) -> dict[str, float]:
    """``{component: value}`` of a readout line 'label C v  C v ...'."""
    line = next(t for t in text.splitlines() if t.startswith(label + " "))
    words = line[len(label):].split()
    return {words[i]: float(words[i + 1]) for i in range(0, len(words) - 1, 2) if words[i] in pie.COMPONENTS}


def test_the_quality_readout_is_consistent_when_only_d_has_converged():
    # The readout once said "predicted Q 0 of 1.39 (quality fraction 0.260)" for seconds after a change. Both
    # come from one convergence dict: the fraction weighs D..H by the display weights, eq 14's Q
    # only ID, IG and IS, whose convergence stays 0 until most pixels hold two samples of them.
    # The readout shows the convergence each number is made of, so each follows from the others.
    from types import SimpleNamespace

    from app.interactive.importance import Weights, predicted_quality

    weights = Weights(weight={"D": 1.12, "ID": 1.12, "IG": 0.11, "IS": 0.16, "H": 0.48}, model="paper",
                      importance={"ID": 1.12, "IG": 0.11, "IS": 0.16}, r2=0.9)
    conv = {"D": 0.68, "ID": 0.0, "IG": 0.0, "IS": 0.0, "H": 0.0}
    q, q_max = predicted_quality(weights, conv)
    fraction = sum(weights.weight[c] * conv[c] for c in conv) / sum(weights.weight.values())
    snap = SimpleNamespace(weights=weights, convergence=conv, components=tuple(pie.COMPONENTS),
                           predicted_quality=q, converged_quality=q_max, quality=fraction, converged=False)
    text = "\n".join(t for t, _ in ui.metric_lines(snap))
    shown_c = _numbers_after(text, "convergence")
    assert shown_c == pytest.approx(conv, abs=0.005)
    shown_w = _numbers_after(text, "weights")
    fraction_line = next(t for t, _ in ui.metric_lines(snap) if t.startswith("quality fraction"))
    shown_fraction = float(fraction_line.split()[2].rstrip(":"))
    recomputed = sum(shown_w[c] * shown_c[c] for c in shown_c) / sum(shown_w[c] for c in shown_c)
    assert shown_fraction == pytest.approx(recomputed, abs=0.005) and shown_fraction > 0.2
    q_line = next(t for t, _ in ui.metric_lines(snap) if t.startswith("predicted Q"))
    assert "ID, IG, IS" in q_line and "(0%" in q_line  # what Q covers, and its own fraction
    assert float(q_line.split()[2]) == pytest.approx(sum(weights.importance[c] * shown_c[c]
                                                         for c in ("ID", "IG", "IS")), abs=0.005)
    # the zeros are explained, not left to look like a contradiction
    assert "not measured yet" in text


def test_screenshots_go_to_the_users_pictures_or_data_folder_not_the_working_directory(tmp_path, monkeypatch):
    # The defect guarded against: P wrote screenshots/ into the working directory (inside a clone, not ignored).
    import argparse

    from app.cli.commands import view as view_command

    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for key in ("XDG_PICTURES_DIR", "XDG_CONFIG_HOME", "XDG_DATA_HOME"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.chdir(tmp_path)
    assert screenshot.default_screenshot_dir() == home / ".local" / "share" / "pic" / "screenshots"
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert screenshot.default_screenshot_dir() == tmp_path / "data" / "pic" / "screenshots"
    (home / "Pictures").mkdir()
    assert screenshot.default_screenshot_dir() == home / "Pictures" / "pic"
    # xdg-user-dirs names a localised pictures folder
    (home / ".config").mkdir()
    (home / "Bilder").mkdir()
    (home / ".config" / "user-dirs.dirs").write_text('# written by xdg-user-dirs-update\n'
                                                     'XDG_PICTURES_DIR="$HOME/Bilder"\n')
    assert screenshot.default_screenshot_dir() == home / "Bilder" / "pic"
    # the command leaves the default to the viewer (that folder), not ./screenshots
    parser = argparse.ArgumentParser()
    view_command.register(parser.add_subparsers())
    assert parser.parse_args(["view"]).screenshot_dir is None
