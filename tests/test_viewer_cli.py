"""`pic view` as a command: the one-line answer without a display, bad input, and a scripted
run in a real window under Xvfb (--frames, --screenshot, --exr, --record)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def pic(*args, env=None, timeout=120):
    base = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    base.update(env or {})
    return subprocess.run([sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "view", *args], cwd=ROOT, env=base,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("env", [{}, {"DISPLAY": ":8191"}], ids=["no-display", "display-without-server"])
def test_without_a_display_one_line_points_at_the_headless_commands(env):
    r = pic("--scene", "office", "--view", "3", env=env)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("pic view: ") and "pic render" in lines[0] and "pic bench" in lines[0]


def test_the_default_is_the_office_and_still_one_line_without_a_display():
    r = pic()
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1


@pytest.mark.parametrize("args, message", [
    (["--frames", "0"], "--frames must be at least 1"),
    (["--screenshot", "x.png"], "add --frames N"),
    (["--frames", "2", "--screenshot", "x.jpg"], "ending in .png"),
    (["--fps", "-3"], "--fps"),
    (["--importance", "nope"], "--importance"),
    (["--window", "10x10"], "--window"),
    (["--scene", "no-such-scene"], "no-such-scene"),
    (["--view", "99"], "99"),
    (["--camera-path", "no-such-path.csv"], "no-such-path.csv"),
])
def test_bad_input_is_one_line_and_status_2(gl_display, args, message):
    r = pic(*args, env={"DISPLAY": gl_display})
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.splitlines()) == 1 and message in r.stderr, r.stderr


def test_scripted_run_writes_screenshot_components_and_record(gl_display, tmp_path):
    from PIL import Image

    from app.viewer import pie, record, screenshot

    shot, csv, exr = tmp_path / "shot.png", tmp_path / "run.csv", tmp_path / "exr"
    args = ["--scene", "cornell", "--res", "64x64", "--frames", "6", "--screenshot", str(shot), "--record", str(csv),
            "--exr", str(exr), "--hidden", "--window", "640x480", "--ui-fps", "60", "--policy", "balanced",
            "--fps", "20"]
    r = pic(*args, env={"DISPLAY": gl_display})
    assert r.returncode == 0, r.stderr
    assert "6 frames" in r.stdout and str(shot) in r.stdout
    img = np.asarray(Image.open(shot))
    assert img.shape == (480, 640, 3) and screenshot.png_written_by_pic(shot)
    # the pie's colours are on screen, the image too
    flat = img.reshape(-1, 3)
    assert (pie.classify(flat) == pie.COMPONENTS.index("D")).sum() > 500
    rows = record.read(csv)
    assert len(rows) == 6 and [int(r["session_frame"]) for r in rows] == sorted(int(r["session_frame"]) for r in rows)
    assert all(float(r["frame_ms"]) > 0 for r in rows)
    assert sum(float(rows[-1][f"share_{c}"]) for c in pie.COMPONENTS) == pytest.approx(1.0, abs=1e-5)
    assert {"D.exr", "gold.exr", "snapshot.json"} <= {p.name for p in exr.iterdir()}
    # again over pic's own outputs: allowed; over a foreign file: refused before any window opens
    assert pic(*args, env={"DISPLAY": gl_display}).returncode == 0
    foreign = tmp_path / "foreign.png"
    Image.fromarray(img).save(foreign)
    r = pic("--frames", "1", "--screenshot", str(foreign), env={"DISPLAY": gl_display})
    assert r.returncode == 2 and "not written by pic" in r.stderr


def test_quality_mode_ends_a_scripted_run_when_converged(gl_display, tmp_path):
    shot = tmp_path / "q.png"
    r = pic("--scene", "cornell", "--res", "16x16", "--frames", "1000", "--screenshot", str(shot), "--hidden",
            "--window", "320x240", "--mode", "quality", "--target", "0.3", "--ui-fps", "60",
            env={"DISPLAY": gl_display}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and shot.is_file()


def test_a_window_destroyed_from_outside_writes_the_record_and_exits_cleanly(gl_display, tmp_path):
    # The defect guarded against: `xdotool windowclose` ended the viewer with an X error (BadWindow/BadDrawable),
    # exit status 1, and the --record CSV was lost.
    import shutil
    import time

    from app.viewer import record

    if shutil.which("xdotool") is None:
        pytest.skip("xdotool is not installed (apt-get install xdotool)")
    csv = tmp_path / "run.csv"
    env = {k: v for k, v in os.environ.items() if k != "WAYLAND_DISPLAY"}
    env["DISPLAY"] = gl_display
    scene = tmp_path / f"cornell-{tmp_path.name}.toml"  # a window title no other test's window has
    scene.write_text((ROOT / "assets" / "scenes" / "cornell.toml").read_text())
    title = f"pic view - {scene}"
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "view",
                             "--scene", str(scene), "--res", "32x32", "--window", "320x240", "--ui-fps", "20",
                             "--record", str(csv)], cwd=tmp_path, env={**env, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        window = ""
        deadline = time.monotonic() + 60
        while not window and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
            window = subprocess.run(["xdotool", "search", "--name", f"^{title}$"], env=env, capture_output=True,
                                    text=True).stdout.split()
        assert window, f"no window titled {title!r}: {proc.poll()} {proc.stderr.read() if proc.poll() else ''}"
        time.sleep(10)  # some frames shown (and recorded)
        subprocess.run(["xdotool", "windowclose", window[0]], env=env, check=True, timeout=10)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "X Error" not in err and "Bad" not in err, err
    rows = record.read(csv)
    assert rows and all(int(r["session_frame"]) >= 1 for r in rows)
