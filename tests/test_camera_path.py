"""Camera paths (tracer/camera_path.py): the CSV format, interpolation, still and moving,
bad input, and the shipped paths of assets/camera_paths/ with their generator."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from tracer import lobes as L
from tracer.bvh import Bvh
from tracer.camera import camera_basis
from tracer.camera_path import COLUMNS, HEADER, CameraPath
from tracer.errors import SceneError
from tracer.scene_file import ASSETS, load_scene

PATHS = ASSETS / "camera_paths"
UP = [0.0, 1.0, 0.0]


def path_of(times, eyes, looks, ups=None, fovs=None, **kw) -> CameraPath:
    n = len(times)
    return CameraPath(times, eyes, looks, [UP] * n if ups is None else ups, [60.0] * n if fovs is None else fovs, **kw)


def unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------- reading and writing
def test_write_then_read_gives_the_same_path(tmp_path):
    rng = np.random.default_rng(7)
    n = 9
    times = np.cumsum(rng.uniform(0.01, 1.3, n)) - 0.005
    eyes = rng.uniform(-3, 3, (n, 3))
    looks = eyes + rng.normal(size=(n, 3))
    ups = np.array(UP) + 0.1 * rng.normal(size=(n, 3))
    fovs = rng.uniform(20, 100, n)
    path = CameraPath(times, eyes, looks, ups, fovs)
    file = path.write(tmp_path / "p.csv", comments=["a comment", "another"],
                      extra={"mode": ["fly"] * n, "frame_ms": [1 / 3] * n})
    text = file.read_text(encoding="utf-8")
    assert text.startswith("# a comment\n# another\n" + HEADER + ",mode,frame_ms\n")
    back = CameraPath.read(file)
    for name in ("times", "eye", "look_at", "up", "fov_deg"):
        np.testing.assert_array_equal(getattr(back, name), getattr(path, name), err_msg=name)
    assert back.rows == tuple(range(4, 4 + n))  # rows are the file's lines: 2 comments, the header
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"]  # no temporary file left behind


def test_write_replaces_a_file_with_the_usual_mode_and_says_when_it_cannot(tmp_path):
    path = path_of([0.0], [[0, 0, 0]], [[0, 0, 1]])
    file = tmp_path / "p.csv"
    file.write_text("old", encoding="utf-8")
    os.chmod(file, 0o600)
    mask = os.umask(0o022)
    try:
        path.write(file)
    finally:
        os.umask(mask)
    assert file.stat().st_mode & 0o777 == 0o644  # a new file, as the umask makes it
    assert CameraPath.read(file).fov_deg[0] == 60.0
    with pytest.raises(SceneError, match=r"^.*missing/p\.csv: cannot write: No such file or directory$"):
        path.write(tmp_path / "missing" / "p.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]


def test_the_columns_may_stand_in_any_order_among_others():
    """A recording puts its own columns first and the pose's among them (app/viewer/record.py)."""
    order = ["wall_s", "fov", "camera", "up_z", "up_y", "up_x", "look_z", "look_y", "look_x", "eye_z", "eye_y",
             "eye_x", "t", "frame_ms"]
    values = {"t": "0.5", "eye_x": "1", "eye_y": "2", "eye_z": "3", "look_x": "1", "look_y": "2", "look_z": "4",
              "up_x": "0", "up_y": "1", "up_z": "0", "fov": "45", "wall_s": "9.1", "camera": '"fly, fast"',
              "frame_ms": "16.7"}
    text = "# pic view 1.0\n" + ",".join(order) + "\n\n" + ",".join(values[c] for c in order) + "\r\n"
    path = CameraPath.from_csv(text, source="rec.csv")
    assert path.rows == (4,)
    np.testing.assert_array_equal(path.eye, [[1, 2, 3]])
    np.testing.assert_array_equal(path.look_at, [[1, 2, 4]])
    assert path.times[0] == 0.5 and path.fov_deg[0] == 45.0


