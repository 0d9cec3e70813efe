"""A hostile-input corpus: malformed and extreme scene files, generated here at test
time, each run through ``tracer.load_scene`` and then ``tracer.render`` in both sampling modes.

Every case declares its outcome: a :class:`SceneError` whose message is one line naming the file,
the field and the value, or a render at 8x8 whose every image is finite.  A handful of the error
cases also go through ``pic render`` / ``pic metric``: exit status 2, one line on stderr, nothing
written.  Radiance beyond the supported range (emission or environment 1e300, a map's scale
1e308) and scenes outside the supported scales and positions are in tests/test_scene_range.py;
Russian roulette at depth in tests/test_integrator_furnace.py.
"""
from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from app.cli import main
from gltf_writer import gltf_document, save_gltf
from tracer import SceneError, load_scene, render
from cli_checks import one_line_error

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
SQUARE_UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
SQUARE_INDICES = [0, 1, 2, 0, 2, 3]
SQUARE_NORMALS = np.tile([0.0, 0.0, 1.0], (4, 1))
GREY = {"name": "grey", "pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, 0.5, 1], "metallicFactor": 0}}


# ---------------------------------------------------------------------- file builders
def _gltf(directory: Path, name: str, edit: Callable[[dict], None] | None = None, *, material=GREY,
          images=(), positions=SQUARE, uvs=SQUARE_UV, indices=SQUARE_INDICES, normals=SQUARE_NORMALS) -> Path:
    """A one-square glTF (tests/gltf_writer.py) with ``edit`` applied to its JSON document."""
    doc, blob = gltf_document(material, list(images), positions, uvs, indices, normals)
    if edit is not None:
        edit(doc)
    return save_gltf(directory / name, doc, blob)


def _set(path: list, value) -> Callable[[dict], None]:
    """An edit that sets doc[path[0]][path[1]]... = value."""
    def edit(doc):
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return edit


ROOM = """
name = "room"
[materials.wall]
rho_d = 0.5
[materials.lamp]
emission = 5
{materials}
[[quads]]  # floor, facing up
corners = [[-2, 0, -2], [-2, 0, 2], [2, 0, 2], [2, 0, -2]]
material = "wall"
[[quads]]  # back wall, facing the camera
corners = [[-2, 0, -2], [2, 0, -2], [2, 2, -2], [-2, 2, -2]]
material = "wall"
[[quads]]  # ceiling lamp, facing down
corners = {lamp}
material = "lamp"
{objects}
[views.front]
eye = [0, 1, 3]
look_at = [0, 0.6, 0]
fov = 50
resolution = [8, 8]
"""
LAMP = "[[-0.5, 1.9, -0.5], [0.5, 1.9, -0.5], [0.5, 1.9, 0.5], [-0.5, 1.9, 0.5]]"
OBJECT_BOX = '[[boxes]]\ncentre = [0, 0.5, 0]\nsize = [1, 1, 1]\nmaterial = "object"\n'


def _room(directory: Path, name: str, *, material: str = "", objects: str = OBJECT_BOX, lamp: str = LAMP) -> Path:
    """The room: a Lambert floor and back wall, a lamp, and ``objects`` (by default a box of the
    material ``[materials.object]`` given by ``material``, the TOML lines of its table)."""
    materials = f"[materials.object]\n{material}\n" if material else ""
    path = directory / name
    path.write_text(ROOM.format(materials=materials, lamp=lamp, objects=objects), encoding="utf-8")
    return path


def _edited_room(directory: Path, *replace: tuple[str, str], first: str = "", lamp: str = LAMP) -> Path:
    """The room with a grey box, its text edited by (old, new) pairs and ``first`` put on top."""
    path = _room(directory, "room.toml", material="rho_d = 0.5", lamp=lamp)
    text = path.read_text()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    path.write_text(first + text)
    return path


# A 2-micrometre square lamp at the ceiling (facing down); emission 1.25e12 gives it the power
# of the 1 m square one with emission 5.
TINY_LAMP = "[[0, 1.9, 0], [2e-6, 1.9, 0], [2e-6, 1.9, 2e-6], [0, 1.9, 2e-6]]"


def _room_with_mesh(directory: Path, name: str, mesh: Path, transform: str = "") -> Path:
    """The room with ``mesh`` (a file in the same folder) standing in it."""
    table = f'[[meshes]]\npath = "{mesh.name}"\n' + (f"transform = {transform}\n" if transform else
                                                      'transform = { translate = [-0.5, 0.1, 0] }\n')
    return _room(directory, name, objects=table)


def _obj(directory: Path, name: str, text: str, mtl: str | None = None, *, bom: bool = False) -> Path:
    if mtl is not None:
        (directory / (Path(name).stem + ".mtl")).write_text(mtl, encoding="utf-8")
        text = f"mtllib {Path(name).stem}.mtl\n" + text
    path = directory / name
    path.write_bytes(("\ufeff" if bom else "").encode("utf-8") + text.encode("utf-8"))
    return path


OBJ_SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n"


def _textured_gltf(directory: Path, name: str, uvs=SQUARE_UV, factor=(1.0, 1.0, 1.0)) -> Path:
    base = np.array([[[200, 60, 30], [20, 200, 90]], [[90, 90, 250], [250, 250, 250]]], np.uint8)
    mr = np.zeros((2, 2, 3), np.uint8)
    mr[..., 1] = [[40, 200], [120, 255]]  # G: roughness
    mr[..., 2] = [[0, 255], [255, 0]]  # B: metallic
    material = {"name": "painted", "pbrMetallicRoughness": {
        "baseColorTexture": {"index": 0}, "metallicRoughnessTexture": {"index": 1},
        "baseColorFactor": [*factor, 1.0]}}
    return _gltf(directory, name, material=material, images=[base, mr], uvs=uvs)


def _glb_truncated(directory: Path, name: str) -> Path:
    path = _gltf(directory, name)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 40])
    return path


