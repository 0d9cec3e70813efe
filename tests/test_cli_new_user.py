"""Defects a new user met in `pic render` and the CLI, one section each: --out never loses data,
re-running the obvious command, --component, the output checked before any work, memory, flags
applied or refused, compile time apart, one documented spp default, small things."""
import importlib
import json
import os
import stat

import numpy as np
import pytest

from app.cli import main
from app.files.imageio import read_exr
from app.files.outputs import MARKER
from cli_checks import one_line_error

FAST = ["--spp", "1", "--res", "8x8", "--quiet"]


# ------------------------------------------------------------------ --out never loses data
def test_out_refuses_a_folder_pic_did_not_write(tmp_path, capsys):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.txt").write_text("x")
    assert main(["render", "--scene", "cornell", "--out", str(precious), *FAST]) == 2
    err = one_line_error(capsys)
    assert "not written by pic" in err and "--force" in err
    assert (precious / "thesis.txt").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious"]  # nothing left behind


def test_out_refuses_an_ordinary_file(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    assert main(["render", "--scene", "cornell", "--out", str(afile), *FAST]) == 2
    assert "is a file" in one_line_error(capsys)
    assert afile.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_force_replaces_a_foreign_folder_and_an_empty_folder_is_used(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    assert main(["render", "--scene", "cornell", "--out", str(other), "--force", *FAST]) == 0
    assert not (other / "notes.txt").exists() and (other / MARKER).is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["render", "--scene", "cornell", "--out", str(empty), *FAST]) == 0
    assert (empty / "D.exr").is_file()


def test_output_folders_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        assert main(["render", "--scene", "cornell", "--out", str(tmp_path / "o"), *FAST]) == 0
    finally:
        os.umask(old)
    for d in (tmp_path / "o", tmp_path / "o" / "gbuffer"):
        assert stat.S_IMODE(d.stat().st_mode) == 0o755, d


# ------------------------------------------------------------------ re-running the obvious command
def test_rerunning_with_out_named_like_the_scene_works(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert main(["render", "--scene", "cornell", "--out", "cornell", *FAST]) == 0
    assert (tmp_path / "cornell" / "gold.exr").is_file()


def test_a_directory_is_never_a_scene(tmp_path, capsys):
    d = tmp_path / "mydir"
    d.mkdir()
    assert main(["render", "--scene", str(d), "--out", str(tmp_path / "o"), *FAST]) == 2
    assert "is a directory, not a scene" in one_line_error(capsys)


# ------------------------------------------------------------------ --component writes what was rendered
def test_component_d_writes_only_d(tmp_path):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell-glossy", "--component", "D", "--out", str(out), *FAST]) == 0
    exrs = sorted(p.stem for p in out.glob("*.exr"))
    assert exrs == ["D"]
    s = json.loads((out / "summary.json").read_text())
    assert s["components"] == ["D"] and s["images"] == ["D"]
    assert set(s["estimators"]) == {"full"} and s["estimators"]["full"]["records"] == ["D"]


def test_component_the_scene_lacks_is_refused(tmp_path, capsys):
    assert main(["render", "--scene", "cornell", "--component", "IG", "--out", str(tmp_path / "o"), *FAST]) == 2
    err = one_line_error(capsys)
    assert "glossy" in err and "IG" in err
    assert not (tmp_path / "o").exists()


def test_component_partly_absent_renders_the_rest_with_a_note(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell", "--component", "ID,IG", "--out", str(out),
                 "--spp", "1", "--res", "8x8"]) == 0
    assert "no IG" in capsys.readouterr().err
    assert sorted(p.stem for p in out.glob("*.exr")) == ["ID"]


# ------------------------------------------------------------------ output checked before any work
@pytest.mark.parametrize("target", ["/proc/pic-cannot-write-here", "/sys/pic-cannot-write-here"])
def test_unwritable_out_fails_before_rendering(target, capsys, monkeypatch):
    render_module = importlib.import_module("tracer.render")  # tracer.render is the function

    def boom(*a, **k):
        raise AssertionError("rendered before checking the output")

    monkeypatch.setattr(render_module, "render", boom)
    assert main(["render", "--scene", "cornell", "--out", target, *FAST]) == 2
    assert "cannot write there" in one_line_error(capsys)


def test_out_dot_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["render", "--scene", "cornell", "--out", ".", *FAST]) == 2
    assert "current directory" in one_line_error(capsys)