def test_a_utf8_byte_order_mark_is_skipped(tmp_path):
    file = tmp_path / "bom.csv"
    file.write_bytes(b"\xef\xbb\xbf" + (HEADER + "\n0,0,0,0,0,0,1,0,1,0,50\n").encode())
    assert CameraPath.read(file).fov_deg[0] == 50.0


def test_the_readme_example_reads():
    readme = (ASSETS / "README.md").read_text(encoding="utf-8")
    example = readme.split("## Camera paths", 1)[1].split("```csv\n", 1)[1].split("```", 1)[0]
    path = CameraPath.from_csv(example, source="assets/README.md")
    assert len(path) == 2 and path.stops() == [(0.0, 2.0)]


# ---------------------------------------------------------------------- interpolation
@pytest.fixture(scope="module")
def walk() -> CameraPath:
    """A move with a turn, a turn in place (90 degrees), then a zoom and a roll."""
    return path_of([1.0, 3.0, 4.0, 6.0],
                   [[0, 1, 0], [2, 1, 0], [2, 1, 0], [2, 1.5, 1]],
                   [[0, 1, 2], [2, 1, 3], [5, 1, 0], [6, 1.5, 1]],
                   ups=[UP, UP, [0, 2, 0], [0, 1, 1]], fovs=[60, 50, 50, 30])


def test_poses_are_exact_at_the_rows(walk):
    for i, t in enumerate(walk.times):
        pose = walk.pose(t)
        np.testing.assert_array_equal(pose.eye, walk.eye[i])
        np.testing.assert_array_equal(pose.look_at, walk.look_at[i])
        assert pose.fov_deg == walk.fov_deg[i]
        forward = unit(walk.look_at[i] - walk.eye[i])
        expected_up = unit(walk.up[i] - (walk.up[i] @ forward) * forward)
        np.testing.assert_allclose(pose.up, expected_up, atol=1e-15)


def test_eye_and_fov_move_linearly_and_the_view_turns_at_a_constant_rate(walk):
    for i in range(len(walk) - 1):
        t0, t1 = walk.times[i], walk.times[i + 1]
        f0, f1 = unit(walk.look_at[i] - walk.eye[i]), unit(walk.look_at[i + 1] - walk.eye[i + 1])
        turn = math.acos(np.clip(f0 @ f1, -1, 1))
        d0, d1 = np.linalg.norm(walk.look_at[i] - walk.eye[i]), np.linalg.norm(walk.look_at[i + 1] - walk.eye[i + 1])
        for s in (0.1, 0.25, 0.5, 0.9):
            pose = walk.pose(t0 + s * (t1 - t0))
            np.testing.assert_allclose(pose.eye, (1 - s) * walk.eye[i] + s * walk.eye[i + 1], rtol=0, atol=1e-14)
            assert pose.fov_deg == pytest.approx((1 - s) * walk.fov_deg[i] + s * walk.fov_deg[i + 1], abs=1e-12)
            offset = pose.look_at - pose.eye
            forward = unit(offset)
            # On the great circle from f0 to f1, s of the way: s * turn from f0, (1 - s) * turn from f1.
            assert math.acos(np.clip(forward @ f0, -1, 1)) == pytest.approx(s * turn, abs=1e-7)
            assert math.acos(np.clip(forward @ f1, -1, 1)) == pytest.approx((1 - s) * turn, abs=1e-7)
            assert np.linalg.norm(offset) == pytest.approx((1 - s) * d0 + s * d1, rel=1e-12)
            assert np.linalg.norm(pose.up) == pytest.approx(1, abs=1e-12)
            assert abs(pose.up @ forward) < 1e-12
            u0, u1 = unit(walk.up[i]), unit(walk.up[i + 1])
            lerp = (1 - s) * u0 + s * u1
            np.testing.assert_allclose(pose.up, unit(lerp - (lerp @ forward) * forward), atol=1e-12)
            camera_basis(pose.view(8, 8))