# ---------------------------------------------------------------------- the corpus
@dataclass(frozen=True)
class Case:
    """One hostile input: ``build(folder)`` writes it and returns the file to load; ``error`` is
    None for a scene that must render, else text the SceneError's message must hold (the field
    and the value)."""

    name: str
    build: Callable[[Path], Path]
    error: tuple[str, ...] | None = None


def _lobe_room(table: str) -> Callable[[Path], Path]:
    return lambda d: _room(d, "room.toml", material=table)


ERROR_CASES = [
    # glTF: indices beyond the four vertices, a negative count, singular nodes, a cycle, FLOAT indices
    Case("gltf-index-99", lambda d: _gltf(d, "i.gltf", indices=[0, 1, 99, 0, 2, 3]),
         ("meshes[0].primitives[0].indices", "99")),
    Case("gltf-index-2^31", lambda d: _gltf(d, "i.gltf", indices=[0, 1, 2**31, 0, 2, 3]),
         ("meshes[0].primitives[0].indices", str(2**31))),
    Case("gltf-index-2^32-1", lambda d: _gltf(d, "i.glb", indices=[0, 1, 2**32 - 1, 0, 2, 3]),
         ("meshes[0].primitives[0].indices", str(2**32 - 1))),
    Case("gltf-position-count--1", lambda d: _gltf(d, "c.gltf", _set(["accessors", 0, "count"], -1)),
         ("accessors[0].count", "-1")),
    Case("gltf-singular-matrix", lambda d: _gltf(d, "m.gltf", _set(["nodes", 0, "matrix"],
                                                                   [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])),
         ("nodes[0].matrix", "singular")),
    Case("gltf-scale-0", lambda d: _gltf(d, "s.gltf", _set(["nodes", 0, "scale"], [0, 0, 0])),
         ("nodes[0].scale", "[0, 0, 0]")),
    Case("gltf-scale-0-one-axis", lambda d: _gltf(d, "s.gltf", _set(["nodes", 0, "scale"], [1, 1, 0])),
         ("nodes[0].scale", "[1, 1, 0]")),
    Case("gltf-node-cycle", lambda d: _gltf(d, "n.gltf", _set(["nodes"], [{"children": [1]},
                                                                          {"children": [0], "mesh": 0}])),
         ("nodes[", "cycle")),
    Case("gltf-node-two-parents", lambda d: _gltf(d, "n.gltf", _set(["nodes"], [{"children": [2]}, {"children": [2]},
                                                                                {"mesh": 0}])),
         ("nodes[1].children", "node 2")),
    Case("gltf-float-indices", lambda d: _gltf(d, "f.gltf", _set(["accessors", 2, "componentType"], 5126)),
         ("meshes[0].primitives[0].indices", "FLOAT")),
    Case("gltf-nan-vertex", lambda d: _gltf(d, "v.gltf", positions=np.array(
        [[0, 0, 0], [1, 0, 0], [np.nan, 1, 0], [0, 1, 0]], np.float32)), ("vertices", "non-finite")),
    Case("gltf-inf-vertex", lambda d: _gltf(d, "v.glb", positions=np.array(
        [[0, 0, 0], [1, 0, 0], [np.inf, 1, 0], [0, 1, 0]], np.float32)), ("vertices", "non-finite")),
    Case("glb-truncated", lambda d: _glb_truncated(d, "t.glb"), ("cannot read glTF",)),
    # OBJ
    Case("obj-two-coordinates", lambda d: _obj(d, "v.obj", "v 0 0\nv 1 0\nv 1 1\nf 1 2 3\n"),
         ("vertex 1", "'v 0 0'", "2 coordinates")),
    Case("obj-one-short-vertex", lambda d: _obj(d, "v.obj", "v 0 0 0\nv 1 0 0\nv 1 1\nf 1 2 3\n"),
         ("vertex 3", "'v 1 1'")),
    Case("obj-inf-vertex", lambda d: _obj(d, "v.obj", "v 0 0 0\nv 1 0 0\nv inf 1 0\nf 1 2 3\n"),
         ("vertex 3", "non-finite")),
    # TOML
    Case("toml-mesh-scale-1e200", lambda d: _room_with_mesh(d, "room.toml", _obj(d, "sq.obj", OBJ_SQUARE),
                                                            "{ scale = 1e200 }"),
         ("meshes[0].transform", "scale 1e+200")),
    Case("toml-cylinder-segments-1e8", lambda d: _room(d, "room.toml", material="rho_d = 0.5", objects=(
        '[[cylinders]]\nbase = [0, 0, 0]\ntop = [0, 1, 0]\nradius = 0.2\nmaterial = "object"\n'
        "segments = 100000000\n")), ("cylinders[0].segments", "100000000", "10000")),
    Case("toml-view-resolution-1e5", lambda d: _edited_room(d, ("[8, 8]", "[100000, 100000]")),
         ("views.front.resolution", "100000x100000")),
    Case("toml-file-resolution-1e5", lambda d: _edited_room(d, ("resolution = [8, 8]\n", ""),
                                                            first="resolution = [100000, 100000]\n"),
         ("room.toml: resolution", "100000x100000")),
]


