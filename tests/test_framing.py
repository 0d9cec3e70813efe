"""Automatic framing (issue 11 item 1): a scene without views gets the view ``auto``."""
import argparse
import json

import numpy as np
import pytest

from app.cli import main
from tracer.camera import camera_basis
from tracer.framing import AUTO_VIEW, auto_view, frame_box
from tracer.gbuffer import render_gbuffer_with
from tracer.scene_file import load_scene

CUBE_OBJ = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
            "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 4 8 7 3\nf 1 5 8 4\nf 2 3 7 6\n")


def project(view, points):
    """Film coordinates (sx, sy) in [-1, 1]^2 of points in front of the camera, and their depths."""
    cam = camera_basis(view)
    rel = np.asarray(points, np.float64) - cam.eye
    depth = rel @ cam.forward
    sx = (rel @ cam.right) / (depth * np.dot(cam.right, cam.right))
    sy = (rel @ cam.up) / (depth * np.dot(cam.up, cam.up))
    return sx, sy, depth


def write_cube(path, scale, offset):
    lines = []
    for line in CUBE_OBJ.splitlines():
        if line.startswith("v "):
            p = np.array([float(t) for t in line.split()[1:]]) * scale + offset
            lines.append("v " + " ".join(repr(float(x)) for x in p))
        else:
            lines.append(line)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("scale,offset", [
    (1e-3, (0.0, 0.0, 0.0)), (1.0, (0.0, 0.0, 0.0)), (1e4, (0.0, 0.0, 0.0)),
    ((1e-2, 5.0, 2.0), (3.0, -7.0, 1e3)), (1e4, (-1e5, 2e4, 3e4)), ((1.0, 1e-3, 1.0), (0.0, 0.0, 0.0)),
])
def test_the_whole_bounding_box_is_inside_the_frame(tmp_path, scale, offset):
    obj = tmp_path / "cube.obj"
    write_cube(obj, np.asarray(scale, np.float64), np.asarray(offset, np.float64))
    scene = load_scene(obj, resolution=(48, 32))
    assert list(scene.views) == [AUTO_VIEW]
    view = scene.views[AUTO_VIEW]
    assert (view.width, view.height) == (48, 32)
    corners = scene.tri_vertices.reshape(-1, 3)
    sx, sy, depth = project(view, corners)
    assert np.all(depth > 0)
    assert np.all(np.abs(sx) <= 1.0 - 0.05 + 1e-9) and np.all(np.abs(sy) <= 1.0 - 0.05 + 1e-9)
    # Tight: some corner touches the margin, so the model fills the frame.
    assert max(np.abs(sx).max(), np.abs(sy).max()) == pytest.approx(0.95, rel=1e-6)
    # Traced: no pixel on the image border sees the mesh, the centre pixel does.
    gb = render_gbuffer_with(scene, camera_basis(view))
    ids = gb.material_id
    border = np.concatenate([ids[0], ids[-1], ids[:, 0], ids[:, -1]])
    assert np.all(border == -1)
    assert np.any(ids >= 0)


def test_frame_box_of_a_point_and_of_a_flat_box():
    for lo, hi in (((2.0, 2.0, 2.0), (2.0, 2.0, 2.0)), ((0.0, 0.0, 0.0), (4.0, 0.0, 4.0))):
        v = frame_box(lo, hi, 16, 16)
        camera_basis(v)
        assert np.all(np.isfinite(v.eye)) and np.linalg.norm(v.eye - v.look_at) > 0


def test_auto_view_direction_fov_and_up():
    scene = load_scene("cornell")
    v = auto_view(scene, 32, 32)
    d = (v.look_at - v.eye) / np.linalg.norm(v.look_at - v.eye)
    assert v.name == "auto" and v.fov_deg == 40.0 and list(v.up) == [0, 1, 0]
    assert d[1] < 0 and d[2] < 0 and d[0] < 0  # from the front right (+x, +z), above (+y)
    assert np.degrees(np.arcsin(-d[1])) == pytest.approx(25.0)


def test_a_scene_with_views_gets_no_auto_view():
    assert AUTO_VIEW not in load_scene("cornell").views
    assert "views" not in load_scene("cornell").notices


def test_viewer_framing_is_the_shared_auto_view(tmp_path):
    from app.viewer.camera import framing_view

    obj = tmp_path / "c.obj"
    write_cube(obj, 2.0, np.array([1.0, 2.0, 3.0]))
    scene = load_scene(obj)
    a, b = framing_view(scene, 20, 10), auto_view(scene, 20, 10)
    np.testing.assert_array_equal(a.eye, b.eye)
    assert a.name == "auto"


def test_render_metric_and_bench_use_auto(tmp_path, capsys):
    obj = tmp_path / "cube.obj"
    write_cube(obj, 1.0, np.zeros(3))
    out = tmp_path / "o"
    assert main(["render", "--scene", str(obj), "--spp", "1", "--res", "12x8", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "note:" in err and "'auto'" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["view"] == "auto" and s["resolution"] == [12, 8]
    assert main(["metric", "--scene", str(obj), "--res", "16x16"]) == 0
    captured = capsys.readouterr()
    assert "view auto" in captured.out
    from app.commands.bench import _views

    args = argparse.Namespace(scene=str(obj), view=None, eye=None, look_at=None, up=None, fov=None, res=None,
                              all=False, quiet=True, command="bench")
    (scene, view), = _views(args, (16, 16))
    assert view.name == "auto" and (view.width, view.height) == (16, 16)
    # An explicit camera still wins.
    out2 = tmp_path / "o2"
    assert main(["render", "--scene", str(obj), "--eye", "0.5,0.5,3", "--look-at", "0.5,0.5,0", "--spp", "1",
                 "--res", "8x8", "--out", str(out2), "--quiet"]) == 0
    assert json.loads((out2 / "summary.json").read_text())["view"] == "cli"