def test_a_turn_in_place_sweeps_at_a_constant_angular_speed(walk):
    """From t = 3 to 4 the eye stays and the view turns by 90 degrees: linear look-at would turn
    it 2x faster in the middle than at the ends; here each quarter turns 22.5 degrees."""
    angles = [math.degrees(math.acos(np.clip(unit(walk.pose(t).look_at - walk.eye[1]) @ [0, 0, 1], -1, 1)))
              for t in (3.0, 3.25, 3.5, 3.75)]
    np.testing.assert_allclose(angles, [0.0, 22.5, 45.0, 67.5], atol=1e-9)


def test_the_first_pose_is_held_before_the_path_and_the_last_after_it(walk):
    for t, i in ((0.0, 0), (-50.0, 0), (0.999, 0), (6.0, -1), (7.5, -1), (1e6, -1)):
        pose = walk.pose(t)
        np.testing.assert_array_equal(pose.eye, walk.eye[i])
        np.testing.assert_array_equal(pose.look_at, walk.look_at[i])
        assert pose.fov_deg == walk.fov_deg[i]
    assert walk.duration == 6.0
    with pytest.raises(ValueError):
        walk.pose(float("nan"))


# ---------------------------------------------------------------------- still and moving
@pytest.fixture(scope="module")
def stop_and_go() -> CameraPath:
    """Held from 0 to 0.5, moves to 1.5, still to 3.5, moves to 4.5, still to the end at 8.5."""
    a, b, c = [0, 1, 0], [1.1, 0.9, 0.3], [1, 1, 2]
    return path_of([0.5, 1.5, 3.5, 4.5, 8.5], [a, b, b, c, c],
                   [[0, 1, 5], [1.7, 0.3, 4.9], [1.7, 0.3, 4.9], [3, 1, 2], [3, 1, 2]])


def test_moving_and_stops(stop_and_go):
    p = stop_and_go
    assert p.stops() == [(0.0, 0.5), (1.5, 3.5), (4.5, 8.5)]
    expected = {0.0: False, 0.2: False, 0.5: True, 1.0: True, 1.4999: True, 1.5: False, 2.5: False, 3.4999: False,
                3.5: True, 4.0: True, 4.5: False, 8.5: False, 20.0: False}
    assert {t: p.moving(t) for t in expected} == expected
    assert not p.moves_between(1.5, 3.5) and not p.moves_between(5.0, 9.0)
    assert p.moves_between(1.4, 1.6) and p.moves_between(3.4, 3.6) and p.moves_between(0.0, 8.5)


def test_a_stop_holds_exactly_the_same_pose(stop_and_go):
    """The viewer and the bench restart nothing while the camera is still: the pose does not
    change by a single bit during a stop."""
    first = stop_and_go.pose(1.5)
    for t in np.linspace(1.5, 3.5, 17):
        pose = stop_and_go.pose(t)
        for a, b in zip(pose, first):
            np.testing.assert_array_equal(a, b)


def test_still_allows_rounding_below_eps_and_ignores_the_look_at_distance():
    base = [1.0, 1.0, 0.0]
    p = path_of([0, 1, 2], [base, [1.0, 1.0, 1e-12], [1.0, 1.0, 1e-12]], [[1, 1, 4], [1, 1, 4], [1, 1, 9]])
    assert p.stops() == [(0.0, 2.0)]
    assert p.stops(eps=0.0) == [(1.0, 2.0)]
    assert p.moving(0.5, eps=0.0) and not p.moving(0.5)


def test_frames_run_from_zero_to_the_duration(stop_and_go):
    frames = stop_and_go.frames(10)
    assert len(frames) == 86 and frames[0] == 0.0 and frames[-1] == 8.5
    np.testing.assert_array_equal(frames, np.arange(86) / 10)
    thirds = stop_and_go.frames(3)
    assert len(thirds) == 26 and thirds[-1] == pytest.approx(25 / 3)
    assert path_of([0.0], [[0, 0, 0]], [[0, 0, 1]]).frames(30).tolist() == [0.0]