RENDER_CASES = [
    # glTF from the wild: metallic-roughness and base-colour textures, no mirror; extreme factors and uvs
    Case("gltf-textured-metallic-roughness", lambda d: _room_with_mesh(d, "room.toml", _textured_gltf(d, "p.gltf"))),
    Case("gltf-base-colour-factor-2", lambda d: _room_with_mesh(d, "room.toml", _textured_gltf(
        d, "p.glb", factor=(2.0, 2.0, 2.0)))),
    Case("gltf-nan-uvs", lambda d: _room_with_mesh(d, "room.toml", _textured_gltf(
        d, "p.gltf", uvs=np.full((4, 2), np.nan, np.float32)))),
    Case("gltf-1e30-uvs", lambda d: _room_with_mesh(d, "room.toml", _textured_gltf(
        d, "p.gltf", uvs=SQUARE_UV * np.float32(1e30)))),
    # one glossy lobe (with the walls' Lambert: H present, IS absent)
    *(Case(f"ggx-alpha-{a}", _lobe_room(f'glossy = {{ model = "ggx", rho = 0.8, alpha = {a} }}'))
      for a in ("1e-8", "1", "1e300")),
    *(Case(f"ward-alpha-{a}", _lobe_room(f'glossy = {{ model = "ward", rho = 0.8, alpha = {a} }}'))
      for a in ("1e-8", "1", "1e300")),
    *(Case(f"{m}-anisotropic-1e-8x1", _lobe_room(
        f'glossy = {{ model = "{m}", rho = 0.8, alpha_x = 1e-8, alpha_y = 1 }}')) for m in ("ggx", "ward")),
    *(Case(f"phong-n-{n}", _lobe_room(f'rho_d = 0.2\nglossy = {{ model = "phong", rho = 0.7, n = {n} }}'))
      for n in ("0", "1e-8", "1e6", "1e300")),
    # glass beside Lambert (no IG)
    *(Case(f"dielectric-ior-{ior}", _lobe_room(f'specular = {{ model = "dielectric", rho = 1, ior = {ior} }}'))
      for ior in ("1e-8", "1e8")),
    Case("mtl-ns-1e308", lambda d: _room_with_mesh(d, "room.toml", _obj(
        d, "gloss.obj", "usemtl shiny\n" + OBJ_SQUARE, "newmtl shiny\nKd 0.3 0.3 0.3\nKs 0.5 0.5 0.5\nNs 1e308\n"
        "illum 2\n"))),
    Case("obj-byte-order-mark", lambda d: _room_with_mesh(d, "room.toml", _obj(d, "bom.obj", OBJ_SQUARE, bom=True))),
    # a 2-micrometre lamp, bright enough to light the room as the 1 m one does
    Case("lamp-2-micrometres", lambda d: _edited_room(d, ("emission = 5", "emission = 1.25e12"), lamp=TINY_LAMP)),
]


