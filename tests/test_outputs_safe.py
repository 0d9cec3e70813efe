"""Outputs never lose a user's file.  Re-rendering into a folder pic wrote replaces
only pic's files; an input inside the output folder is refused; a folder holding a file that
merely has the marker's name is not pic's; SIGTERM and SIGKILL leave no staging behind."""
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from app.cli import main
from app.files.outputs import MARKER, STAGING_MARKER, OutputDir, read_marker, remove_stale_staging
from cli_checks import file_tree, one_line_error

REPO = Path(__file__).resolve().parents[1]
CORNELL = REPO / "assets" / "scenes" / "cornell.toml"
FAST = ["--spp", "1", "--res", "8x8", "--quiet"]


def render(*argv) -> int:
    return main(["render", *argv, *FAST])


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.endswith((".partial", ".old")))


# ------------------------------------------------------------------ a user's file in pic's folder
def test_rerender_keeps_a_users_file_in_the_output_folder(tmp_path):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    (out / "notes.txt").write_text("mine")
    (out / "gbuffer" / "mine.txt").write_text("mine too")
    assert render("--scene", "cornell", "--out", str(out)) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "gbuffer" / "mine.txt").read_text() == "mine too"
    assert (out / "gold.exr").is_file() and (out / "summary.json").is_file()
    marker = read_marker(out)
    assert "notes.txt" not in marker["files"] and "gold.exr" in marker["files"]
    assert "gbuffer/depth.exr" in marker["files"]
    assert leftovers(tmp_path) == []


def test_rerender_removes_only_the_files_pic_no_longer_writes(tmp_path):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    assert (out / "ID.exr").is_file()
    (out / "notes.txt").write_text("mine")
    assert render("--scene", "cornell", "--component", "D", "--out", str(out)) == 0
    assert not (out / "ID.exr").exists() and not (out / "gold.png").exists()  # pic's, not written now
    assert (out / "D.exr").is_file() and (out / "notes.txt").read_text() == "mine"
    assert set(read_marker(out)["files"]) == {p for p in file_tree(out) if p not in (MARKER, "notes.txt")}


def test_a_users_file_where_pic_would_write_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--component", "D", "--out", str(out)) == 0
    (out / "gold.png").write_text("my own picture")  # not pic's: the marker does not list it
    before = file_tree(out)
    assert render("--scene", "cornell", "--out", str(out)) == 2
    err = one_line_error(capsys)
    assert "gold.png" in err and "not written by pic" in err and "--force" in err
    assert file_tree(out) == before and leftovers(tmp_path) == []


# ------------------------------------------------------------------ an input inside the output
def test_a_scene_file_inside_the_output_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    shutil.copy(CORNELL, out / "my-scene.toml")
    before = file_tree(out)
    for extra in ([], ["--force"]):
        assert render("--scene", str(out / "my-scene.toml"), "--out", str(out), *extra) == 2
        err = one_line_error(capsys)
        assert "my-scene.toml" in err and "--scene" in err and "inside" in err
        assert file_tree(out) == before and leftovers(tmp_path) == []


def test_a_mesh_inside_the_output_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    (out / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = tmp_path / "scene.toml"
    scene.write_text(textwrap.dedent("""\
        name = "one-mesh"
        environment = [1, 1, 1]
        [materials.grey]
        rho_d = [0.5, 0.5, 0.5]
        [[meshes]]
        path = "o/tri.obj"
        material = "grey"
    """))
    before = file_tree(out)
    assert render("--scene", str(scene), "--out", str(out)) == 2
    err = one_line_error(capsys)
    assert "tri.obj" in err and "inside" in err
    assert file_tree(out) == before and leftovers(tmp_path) == []
    assert render("--scene", str(scene), "--out", str(tmp_path / "elsewhere")) == 0  # the scene itself is fine


def test_an_env_map_inside_the_output_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    env = out / "sky.hdr"
    env.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 1 +X 2\n" + bytes([128, 128, 128, 129]) * 2)
    before = file_tree(out)
    assert render("--scene", "cornell", "--env-map", str(env), "--out", str(out)) == 2
    err = one_line_error(capsys)
    assert "sky.hdr" in err and "--env-map" in err
    assert file_tree(out) == before


# ------------------------------------------------------------------ a marker by name alone
@pytest.mark.parametrize("content", ["my own notes", "{}", '{"written_by": "me"}', "[1, 2]"])
def test_a_file_named_like_the_marker_does_not_make_a_folder_pics(tmp_path, capsys, content):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / MARKER).write_text(content)
    (mine / "thesis.txt").write_text("x")
    before = file_tree(mine)
    assert render("--scene", "cornell", "--out", str(mine)) == 2
    assert "not written by pic" in one_line_error(capsys)
    assert file_tree(mine) == before and leftovers(tmp_path) == []


