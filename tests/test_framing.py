"""Automatic framing: a scene without views gets the view ``auto``."""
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
    from app.cli.commands.bench import _views

    args = argparse.Namespace(scene=str(obj), view=None, eye=None, look_at=None, up=None, fov=None, res=None,
                              all=False, quiet=True, command="bench")
    [(scene, view)], _inputs = _views(args, (16, 16))
    assert view.name == "auto" and (view.width, view.height) == (16, 16)
    # An explicit camera still wins.
    out2 = tmp_path / "o2"
    assert main(["render", "--scene", str(obj), "--eye", "0.5,0.5,3", "--look-at", "0.5,0.5,0", "--spp", "1",
                 "--res", "8x8", "--out", str(out2), "--quiet"]) == 0
    assert json.loads((out2 / "summary.json").read_text())["view"] == "cli"


def box_obj_lines(lo, hi, first: int) -> list[str]:
    """OBJ lines of an axis-aligned box (vertex numbers from ``first``)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    corners = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0), (x0, y0, z1), (x1, y0, z1), (x1, y1, z1),
               (x0, y1, z1)]
    faces = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (4, 8, 7, 3), (1, 5, 8, 4), (2, 3, 7, 6)]
    return [f"v {x} {y} {z}" for x, y, z in corners] + \
        ["f " + " ".join(str(first + i - 1) for i in face) for face in faces]


def write_animal(path, head: str):
    """A long body (4 x 1 x 1) on legs with a raised head at one end of its length: ``head`` is
    '+x', '-x', '+z' or '-z'; the length runs along the head's axis."""
    sign = 1.0 if head[0] == "+" else -1.0
    along = "xz".index(head[1])

    def place(a_lo, a_hi, y_lo, y_hi, c_lo, c_hi):  # (along the length, height, across)
        lo, hi = [0.0, y_lo, 0.0], [0.0, y_hi, 0.0]
        lo[2 * along], hi[2 * along] = sorted((sign * a_lo, sign * a_hi))
        lo[2 - 2 * along], hi[2 - 2 * along] = c_lo, c_hi
        return lo, hi

    parts = [place(-2.0, 2.0, 1.0, 2.0, -0.5, 0.5),  # body
             place(1.8, 2.8, 1.5, 3.0, -0.4, 0.4),  # head and neck, higher than the back
             place(-1.9, -1.5, 0.0, 1.0, -0.4, 0.4), place(1.5, 1.9, 0.0, 1.0, -0.4, 0.4),  # legs
             place(-2.4, -2.0, 1.6, 1.9, -0.1, 0.1)]  # tail
    lines = []
    for lo, hi in parts:
        lines += box_obj_lines(lo, hi, 1 + 8 * (len(lines) // 14))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("head", ["+x", "-x", "+z", "-z"])
def test_an_elongated_obj_is_framed_from_the_end_its_head_is_at(tmp_path, head):
    # The defect guarded against: a loaded bare model (the cow) was framed from behind it.
    from tracer.framing import front_direction

    obj = tmp_path / "animal.obj"
    write_animal(obj, head)
    scene = load_scene(obj)
    front, why = front_direction(scene)
    expected = np.zeros(3)
    expected["xyz".index(head[1])] = 1.0 if head[0] == "+" else -1.0
    np.testing.assert_array_equal(front, expected)
    assert head in why
    view = scene.views[AUTO_VIEW]
    towards_eye = (view.eye - view.look_at) / np.linalg.norm(view.eye - view.look_at)
    # three-quarter front view: 30 degrees off the front, 25 above
    horizontal = towards_eye - towards_eye[1] * np.array([0.0, 1.0, 0.0])
    cos = float(horizontal @ expected) / np.linalg.norm(horizontal)
    assert np.degrees(np.arccos(cos)) == pytest.approx(30.0, abs=1e-6)
    assert np.degrees(np.arcsin(towards_eye[1])) == pytest.approx(25.0, abs=1e-6)


def test_gltf_faces_plus_z_and_a_compact_obj_too(tmp_path):
    from gltf_writer import write_gltf

    from tracer.framing import front_direction

    obj = tmp_path / "animal.obj"
    write_animal(obj, "-x")
    scene = load_scene(obj)
    positions = scene.tri_vertices.reshape(-1, 3).astype(np.float32)
    glb = write_gltf(tmp_path / "animal.gltf", {"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0]}},
                     [], positions, np.zeros((len(positions), 2), np.float32),
                     np.arange(len(positions), dtype=np.uint32))
    front, why = front_direction(load_scene(glb))
    assert list(front) == [0.0, 0.0, 1.0] and "glTF" in why  # the specification's front, whatever the shape
    cube = tmp_path / "cube.obj"
    write_cube(cube, 1.0, np.zeros(3))
    assert list(front_direction(load_scene(cube))[0]) == [0.0, 0.0, 1.0]