def _ids(cases):
    return [c.name for c in cases]


# ---------------------------------------------------------------------- loading: one-line errors
@pytest.mark.parametrize("case", ERROR_CASES, ids=_ids(ERROR_CASES))
def test_a_broken_file_is_refused_in_one_line_naming_file_field_and_value(tmp_path, case):
    path = case.build(tmp_path)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    message = str(info.value)
    assert "\n" not in message
    assert path.name in message
    for needle in case.error:
        assert needle in message, f"{needle!r} not in {message!r}"


# ---------------------------------------------------------------------- rendering: finite images
class _Corpus:
    """The render cases' scenes, each built and loaded on first use and then shared (both modes)."""

    def __init__(self, tmp_path_factory):
        self.tmp_path_factory = tmp_path_factory
        self.scenes = {}

    def __getitem__(self, name: str):
        if name not in self.scenes:
            case = next(c for c in RENDER_CASES if c.name == name)
            self.scenes[name] = load_scene(case.build(self.tmp_path_factory.mktemp(name)))
        return self.scenes[name]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return _Corpus(tmp_path_factory)


@pytest.mark.parametrize("estimators", ["separate", "shared"])
@pytest.mark.parametrize("case", RENDER_CASES, ids=_ids(RENDER_CASES))
def test_a_valid_extreme_scene_renders_finite_images(corpus, case, estimators):
    scene = corpus[case.name]
    result = render(scene, "front", spp=1, seed=1, estimators=estimators)
    assert (result.width, result.height) == (8, 8)
    for name in (*result.components, "gold", "silver"):
        image = result.image(name)
        assert image.shape == (8, 8, 3) and np.all(np.isfinite(image)), name
        assert np.all(np.isfinite(result.mean_variance(name))), name
    assert result.image("gold").sum() > 0  # the lamp lights the room


def test_the_corpus_covers_h_with_an_absent_component(corpus):
    """The shared mode's former crash struck scenes with H and not all of ID, IG, IS."""
    from tracer.estimators import scene_components

    for name in ("ggx-alpha-1", "phong-n-0", "dielectric-ior-1e8", "mtl-ns-1e308", "gltf-textured-metallic-roughness"):
        have = scene_components(corpus[name].lobes_present(), "pure")
        assert "H" in have and len(have) < 5, (name, have)


def test_a_two_micrometre_lamp_is_kept_and_lights_the_room(corpus):
    """The degeneracy test is relative to the triangle's own size: a tiny lamp in a 4 m room is
    no zero-area triangle (it was dropped, and its light lost, by an absolute area test)."""
    scene = corpus["lamp-2-micrometres"]
    assert scene.emitter_tri.size == 2
    assert scene.emitter_power == pytest.approx(5.0 * 0.2126 + 5.0 * 0.7152 + 5.0 * 0.0722, rel=1e-6)
    d = render(scene, "front", spp=2, seed=2, components=("D",)).image("D")
    assert np.all(np.isfinite(d)) and d.mean() > 0


def test_a_degenerate_emissive_triangle_is_reported_with_its_lost_light(tmp_path, caplog):
    """A truly degenerate lamp (collinear corners) is still dropped; the warning says it emitted."""
    path = _edited_room(tmp_path, ('material = "object"\n', 'material = "object"\n[[quads]]\n'
                                   'corners = [[0, 1, 0], [1, 1, 0], [2, 1, 0], [3, 1, 0]]\nmaterial = "lamp"\n'))
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(path)
    warned = [r.getMessage() for r in caplog.records if "degenerate" in r.getMessage()]
    assert len(warned) == 1 and "quads[3]" in warned[0]
    assert "dropped 2 degenerate" in warned[0] and "2 of them emissive (material lamp)" in warned[0]
    assert scene.emitter_tri.size == 2  # the ceiling lamp alone