# ------------------------------------------------------------------ interrupted runs
def _pic(*argv, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "app.cli", *argv], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def _wait_for_staging(parent: Path, proc: subprocess.Popen, timeout: float = 240.0) -> Path:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        found = [p for p in parent.iterdir() if p.name.endswith(".partial")]
        if found:
            return found[0]
        if proc.poll() is not None:
            raise AssertionError(f"pic ended before staging: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("no staging folder appeared")


def test_sigterm_during_a_render_removes_its_staging_folder(tmp_path):
    out = tmp_path / "o"
    proc = _pic("render", "--scene", "cornell", "--res", "128x128", "--spp", "4096", "--out", str(out), "--quiet")
    staging = _wait_for_staging(tmp_path, proc)
    assert json.loads((staging / STAGING_MARKER).read_text())["pid"] == proc.pid
    time.sleep(1.0)  # inside the render
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert b"Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no staging, no output


def test_a_killed_runs_staging_is_removed_by_the_next_run_and_nothing_else(tmp_path):
    out = tmp_path / "o"
    code = ("import os, sys\nfrom pathlib import Path\nfrom app.files.outputs import OutputDir\n"
            "o = OutputDir(Path(sys.argv[1]), 'render')\n(o.staging / 'D.exr').write_text('half')\n"
            "print(o.staging, flush=True)\nos.kill(os.getpid(), 9)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(out)], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL
    stale = Path(proc.stdout.strip())
    assert stale.is_dir()
    # Look-alikes that are not a dead pic run's staging for this target are never touched:
    users = tmp_path / ".o.mine.partial"  # no staging marker
    users.mkdir()
    (users / "keep.txt").write_text("x")
    alive = tmp_path / ".o.live.partial"  # a running process's (this one)
    alive.mkdir()
    (alive / STAGING_MARKER).write_text(json.dumps(dict(json.loads((stale / STAGING_MARKER).read_text()),
                                                        pid=os.getpid())))
    other = tmp_path / ".o.other.partial"  # another target's
    other.mkdir()
    (other / STAGING_MARKER).write_text(json.dumps(dict(json.loads((stale / STAGING_MARKER).read_text()),
                                                        target=str(tmp_path / "p"))))
    assert render("--scene", "cornell", "--out", str(out)) == 0
    assert not stale.exists()
    assert (users / "keep.txt").is_file() and alive.is_dir() and other.is_dir()
    assert (out / "gold.exr").is_file()


def test_an_interrupted_update_is_finished_by_the_next_run(tmp_path):
    """The target's marker lists every file of pic's at each step of an update, so a run
    killed half-way leaves files the next run knows to be pic's."""
    out = tmp_path / "o"
    assert render("--scene", "cornell", "--out", str(out)) == 0
    marker = json.loads((out / MARKER).read_text())
    marker["files"].append("ghost.exr")  # a file an interrupted run had listed and written
    (out / MARKER).write_text(json.dumps(marker))
    (out / "ghost.exr").write_text("left by a killed run")
    (out / "notes.txt").write_text("mine")
    assert render("--scene", "cornell", "--out", str(out)) == 0
    assert not (out / "ghost.exr").exists() and (out / "notes.txt").is_file()


def test_marker_paths_outside_the_folder_are_ignored(tmp_path):
    out = tmp_path / "o"
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    assert render("--scene", "cornell", "--out", str(out)) == 0
    marker = json.loads((out / MARKER).read_text())
    marker["files"] += ["../victim.txt", str(victim), "gbuffer/../../victim.txt"]
    (out / MARKER).write_text(json.dumps(marker))
    assert render("--scene", "cornell", "--component", "D", "--out", str(out)) == 0
    assert victim.read_text() == "keep"


def test_output_dir_api_refuses_an_input_inside_at_commit(tmp_path):
    """An input that appears inside the target after the start is caught when the output is
    moved into place (the check is repeated)."""
    out = tmp_path / "o"
    with OutputDir(out, "render") as o:
        (o.staging / "a.txt").write_text("1")
        o.commit()
    data = out / "data.csv"
    data.write_text("x")
    from app.errors import UsageError

    with pytest.raises(UsageError, match="inside"):
        with OutputDir(out, "render") as o:
            o.add_inputs([("--data", data)])
    assert remove_stale_staging(out) == [] and leftovers(tmp_path) == []


# ------------------------------------------------------------------ single files
def test_a_file_output_that_is_one_of_the_inputs_is_refused(tmp_path, capsys):
    params = tmp_path / "p.toml"
    from app.files.outputs import signature_line

    params.write_text(signature_line("calibrate") + "\n" + (REPO / "assets" / "metric" / "office.toml").read_text())
    before = params.read_bytes()
    argv = ["metric", "--x-d", "0.3", "--x-hg", "0.1", "--x-lg", "0.1", "--params", str(params),
            "--indicators-csv", str(params)]
    assert main(argv) == 2
    err = one_line_error(capsys)
    assert "--indicators-csv" in err and "--params" in err
    assert params.read_bytes() == before


# ------------------------------------------------------------------ caches written on the way
def test_a_baseline_extraction_that_fails_leaves_no_staging(tmp_path):
    from app.errors import UsageError
    from app.measure.speed_baseline import extract_baseline

    repo = tmp_path / "repo"
    (repo / "tracer").mkdir(parents=True)
    (repo / "tracer" / "kernels.py").write_text("x = 1\n")  # a tracer folder without __init__.py
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "x"], check=True)
    sha = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    cache = tmp_path / "cache"
    with pytest.raises(UsageError, match="no tracer package"):
        extract_baseline(sha, cache, root=repo)
    assert not list((cache / "baselines").glob("*.partial-*"))


def test_a_reference_cache_write_that_fails_leaves_no_partial_file(tmp_path, monkeypatch):
    import numpy as np

    from app.measure import bench
    from tracer import load_scene

    scene = load_scene("cornell")
    view = scene.view(None).with_resolution(4, 4)

    def broken(f, **arrays):
        (f.write if hasattr(f, "write") else Path(f).write_bytes)(b"half a file")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", broken)
    ref = bench.render_reference(scene, view, spp=2, cache=tmp_path)
    assert ref.path is None  # used, not cached
    assert list(tmp_path.iterdir()) == []