# ------------------------------------------------------------------ memory
def test_resolution_limits_name_the_limit_and_the_estimate(tmp_path, capsys, monkeypatch):
    assert main(["render", "--scene", "cornell", "--res", "20000x20000", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 2
    assert "8192x8192" in one_line_error(capsys)
    render_module = importlib.import_module("tracer.render")  # tracer.render is the function

    monkeypatch.setattr(render_module, "available_memory", lambda: 4 << 30)
    assert main(["render", "--scene", "cornell", "--res", "8192x8192", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 2
    err = one_line_error(capsys)
    assert "GB" in err and "available" in err
    assert not (tmp_path / "o").exists()


def test_memory_estimate_grows_with_pixels_and_films():
    from tracer.render import estimate_memory

    small = estimate_memory(256, 256, ("D", "ID"))
    assert estimate_memory(512, 512, ("D", "ID")) > 3 * (small - estimate_memory(0, 0, ("D", "ID")))
    assert estimate_memory(512, 512, ("D", "ID", "IG", "IS", "H")) > estimate_memory(512, 512, ("D", "ID"))
    # 8192^2 with every component is far beyond this 24 GB class of machine
    assert estimate_memory(8192, 8192, ("D", "ID", "IG", "IS", "H")) > 40e9


# ------------------------------------------------------------------ flags are applied or refused
def test_camera_flags_override_the_named_view(tmp_path):
    base, fov = tmp_path / "base", tmp_path / "fov"
    assert main(["render", "--scene", "cornell", "--out", str(base), *FAST]) == 0
    assert main(["render", "--scene", "cornell", "--view", "main", "--fov", "90", "--out", str(fov), *FAST]) == 0
    s = json.loads((fov / "summary.json").read_text())
    assert s["camera"]["fov_deg"] == 90.0 and s["view"] == "main"
    assert not np.allclose(read_exr(base / "D.exr"), read_exr(fov / "D.exr"))
    eye = tmp_path / "eye"
    assert main(["render", "--scene", "cornell", "--view", "main", "--eye", "278,273,-600",
                 "--out", str(eye), *FAST]) == 0
    s = json.loads((eye / "summary.json").read_text())
    assert s["camera"]["eye"] == [278.0, 273.0, -600.0] and s["camera"]["look_at"] == [278.0, 273.0, -799.0]


def test_negative_coordinates_in_the_natural_form(tmp_path):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell", "--eye", "278,273,-800", "--look-at", "278,273,-799",
                 "--up", "-0,1,0", "--out", str(out), *FAST]) == 0
    assert json.loads((out / "summary.json").read_text())["camera"]["eye"][2] == -800.0


def test_repeated_spp_flags_merge_and_conflicts_are_refused(tmp_path, capsys):
    from app.cli.commands.render import parse_spp

    assert parse_spp(["ID=32", "IS=8"]) == {"D": 16, "ID": 32, "IG": 16, "IS": 8, "H": 16}
    assert parse_spp(["4", "ID=32"])["D"] == 4
    for bad in (["4,8"], ["ID=32", "ID=8"]):
        assert main(["render", "--scene", "cornell", "--out", str(tmp_path / "o"), "--spp", *bad[:1],
                     *(["--spp", bad[1]] if len(bad) > 1 else []), "--quiet"]) == 2
        one_line_error(capsys)


# ------------------------------------------------------------------ compile time apart
def test_summary_keeps_warmup_out_of_the_estimator_figures(tmp_path):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell", "--out", str(out), *FAST]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert "warmup_seconds" in s and s["warmup_seconds"] >= 0
    assert s["seconds"] >= sum(e["seconds"] for e in s["estimators"].values()) * 0.5


# ------------------------------------------------------------------ small things
def test_summary_names_the_materials_and_what_full_serves(tmp_path):
    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell-glossy", "--out", str(out), *FAST]) == 0
    s = json.loads((out / "summary.json").read_text())
    ids = np.unique(np.load(out / "gbuffer" / "material_id.npy"))
    assert all(str(i) in s["material_names"] for i in ids if i >= 0)
    assert s["estimators"]["full"]["serves"] == ["D", "ID", "IG", "IS", "H"]  # shared sampling
    assert main(["render", "--scene", "cornell-glossy", "--out", str(out), "--sampling", "separate", *FAST]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["estimators"]["full"]["serves"] == ["H"]


def test_version_scenes_and_defaults_in_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("pic ")
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    assert "office" in out and "--view 3" in out and "cornell-glossy" in out
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    assert "[default: 0]" in capsys.readouterr().out  # --seed


def test_help_loads_neither_the_tracer_nor_numba():
    """`pic --help` (every command's parser built) stays quick: numba and the tracer load only
    when a command runs."""
    import subprocess
    import sys

    code = ("import sys; from app.cli import build_parser; build_parser().format_help(); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'tracer', 'numba', 'scipy'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ------------------------------------------------------------------ one documented spp default
def test_spp_dict_gives_every_left_out_component_the_default():
    from tracer import load_scene
    from tracer.render import DEFAULT_SPP, render

    r = render(load_scene("cornell-glossy"), "main", spp={"ID": 2}, resolution=(8, 8))
    assert r.spp["ID"] == 2
    assert r.spp["D"] == r.spp["IG"] == r.spp["IS"] == r.spp["full"] == DEFAULT_SPP
    assert r.films["D"].count[0].min() == DEFAULT_SPP