@pytest.mark.parametrize("header, shown", [({}, "materials[0]"), ({"name": "Paint"}, "Paint")])
def test_gltf_warnings_name_the_files_material_or_its_index(tmp_path, caplog, header, shown):
    material = dict(header, pbrMetallicRoughness={"baseColorFactor": [2, 2, 2, 1], "metallicFactor": 0})
    path = _gltf(tmp_path, "m.gltf", material=material)
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(path)
    warned = [r.getMessage() for r in caplog.records if "exceeds 1" in r.getMessage()]
    assert len(warned) == 1 and f"material {shown}:" in warned[0] and "__" not in warned[0]
    assert scene.material_names == [f"m/{shown}"]


@pytest.mark.parametrize("first", ["vertex", "mtllib"])
def test_an_obj_and_mtl_with_a_byte_order_mark_read_as_without_it(tmp_path, first):
    """A UTF-8 byte-order mark is no part of the first statement (it was read as one, so the
    first vertex or the mtllib went missing)."""
    (tmp_path / "m.mtl").write_bytes("\ufeffnewmtl red\nKd 0.7 0.1 0.1\n".encode("utf-8"))
    body = "usemtl red\n" + OBJ_SQUARE
    text = OBJ_SQUARE.replace("f 1 2 3", "mtllib m.mtl\nusemtl red\nf 1 2 3") if first == "vertex" \
        else "mtllib m.mtl\n" + body
    scene = load_scene(_obj(tmp_path, "bom.obj", text, bom=True), default_light=False)
    assert scene.triangle_count == 2 and scene.material_names == ["bom/red"]
    np.testing.assert_allclose(scene.materials[0, :3], [0.7, 0.1, 0.1])


def test_a_scaled_mesh_keeps_its_smooth_normals(tmp_path):
    """Normals transformed by the inverse transpose of a large scale are made unit again (they
    fell below the length finalize() trusts and were replaced by face normals)."""
    mesh = _obj(tmp_path, "bent.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0.6 0.8\nvn 0 0.6 0.8\nvn 0 0.6 0.8\n"
                "f 1//1 2//2 3//3\n")
    scene = load_scene(_room_with_mesh(tmp_path, "room.toml", mesh, "{ scale = 1e9 }"))
    bent = np.isclose(scene.tri_normals[..., 1], 0.6)
    assert bent.sum() == 3
    np.testing.assert_allclose(scene.tri_normals[bent], np.tile([0.0, 0.6, 0.8], (3, 1)), atol=1e-12)


# ---------------------------------------------------------------------- the command line
CLI_CASES = ["gltf-index-2^32-1", "gltf-node-cycle", "gltf-scale-0", "obj-two-coordinates",
             "toml-mesh-scale-1e200", "toml-cylinder-segments-1e8", "toml-view-resolution-1e5"]


@pytest.mark.parametrize("command", ["render", "metric"])
@pytest.mark.parametrize("name", CLI_CASES)
def test_pic_refuses_a_broken_file_in_one_line_with_status_2_and_writes_nothing(tmp_path, capsys, name, command):
    case = next(c for c in ERROR_CASES if c.name == name)
    folder = tmp_path / "in"
    folder.mkdir()
    path = case.build(folder)
    out = tmp_path / "out"
    argv = ["render", "--scene", str(path), "--spp", "1", "--out", str(out), "--quiet"] if command == "render" \
        else ["metric", "--scene", str(path)]
    if command == "render" and path.suffix != ".toml":
        argv += ["--eye", "0.5,0.5,2", "--look-at", "0.5,0.5,0", "--res", "8x8"]
    assert main(argv) == 2
    err = one_line_error(capsys)
    assert err.startswith(f"pic {command}: error: ") and path.name in err and case.error[0] in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]  # no output folder, no staging leftovers


def test_a_resolution_beyond_memory_names_the_scene_files_field_not_res(tmp_path, capsys, monkeypatch):
    """The memory check of pic render names what gave the resolution: the scene file's field when
    the user gave no --res."""
    render_module = importlib.import_module("tracer.render")  # tracer.render is the function

    monkeypatch.setattr(render_module, "available_memory", lambda: 10**9)
    path = _edited_room(tmp_path, ("resolution = [8, 8]", "resolution = [8192, 8192]"))
    out = tmp_path / "out"
    assert main(["render", "--scene", str(path), "--spp", "1", "--out", str(out), "--quiet"]) == 2
    err = one_line_error(capsys)
    assert "views.front.resolution 8192x8192" in err and "--res" not in err
    assert main(["render", "--scene", str(path), "--res", "8000x8000", "--spp", "1", "--out", str(out),
                 "--quiet"]) == 2
    assert "--res 8000x8000" in capsys.readouterr().err
    assert not out.exists()