@pytest.mark.parametrize("fps", [0, -10, float("nan"), float("inf"), "fast"])
def test_frames_refuse_a_rate_that_is_not_positive(stop_and_go, fps):
    with pytest.raises(SceneError) as err:
        path_of(list(stop_and_go.times), stop_and_go.eye, stop_and_go.look_at, source="p.csv").frames(fps)
    message = str(err.value)
    assert message.startswith("p.csv: fps ") and "\n" not in message


# ---------------------------------------------------------------------- bad input
GOOD = ["0,0,1,0,0,1,1,0,1,0,60", "1,1,1,0,1,1,1,0,1,0,60", "2,2,1,0,2,1,1,0,1,0,60"]


def replace(row: str, column: str, value: str) -> str:
    cells = row.split(",")
    cells[COLUMNS.index(column)] = value
    return ",".join(cells)


def bad_rows(row_index: int, column: str, value: str) -> str:
    rows = list(GOOD)
    rows[row_index] = replace(rows[row_index], column, value)
    return HEADER + "\n" + "\n".join(rows) + "\n"


BAD = {  # case -> (file text, row, the field named)
    "missing column": (HEADER.replace(",up_z", "") + "\n0,0,1,0,0,1,1,0,1,60\n", 1, "up_z"),
    "no header": ("\n".join(GOOD) + "\n", 1, "t: missing column"),
    "column twice": (HEADER + ",eye_x\n" + GOOD[0] + ",3\n", 1, "eye_x"),
    "nan": (bad_rows(1, "eye_y", "nan"), 3, "eye_y"),
    "inf": (bad_rows(2, "fov", "inf"), 4, "fov"),
    "not a number": (bad_rows(0, "look_z", "one"), 2, "look_z"),
    "empty value": (bad_rows(1, "up_x", " "), 3, "up_x"),
    "short row": (HEADER + "\n" + GOOD[0] + "\n0.5,1,1\n", 3, "eye_z"),
    "long row": (HEADER + "\n" + GOOD[0] + ",7\n", 2, "12 values"),
    "equal times": (bad_rows(2, "t", "1"), 4, "t"),
    "decreasing times": (bad_rows(1, "t", "-0.5"), 3, "t"),
    "negative start": (bad_rows(0, "t", "-1"), 2, "t"),
    "header only": (HEADER + "\n", 1, "no rows"),
    "header and comments only": ("# pic view\n" + HEADER + "\n# nothing\n\n", 2, "no rows"),
    "up parallel to the view": (HEADER + "\n" + GOOD[0] + "\n1,1,1,0,1,1,1,0,0,2,60\n", 3, "up_x,up_y,up_z"),
    "zero up": (HEADER + "\n" + GOOD[0] + "\n" + "1,1,1,0,1,1,1,0,0,0,60\n", 3, "up_x,up_y,up_z"),
    "look-at equals eye": (HEADER + "\n" + GOOD[0] + "\n1,1,1,0,1,1,0,0,1,0,60\n", 3, "look_x,look_y,look_z"),
    "fov zero": (bad_rows(0, "fov", "0"), 2, "fov"),
    "fov 180": (bad_rows(1, "fov", "180"), 3, "fov"),
    "fov negative": (bad_rows(2, "fov", "-30"), 4, "fov"),
    "eye far away": (bad_rows(1, "eye_x", "1e11"), 3, "eye_x"),
    "turn of 180 degrees": (HEADER + "\n0,0,1,0,0,1,1,0,1,0,60\n1,0,1,0,0,1,-1,0,1,0,60\n", 3,
                            "look_x,look_y,look_z"),
    "view passes through up between rows": (HEADER + "\n0,0,0,0,0,1,0.1,0,1,0,60\n1,0,0,0,0,1,-0.1,0,1,0,60\n", 3,
                                            "up_x,up_y,up_z"),
    "a NUL byte": (HEADER + "\n" + GOOD[0] + "\n\x00\n", 3, "NUL"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_naming_the_file_the_row_and_the_field(tmp_path, case):
    text, row, field = BAD[case]
    file = tmp_path / "flight.csv"
    file.write_text(text, encoding="utf-8", newline="")
    with pytest.raises(SceneError) as err:
        CameraPath.read(file)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{file}: row {row}: ") and field in message, message


def test_bad_bytes_and_files(tmp_path):
    cases = {"latin-1.csv": (HEADER + "\n" + GOOD[0] + "\n# caf\xe9\n").encode("latin-1"), "empty.csv": b"",
             "blank.csv": b" \n\n\t\n"}
    expected = {"latin-1.csv": "row 3: not UTF-8 text (byte 0xe9", "empty.csv": "empty file",
                "blank.csv": "empty file", "missing.csv": "cannot read", "folder": "cannot read"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "folder").mkdir()
    for name, words in expected.items():
        with pytest.raises(SceneError) as err:
            CameraPath.read(tmp_path / name)
        message = str(err.value)
        assert message.startswith(f"{tmp_path / name}: ") and words in message and "\n" not in message, message


def test_a_path_made_in_memory_numbers_its_poses():
    with pytest.raises(SceneError, match=r"^recorder: pose 2: fov: 200 outside \(0, 180\) degrees$"):
        path_of([0, 1], [[0, 0, 0]] * 2, [[0, 0, 1]] * 2, fovs=[60, 200], source="recorder")
    with pytest.raises(SceneError, match="^recorder: no poses"):
        path_of([], np.zeros((0, 3)), np.zeros((0, 3)), source="recorder")


def test_the_arrays_cannot_be_changed_after_the_checks(walk):
    with pytest.raises(ValueError):
        walk.eye[0, 0] = np.nan


# ---------------------------------------------------------------------- the shipped paths
SHIPPED = ("office", "kitchen")
MARGIN = 0.25  # metres: the least distance from an eye to any surface (the shipped views keep 0.3)


@pytest.fixture(scope="module")
def shipped():
    return {name: (CameraPath.read(PATHS / f"{name}.csv"), load_scene(name)) for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_paths_move_turn_stop_and_end_with_a_long_stop(shipped, name):
    path, scene = shipped[name]
    assert 10.0 <= path.duration <= 20.0
    stops = path.stops()
    assert stops[-1][1] == path.duration and stops[-1][1] - stops[-1][0] >= 4.0
    assert len(stops) >= 3 and all(end - start >= 2.0 for start, end in stops)
    eye_moves = np.linalg.norm(np.diff(path.eye, axis=0), axis=1) > 0
    forward = path.look_at - path.eye
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    turns = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", forward[:-1], forward[1:]), -1, 1))) > 1e-6
    assert np.any(eye_moves) and np.any(turns & ~eye_moves), "a move and a turn in place"
    start = path.pose(0.0)
    assert any(np.array_equal(start.eye, v.eye) and np.array_equal(start.look_at, v.look_at)
               for v in scene.views.values()), "the path starts at one of the scene's views"
    for t in path.frames(10):
        basis = camera_basis(path.view(t, 64, 64))
        assert np.all(np.isfinite(basis.right)) and np.all(np.isfinite(basis.up))


def _closest_distance(p: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    closest = trimesh.triangles.closest_point(triangles, np.repeat(p[None], len(triangles), axis=0))
    return np.linalg.norm(closest - p, axis=1)


def _distance_to_surfaces(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Each point's exact distance to the nearest triangle.  A triangle's bounding box is no
    farther than the triangle, so only triangles whose boxes lie within the distance to the
    triangle of the nearest box can be nearer: the others are skipped."""
    lo, hi = triangles.min(axis=1), triangles.max(axis=1)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        box = np.linalg.norm(np.maximum(0.0, np.maximum(lo - p, p - hi)), axis=1)
        bound = _closest_distance(p, triangles[[int(box.argmin())]])[0]
        out[i] = _closest_distance(p, triangles[box <= bound]).min()
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_paths_stay_inside_the_room_and_away_from_every_surface(shipped, name):
    path, scene = shipped[name]
    times = path.frames(50)
    eyes = np.array([path.pose(t).eye for t in times])
    corners = scene.tri_vertices.reshape(-1, 3)
    assert np.all(eyes > corners.min(axis=0) + MARGIN) and np.all(eyes < corners.max(axis=0) - MARGIN)
    distance = _distance_to_surfaces(eyes, scene.tri_vertices)
    # The distance changes no faster than the eye moves: between two samples it can dip by at
    # most half the step below the smaller of the two.
    step = np.linalg.norm(np.diff(eyes, axis=0), axis=1).max()
    worst = int(distance.argmin())
    assert distance[worst] - step / 2 >= MARGIN, f"t = {times[worst]:.2f} s: {distance[worst]:.3f} m from a surface"


def test_the_surface_distance_is_exact():
    """_distance_to_surfaces on a box room, and its pruning against every triangle of a soup."""
    box = trimesh.creation.box(extents=(4, 3, 5))
    triangles = box.vertices[box.faces]
    points = np.array([[0.0, 0.0, 0.0], [1.9, 1.4, 2.4], [1.0, -1.3, 0.5]])
    expected = [1.5, 0.1, 0.2]
    np.testing.assert_allclose(_distance_to_surfaces(points, triangles), expected, atol=1e-12)
    rng = np.random.default_rng(3)
    soup = rng.normal(size=(300, 3, 3))
    for p in rng.normal(size=(5, 3)) * 2:
        assert _distance_to_surfaces(p[None], soup)[0] == _closest_distance(p, soup).min()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_paths_look_at_the_room_not_at_a_wall(shipped, name):
    """Four times a second: one ray per pixel at 32 x 32 stays in the room (85 % hit), sees at
    least three non-emissive materials on 2 % of the image each, and no material fills more
    than three quarters of it."""
    path, scene = shipped[name]
    bvh = Bvh(scene.tri_vertices)
    emissive = np.any(scene.materials[:, L.EMIT:L.EMIT + 3] > 0, axis=1)
    size = 32
    s = (np.arange(size) + 0.5) / size * 2 - 1
    for t in path.frames(4):
        basis = camera_basis(path.view(t, size, size))
        dirs = basis.forward + s[None, :, None] * basis.right - s[:, None, None] * basis.up
        dirs = np.ascontiguousarray((dirs / np.linalg.norm(dirs, axis=2, keepdims=True)).reshape(-1, 3), np.float32)
        origins = np.ascontiguousarray(np.repeat(basis.eye[None], len(dirs), axis=0), np.float32)
        hit_t, prim = np.empty(len(dirs), np.float32), np.empty(len(dirs), np.int32)
        bvh.intersect(origins, dirs, hit_t, prim, np.empty_like(hit_t), np.empty_like(hit_t))
        hit = prim >= 0
        material = scene.tri_material[prim[hit]]
        cover = np.bincount(material, minlength=len(scene.materials)) / len(dirs)
        where = f"{name} at t = {t:g} s"
        assert hit.mean() >= 0.85, f"{where} looks out of the room"
        assert np.count_nonzero((cover >= 0.02) & ~emissive) >= 3, f"{where}: fewer than three materials"
        assert cover.max() <= 0.75, f"{where}: {scene.material_names[cover.argmax()]} fills the view"


def test_the_generator_reproduces_the_committed_paths(tmp_path):
    script = ASSETS / "generators" / "make_camera_paths.py"
    subprocess.run([sys.executable, "-W", "error", str(script), str(tmp_path)], check=True, capture_output=True,
                   timeout=120)
    produced = sorted(p.name for p in tmp_path.iterdir())
    assert produced == sorted(p.name for p in PATHS.glob("*.csv")) == [f"{n}.csv" for n in sorted(SHIPPED)]
    for name in produced:
        assert (tmp_path / name).read_bytes() == (PATHS / name).read_bytes(), f"{name} differs from the generator"
