"""Scene files, mesh loaders, shipped scenes and their generators."""
from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from tracer import lobes as L
from tracer.errors import SceneError
from tracer.scene import View
from tracer.scene_file import ASSETS, SCENES, list_scenes, load_scene, parse_vec3
from tracer.textures import srgb_to_linear

ROOT = Path(__file__).resolve().parents[1]

MINIMAL = """
name = "t"
[materials.grey]
rho_d = [0.5, 0.5, 0.5]
[materials.lamp]
emission = [1, 1, 1]
[[quads]]
corners = [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]]
material = "grey"
[[quads]]
corners = [[0, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 0]]
material = "lamp"
[views.v]
eye = [0.5, 0.5, -2]
look_at = [0.5, 0.5, 0]
fov = 40
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def row(scene, name: str) -> np.ndarray:
    return scene.materials[scene.material_names.index(name)]


# ---------------------------------------------------------------------- shipped scenes
def test_list_scenes_names_the_shipped_scenes():
    assert {"cornell", "cornell-glossy", "office", "kitchen"} <= set(list_scenes())


@pytest.mark.parametrize("name, lobes, views, metric, resolution", [
    ("cornell", L.DIFFUSE, ["main"], "office", (256, 256)),
    ("cornell-glossy", L.DIFFUSE | L.GLOSSY | L.SPECULAR, ["main"], "office", (256, 256)),
    ("office", L.DIFFUSE | L.GLOSSY | L.SPECULAR, list("123456"), "office", (512, 512)),
    ("kitchen", L.DIFFUSE | L.GLOSSY | L.SPECULAR, list("123456"), "kitchen", (512, 512)),
])
def test_shipped_scene_loads(name, lobes, views, metric, resolution):
    scene = load_scene(name)
    assert scene.lobes_present() == lobes
    assert list(scene.views) == views
    assert scene.metric_params == metric
    assert all((v.width, v.height) == resolution for v in scene.views.values())
    assert scene.emitter_tri.size > 0 and scene.emitter_power > 0
    for array in (scene.tri_vertices, scene.tri_normals, scene.tri_uvs, scene.materials):
        assert np.all(np.isfinite(array))
    total = scene.materials[:, L.RHO_D:L.RHO_D + 3] + scene.materials[:, L.RHO_G:L.RHO_G + 3] \
        + scene.materials[:, L.RHO_S:L.RHO_S + 3]
    assert np.all(total <= 1.0 + 1e-9)
    if name in ("office", "kitchen"):
        assert 1000 <= scene.triangle_count <= 8000


def test_cornell_box_matches_the_published_data():
    scene = load_scene("cornell")
    view = scene.view("main")
    np.testing.assert_array_equal(view.eye, [278, 273, -800])
    np.testing.assert_array_equal(view.look_at, [278, 273, -799])
    assert view.fov_deg == pytest.approx(np.degrees(2 * np.arctan(12.5 / 35.0)), abs=1e-4)
    light = scene.emitter_tri
    assert light.size == 2
    np.testing.assert_allclose(scene.tri_vertices[light][..., 1], 548.7)
    np.testing.assert_allclose(scene.tri_geo_normal[light], [[0, -1, 0]] * 2)  # one-sided, facing down
    assert scene.tri_area[light].sum() == pytest.approx(130.0 * 105.0)
    np.testing.assert_array_equal(row(scene, "light")[L.EMIT:L.EMIT + 3], [18.387, 13.9873, 6.75357])
    assert row(scene, "light")[L.TWO_SIDED_EMIT] == 0
    np.testing.assert_array_equal(row(scene, "red")[L.RHO_D:L.RHO_D + 3], [0.570068, 0.0430135, 0.0443706])
    assert scene.triangle_count == 32  # 5 walls, the light, 2 blocks of 5 faces: 16 quads
    # Walls face into the box, so every wall normal points towards the box centre.
    centre = np.array([278.0, 274.4, 279.6])
    walls = np.isin(scene.tri_material, [scene.material_names.index(n) for n in ("red", "green")])
    to_centre = centre - scene.tri_vertices[walls].mean(axis=1)
    assert np.all(np.sum(scene.tri_geo_normal[walls] * to_centre, axis=1) > 0)


def test_cornell_glossy_materials():
    scene = load_scene("cornell-glossy")
    tall, short = row(scene, "tall_block"), row(scene, "short_block")
    assert tall[L.GLOSSY_MODEL] == L.PHONG and tall[L.PHONG_N] == 50
    np.testing.assert_array_equal(tall[L.RHO_G:L.RHO_G + 3], [0.5] * 3)
    assert np.all(tall[L.RHO_D:L.RHO_D + 3] > 0)
    assert short[L.SPECULAR_MODEL] == L.MIRROR
    np.testing.assert_array_equal(short[L.RHO_S:L.RHO_S + 3], [0.9] * 3)


def _primary_hits(scene, view, size):
    """Material index per pixel (-1 = miss), one ray through each pixel centre, with embree directly."""
    from embreex import mesh_construction, rtcore_scene

    embree = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(embree, scene.tri_vertices.astype(np.float32))
    forward = (view.look_at - view.eye) / np.linalg.norm(view.look_at - view.eye)
    right = np.cross(forward, view.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    half = np.tan(np.radians(view.fov_deg) / 2)
    s = ((np.arange(size) + 0.5) / size * 2 - 1) * half
    dirs = forward + s[None, :, None] * right - s[:, None, None] * up
    dirs = (dirs / np.linalg.norm(dirs, axis=2, keepdims=True)).reshape(-1, 3)
    origins = np.repeat(view.eye[None], len(dirs), axis=0)
    prim = embree.run(origins.astype(np.float32), dirs.astype(np.float32))
    return np.where(prim >= 0, scene.tri_material[np.maximum(prim, 0)], -1)


@pytest.mark.parametrize("name", ["office", "kitchen"])
def test_room_views_show_objects_not_blank_walls(name):
    """Paper section 3: each view shows a range of objects and materials, no blank walls or ceilings."""
    scene = load_scene(name)
    emissive = np.any(scene.materials[:, L.EMIT:L.EMIT + 3] > 0, axis=1)
    for view in scene.views.values():
        material = _primary_hits(scene, view, 32)
        hit = material >= 0
        assert hit.mean() >= 0.85, f"view {view.name} looks out of the room"
        cover = np.bincount(material[hit], minlength=len(scene.materials)) / material.size
        surfaces = np.count_nonzero((cover >= 0.02) & ~emissive)
        assert surfaces >= 4, f"view {view.name}: only {surfaces} materials cover 2 % of the image"
        assert cover.max() <= 0.6, f"view {view.name}: {scene.material_names[cover.argmax()]} fills the view"
        assert len(np.unique(material[hit])) >= 6


def test_room_scenes_have_gloss_of_both_kinds_and_textures():
    for name in ("office", "kitchen"):
        scene = load_scene(name)
        m = scene.materials[np.unique(scene.tri_material)]
        glossy = (m[:, L.GLOSSY_MODEL] > 0)
        alpha = np.where(m[:, L.GLOSSY_MODEL] == L.PHONG, np.inf, m[:, L.ALPHA_X])
        high = glossy & ((alpha <= L.HIGH_GLOSS_MAX_ALPHA) |
                         ((m[:, L.GLOSSY_MODEL] == L.PHONG) & (m[:, L.PHONG_N] >= L.HIGH_GLOSS_MIN_PHONG_N)))
        assert np.any(high) and np.any(glossy & ~high), name
        assert np.any(m[:, L.GLOSSY_MODEL] == L.WARD) and np.any(m[:, L.GLOSSY_MODEL] == L.PHONG), name
        assert scene.textures.count >= 2 and np.any(m[:, L.TEX_D] >= 0), name
    office = load_scene("office")
    assert np.any(office.materials[:, L.SPECULAR_MODEL] == L.DIELECTRIC)


def _compare_trees(expected_dir: Path, produced_dir: Path, names: list[str]) -> None:
    produced = sorted(p.relative_to(produced_dir) for p in produced_dir.rglob("*") if p.is_file())
    assert produced, "the generator wrote nothing"
    for rel in produced:
        assert rel.parts[0] in names
        committed = expected_dir / rel
        assert committed.is_file(), f"{rel} is generated but not committed"
        assert committed.read_bytes() == (produced_dir / rel).read_bytes(), f"{rel} differs from the generator"
    committed = sorted(p.relative_to(expected_dir) for p in expected_dir.rglob("*")
                       if p.is_file() and p.relative_to(expected_dir).parts[0] in names)
    assert committed == produced


@pytest.mark.parametrize("script, names", [
    ("make_rooms.py", ["office.toml", "office", "kitchen.toml", "kitchen"]),
    ("make_cornell.py", ["cornell.toml", "cornell-glossy.toml"]),
])
def test_generators_reproduce_the_committed_files(tmp_path, script, names):
    subprocess.run([sys.executable, "-W", "error", str(ASSETS / "generators" / script), str(tmp_path)],
                   check=True, capture_output=True, timeout=120)
    _compare_trees(SCENES, tmp_path, names)


# ---------------------------------------------------------------------- the TOML format
def test_minimal_scene_and_overrides(tmp_path):
    path = write(tmp_path, MINIMAL)
    scene = load_scene(path)
    assert scene.name == "t" and scene.metric_params == "office"
    assert (scene.view("v").width, scene.view("v").height) == (512, 512)
    np.testing.assert_array_equal(scene.environment, 0)
    extra = View("top", np.array([0.5, 3, 0.5]), np.array([0.5, 0, 0.5]), np.array([0, 0, 1.0]), 60, 10, 10)
    scene = load_scene(str(path), views={"top": extra}, resolution=(64, 48))
    assert list(scene.views) == ["v", "top"]
    assert all((v.width, v.height) == (64, 48) for v in scene.views.values())
    grey = row(scene, "grey")
    assert grey[L.GLOSSY_MODEL] == 0 and grey[L.SPECULAR_MODEL] == 0 and grey[L.TEX_D] == -1
    # Neutral values for the unused parameters.
    assert (grey[L.ALPHA_X], grey[L.ALPHA_Y], grey[L.PHONG_N], grey[L.IOR]) == (0.1, 0.1, 1.0, 1.5)


def test_full_material_rows(tmp_path):
    Image.fromarray(np.full((2, 2, 3), 128, np.uint8)).save(tmp_path / "tex.png")
    text = MINIMAL + """
[materials.ward]
rho_d = 0.2
glossy = { model = "ward", rho = [0.3, 0.2, 0.1], alpha_x = 0.05, alpha_y = 0.2 }
[materials.ggx]
glossy = { model = "ggx", rho = 0.5, alpha = 0.3 }
[materials.mirror]
rho_d = [0.1, 0.1, 0.1]
specular = { model = "mirror", rho = 0.8 }
[materials.glass]
specular = { model = "dielectric", rho = 1, ior = 1.33 }
[materials.textured]
diffuse_texture = "tex.png"
[materials.tinted]
diffuse_texture = "tex.png"
rho_d = [0.5, 0.25, 1]
[materials.panel]
emission = [2, 3, 4]
two_sided = true
"""
    scene = load_scene(write(tmp_path, text))
    ward = row(scene, "ward")
    assert ward[L.GLOSSY_MODEL] == L.WARD and (ward[L.ALPHA_X], ward[L.ALPHA_Y]) == (0.05, 0.2)
    np.testing.assert_array_equal(ward[L.RHO_D:L.RHO_D + 3], [0.2] * 3)
    np.testing.assert_array_equal(ward[L.RHO_G:L.RHO_G + 3], [0.3, 0.2, 0.1])
    ggx = row(scene, "ggx")
    assert ggx[L.GLOSSY_MODEL] == L.GGX and ggx[L.ALPHA_X] == ggx[L.ALPHA_Y] == 0.3
    assert row(scene, "mirror")[L.SPECULAR_MODEL] == L.MIRROR
    glass = row(scene, "glass")
    assert glass[L.SPECULAR_MODEL] == L.DIELECTRIC and glass[L.IOR] == 1.33
    textured, tinted = row(scene, "textured"), row(scene, "tinted")
    assert textured[L.TEX_D] == tinted[L.TEX_D] == 0 and scene.textures.count == 1  # one file, stored once
    np.testing.assert_array_equal(textured[L.RHO_D:L.RHO_D + 3], [1, 1, 1])
    np.testing.assert_array_equal(tinted[L.RHO_D:L.RHO_D + 3], [0.5, 0.25, 1])
    np.testing.assert_allclose(scene.textures.data, srgb_to_linear(128 / 255), atol=1e-15)
    panel = row(scene, "panel")
    assert panel[L.TWO_SIDED_EMIT] == 1
    np.testing.assert_array_equal(panel[L.EMIT:L.EMIT + 3], [2, 3, 4])


def test_boxes_cylinders_and_quads_face_outwards(tmp_path):
    text = MINIMAL + """
[[boxes]]
centre = [3, 0.5, 0]
size = [1, 2, 0.5]
rotate = [10, 30, 0]
material = "grey"
[[cylinders]]
base = [5, 0, 0]
top = [5, 2, 1]
radius = 0.3
segments = 8
material = "grey"
"""
    scene = load_scene(write(tmp_path, text))
    assert scene.triangle_count == 4 + 12 + 8 * 4
    box = slice(4, 16)
    centroid = scene.tri_vertices[box].mean(axis=1)
    assert np.all(np.sum(scene.tri_geo_normal[box] * (centroid - [3, 0.5, 0]), axis=1) > 0)
    assert scene.tri_area[box].sum() == pytest.approx(2 * (1 * 2 + 1 * 0.5 + 2 * 0.5))
    cyl = slice(16, None)
    axis = np.array([0, 2, 1]) / np.sqrt(5)
    rel = scene.tri_vertices[cyl].mean(axis=1) - [5, 0, 0]
    outward = rel - np.outer(rel @ axis, axis)
    along = scene.tri_geo_normal[cyl] @ axis
    side = np.abs(along) < 0.5
    assert np.count_nonzero(side) == 16
    assert np.all(np.sum(scene.tri_geo_normal[cyl][side] * outward[side], axis=1) > 0)
    # Caps: the top one faces along the axis, the bottom one against it.
    height = rel @ axis
    assert np.all(np.sign(along[~side]) == np.sign(height[~side] - np.sqrt(5) / 2))
    assert np.all(np.sum(scene.tri_normals[cyl][side] * scene.tri_geo_normal[cyl][side][:, None], axis=2) > 0)


def test_mesh_in_scene_with_transform_and_override(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    text = MINIMAL + """
[[meshes]]
path = "tri.obj"
material = "grey"
transform = { scale = [2, 1, 1], rotate = [0, 90, 0], translate = [10, 0, 0] }
[[meshes]]
path = "tri.obj"
transform = { scale = [-1, 1, 1] }
"""
    scene = load_scene(write(tmp_path, text))
    moved, mirrored = scene.tri_vertices[4], scene.tri_vertices[5]
    # scale x by 2, then 90 degrees about y maps +x to -z, then translate.
    np.testing.assert_allclose(moved, [[10, 0, 0], [10, 0, -2], [10, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(scene.tri_normals[4], [[1, 0, 0]] * 3, atol=1e-12)
    assert scene.material_names[scene.tri_material[4]] == "grey"
    # Mirroring keeps the winding normal and the shading normals on the same side.
    assert np.all(scene.tri_normals[5] @ scene.tri_geo_normal[5] > 0.99)
    assert mirrored[:, 0].min() == -1
    assert scene.material_names[scene.tri_material[5]] == "tri/default"


# ---------------------------------------------------------------------- bad input
BAD_CASES = [
    # (description, replacement (old, new) or appended text, expected message part)
    ("negative rho_d", ("rho_d = [0.5, 0.5, 0.5]", "rho_d = [0.5, -0.2, 0.5]"),
     "materials.grey.rho_d: negative value -0.2"),
    ("nan rho_d", ("rho_d = [0.5, 0.5, 0.5]", "rho_d = [nan, 0.5, 0.5]"), "materials.grey.rho_d: non-finite"),
    ("inf emission", ("emission = [1, 1, 1]", "emission = [inf, 1, 1]"), "materials.lamp.emission: non-finite"),
    ("unknown glossy model", None, "materials.bad.glossy.model: unknown model 'blinn'"),
    ("unknown specular model", None, "materials.bad.specular.model: unknown model 'chrome'"),
    ("missing glossy rho", None, "materials.bad.glossy.rho: missing required field"),
    ("missing phong n", None, "materials.bad.glossy.n: missing required field"),
    ("zero ward alpha", None, "materials.bad.glossy.alpha: must be positive"),
    ("phong with alpha", None, "materials.bad.glossy.alpha: unknown field"),
    ("unknown material field", None, "materials.bad.rho_dd: unknown field"),
    ("type field", None, "materials.bad.type: unknown field"),
    ("sum above one", None, "materials.bad: rho_d + rho_g + rho_s = [1.1, 0.6, 0.6] exceeds 1"),
    ("coloured glass", None, "materials.bad.specular: a dielectric material must have rho_d = 0"),
    ("missing texture", None, "materials.bad.diffuse_texture: file not found: none.png"),
    ("two_sided not bool", None, "materials.bad.two_sided: expected true or false"),
    ("undefined material", ('material = "grey"', 'material = "gray"'),
     "quads[0].material: material 'gray' is not defined"),
    ("missing quad material", ('material = "grey"', ""), "quads[0].material: missing required field"),
    ("missing mesh", None, "meshes[0].path: file not found: box.obj"),
    ("unknown top-level field", None, "s.toml.enviroment: unknown field"),
    ("look_at equals eye", ("look_at = [0.5, 0.5, 0]", "look_at = [0.5, 0.5, -2]"),
     "views.v.look_at: equals eye"),
    ("up parallel", ("fov = 40", "fov = 40\nup = [0, 0, 3]"), "views.v.up: parallel to the view direction"),
    ("fov 180", ("fov = 40", "fov = 180"), "views.v.fov: 180 outside (0, 180)"),
    ("fov 0", ("fov = 40", "fov = 0"), "views.v.fov: 0 outside (0, 180)"),
    ("missing fov", ("fov = 40", ""), "views.v.fov: missing required field"),
    ("bad corners", ("corners = [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]]", "corners = [[0, 0, 0]]"),
     "quads[0].corners: expected four"),
    ("bad resolution", None, "s.toml: resolution: must be positive"),
]
APPENDED = {
    "unknown glossy model": '[materials.bad]\nglossy = { model = "blinn", rho = 0.1, n = 3 }',
    "unknown specular model": '[materials.bad]\nspecular = { model = "chrome", rho = 0.1 }',
    "missing glossy rho": '[materials.bad]\nglossy = { model = "ward", alpha = 0.1 }',
    "missing phong n": '[materials.bad]\nglossy = { model = "phong", rho = 0.1 }',
    "zero ward alpha": '[materials.bad]\nglossy = { model = "ward", rho = 0.1, alpha = 0.0 }',
    "phong with alpha": '[materials.bad]\nglossy = { model = "phong", rho = 0.1, n = 10, alpha = 0.1 }',
    "unknown material field": "[materials.bad]\nrho_dd = 0.5",
    "type field": '[materials.bad]\ntype = "diffuse"',
    "sum above one": ('[materials.bad]\nrho_d = [0.6, 0.1, 0.1]\nglossy = { model = "phong", rho = 0.3, n = 10 }\n'
                      'specular = { model = "mirror", rho = [0.2, 0.2, 0.2] }'),
    "coloured glass": '[materials.bad]\nrho_d = 0.1\nspecular = { model = "dielectric", rho = 1 }',
    "missing texture": '[materials.bad]\ndiffuse_texture = "none.png"',
    "two_sided not bool": "[materials.bad]\ntwo_sided = 1",
    "missing mesh": '[[meshes]]\npath = "box.obj"',
}
PREPENDED = {"unknown top-level field": "enviroment = [1, 1, 1]", "bad resolution": "resolution = [0, 10]"}


@pytest.mark.parametrize("case, edit, expected", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_scene_file_names_file_and_field(tmp_path, case, edit, expected):
    text = MINIMAL
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1], 1)
    text = PREPENDED.get(case, "") + "\n" + text + "\n" + APPENDED.get(case, "")
    with pytest.raises(SceneError) as info:
        load_scene(write(tmp_path, text))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(tmp_path / "s.toml")) or message.startswith("s.toml")
    assert expected in message


def test_malformed_toml_reports_the_line(tmp_path):
    with pytest.raises(SceneError, match=r"s.toml: malformed TOML: .*line 3"):
        load_scene(write(tmp_path, 'name = "x"\n[materials.a]\nrho_d = = 0.1\n[views.v]\n'))


def test_unknown_scene_name_and_missing_file(tmp_path):
    with pytest.raises(SceneError, match="no-such-scene: no such scene file or shipped scene"):
        load_scene("no-such-scene")
    with pytest.raises(SceneError, match="file not found"):
        load_scene(tmp_path / "missing.toml")
    (tmp_path / "mesh.ply").write_text("ply")
    with pytest.raises(SceneError, match="unsupported mesh format"):
        load_scene(tmp_path / "mesh.ply")


def test_bad_views_argument(tmp_path):
    bad = View("x", np.zeros(3), np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), 200.0, 8, 8)
    with pytest.raises(SceneError, match=r"views.x.fov: 200 outside"):
        load_scene(write(tmp_path, MINIMAL), views={"x": bad})


def test_parse_vec3():
    np.testing.assert_array_equal(parse_vec3("1, 2.5,-3", "--eye"), [1, 2.5, -3])
    for text in ("1,2", "1,2,3,4", "a,b,c", "1,nan,2", ""):
        with pytest.raises(SceneError, match="--eye"):
            parse_vec3(text, "--eye")


# ---------------------------------------------------------------------- OBJ / MTL
OBJ = """mtllib m.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
vn 0 0.6 0.8
usemtl plastic
f 1/1/1 2/2/1 3/3/2 4/4/1
usemtl chrome
f 1/1 2/2 3/3
usemtl glass
f 1 2 3
usemtl lamp
f 1 2 3
usemtl textured
f 1/1 2/2 3/3
usemtl hot
f 1 2 3
usemtl fresnel
f 1 2 3
usemtl undefined
f 1 2 3
"""
MTL = """# test materials
newmtl plastic
Kd 0.5 0.4 0.3
Ks 0.2 0.2 0.2
Ns 120
illum 2
newmtl chrome
Kd 0.05 0.05 0.05
Ks 0.9 0.8 0.7
illum 3
newmtl glass
Kd 0.3 0.3 0.3
Ni 1.45
illum 7
newmtl lamp
Kd 0.1 0.1 0.1
Ke 5 4 3
newmtl textured
Kd 0.5 0.5 0.5
map_Kd -s 1 1 1 t.png
newmtl hot
Kd 0.9 0.7 0.5
Ks 0.3 0.3 0.3
Ns 10
newmtl fresnel
Ks 0.6 0.6 0.6
illum 5
"""


def test_obj_mtl_mapping(tmp_path, caplog):
    (tmp_path / "m.obj").write_text(OBJ)
    (tmp_path / "m.mtl").write_text(MTL)
    Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]]], np.uint8)).save(tmp_path / "t.png")
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(tmp_path / "m.obj")
    assert list(scene.views) == ["auto"] and scene.metric_params == "office" and scene.name == "m"
    np.testing.assert_array_equal(scene.environment, 0)
    with pytest.raises(SceneError, match="no view named"):
        scene.view("main")
    plastic = row(scene, "m/plastic")
    np.testing.assert_array_equal(plastic[L.RHO_D:L.RHO_D + 3], [0.5, 0.4, 0.3])
    np.testing.assert_array_equal(plastic[L.RHO_G:L.RHO_G + 3], [0.2] * 3)
    assert plastic[L.GLOSSY_MODEL] == L.PHONG and plastic[L.PHONG_N] == 120
    chrome = row(scene, "m/chrome")
    assert chrome[L.SPECULAR_MODEL] == L.MIRROR and chrome[L.GLOSSY_MODEL] == 0
    np.testing.assert_array_equal(chrome[L.RHO_S:L.RHO_S + 3], [0.9, 0.8, 0.7])
    glass = row(scene, "m/glass")
    assert glass[L.SPECULAR_MODEL] == L.DIELECTRIC and glass[L.IOR] == 1.45
    np.testing.assert_array_equal(glass[L.RHO_D:L.RHO_D + 3], 0)  # glass is glass
    lamp = row(scene, "m/lamp")
    np.testing.assert_array_equal(lamp[L.EMIT:L.EMIT + 3], [5, 4, 3])
    assert lamp[L.TWO_SIDED_EMIT] == 0 and lamp[L.GLOSSY_MODEL] == 0
    textured = row(scene, "m/textured")
    assert textured[L.TEX_D] == 0 and scene.textures.count == 1
    np.testing.assert_array_equal(textured[L.RHO_D:L.RHO_D + 3], [0.5] * 3)  # Kd multiplies map_Kd
    np.testing.assert_allclose(scene.textures.data, [[1, 0, 0], [0, 1, 0]], atol=1e-15)
    assert row(scene, "m/fresnel")[L.SPECULAR_MODEL] == L.MIRROR
    # Kd + Ks > 1 in red: every lobe and channel scaled by one factor so that red sums to 1
    # (the hue and the diffuse/glossy balance are kept), with a warning.
    hot = row(scene, "m/hot")
    np.testing.assert_allclose(hot[L.RHO_D:L.RHO_D + 3] + hot[L.RHO_G:L.RHO_G + 3], np.array([1.2, 1.0, 0.8]) / 1.2)
    np.testing.assert_allclose(hot[L.RHO_D:L.RHO_D + 3] / hot[L.RHO_G:L.RHO_G + 3], [3, 7 / 3, 5 / 3])
    assert any("material hot" in r.message and "scaled down" in r.message for r in caplog.records)
    assert any("undefined" in r.message for r in caplog.records)
    assert row(scene, "m/undefined")[L.RHO_D] == 0.5
    # Per-corner normals and uvs from the file; the quad is fan-triangulated.
    assert scene.triangle_count == 9
    np.testing.assert_allclose(scene.tri_normals[0], [[0, 0, 1], [0, 0, 1], [0, 0.6, 0.8]])
    # trimesh triangulates the quad (0, 1, 2), (2, 3, 0) (the OBJ reader is trimesh's)
    np.testing.assert_array_equal(scene.tri_uvs[1], [[1, 1], [0, 1], [0, 0]])
    np.testing.assert_array_equal(scene.tri_uvs[3], 0)  # no vt
    np.testing.assert_allclose(scene.tri_normals[3], [[0, 0, 1]] * 3)  # no vn: the face normal


def test_obj_and_mtl_accept_tabs_and_runs_of_blanks_after_the_keyword(tmp_path):
    Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]]], np.uint8)).save(tmp_path / "t.png")
    (tmp_path / "m.obj").write_text(OBJ)
    (tmp_path / "m.mtl").write_text(MTL)
    spaced = load_scene(tmp_path / "m.obj")
    tabbed_dir = tmp_path / "tabbed"
    tabbed_dir.mkdir()
    (tabbed_dir / "t.png").write_bytes((tmp_path / "t.png").read_bytes())
    for name, text in (("m.obj", OBJ), ("m.mtl", MTL)):
        lines = [line.replace(" ", "\t", 1) if k % 2 else line.replace(" ", "  \t ", 1)
                 for k, line in enumerate(text.splitlines())]
        (tabbed_dir / name).write_text("\n".join(lines) + "\n")
    tabbed = load_scene(tabbed_dir / "m.obj")
    assert tabbed.material_names == spaced.material_names
    np.testing.assert_array_equal(tabbed.materials, spaced.materials)
    np.testing.assert_array_equal(tabbed.tri_vertices, spaced.tri_vertices)
    np.testing.assert_array_equal(tabbed.tri_uvs, spaced.tri_uvs)
    np.testing.assert_array_equal(tabbed.tri_normals, spaced.tri_normals)


def test_obj_degenerate_triangles_are_dropped_with_a_warning(tmp_path, caplog):
    (tmp_path / "d.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(tmp_path / "d.obj")
    assert scene.triangle_count == 1
    assert any("dropped 2 degenerate" in r.message and "d.obj" in r.message for r in caplog.records)


def test_obj_non_finite_vertex_raises_naming_the_mesh(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match=r"bad.obj: vertices: non-finite coordinates in vertex 2"):
        load_scene(tmp_path / "bad.obj")
    scene_file = write(tmp_path, MINIMAL + '[[meshes]]\npath = "bad.obj"\n')
    with pytest.raises(SceneError, match=r"bad.obj: vertices: non-finite"):
        load_scene(scene_file)


def test_obj_bad_face_index_and_bad_number(tmp_path):
    """One line naming the file (trimesh reads the OBJ, so no line numbers)."""
    (tmp_path / "a.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    with pytest.raises(SceneError, match=r"a.obj: cannot read OBJ: a face refers to a missing vertex"):
        load_scene(tmp_path / "a.obj")
    (tmp_path / "b.obj").write_text("v 0 zero 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match=r"b.obj: (cannot read OBJ|vertices: non-finite coordinates in vertex 1)"):
        load_scene(tmp_path / "b.obj")
    (tmp_path / "c.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")
    with pytest.raises(SceneError, match=r"c.obj: cannot read OBJ"):
        load_scene(tmp_path / "c.obj")
    (tmp_path / "d.obj").write_text("v 0 zero 0\n")
    with pytest.raises(SceneError, match=r"d.obj: geometry: no faces"):
        load_scene(tmp_path / "d.obj")


def test_mtl_negative_value_raises(tmp_path):
    (tmp_path / "n.obj").write_text("mtllib n.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    (tmp_path / "n.mtl").write_text("newmtl a\nKd 0.5 -0.1 0.5\n")
    with pytest.raises(SceneError, match=r"n.mtl: materials.a.Kd: negative value -0.1"):
        load_scene(tmp_path / "n.obj")


# ---------------------------------------------------------------------- glTF
def _gltf_scene(tmp_path: Path, suffix: str) -> Path:
    mesh = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]], process=False)
    image = Image.fromarray(np.array([[[255, 255, 255], [0, 0, 0]]], np.uint8))
    material = trimesh.visual.material.PBRMaterial(
        baseColorFactor=[0.8, 0.6, 0.4, 1.0], metallicFactor=0.25, roughnessFactor=0.5,
        emissiveFactor=[0.0, 0.5, 1.0], baseColorTexture=image)
    mesh.visual = trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [0, 1]], material=material)
    path = tmp_path / f"g{suffix}"
    trimesh.Scene(mesh).export(str(path))
    return path


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_metallic_roughness_mapping(tmp_path, suffix):
    scene = load_scene(_gltf_scene(tmp_path, suffix))
    m = scene.materials[0]
    base = np.round(np.array([0.8, 0.6, 0.4]) * 255) / 255  # trimesh keeps colour factors as 8 bits
    metallic, roughness = 0.25, 0.5
    np.testing.assert_allclose(m[L.RHO_D:L.RHO_D + 3], base * (1 - metallic) * 0.96, rtol=1e-12)
    # The metal's glossy tint follows the base colour texture per texel (a glossy texture).
    texels = srgb_to_linear(np.array([[1.0] * 3, [0.0] * 3]))  # white and black texels
    np.testing.assert_allclose(m[L.RHO_G:L.RHO_G + 3], 1.0)
    assert m[L.TEX_G] == 2  # texture 1, counted from 1
    tex = scene.textures
    glossy = tex.data[tex.offset[1]:tex.offset[1] + tex.width[1] * tex.height[1]]
    np.testing.assert_allclose(glossy, metallic * base * texels + (1 - metallic) * 0.04, rtol=1e-12)
    assert m[L.GLOSSY_MODEL] == L.GGX and m[L.ALPHA_X] == m[L.ALPHA_Y] == pytest.approx(roughness**2)
    np.testing.assert_allclose(m[L.EMIT:L.EMIT + 3], [0.0, 0.5, 1.0])
    assert m[L.TEX_D] == 0 and m[L.TEX_E] == 0 and scene.textures.count == 2
    np.testing.assert_allclose(scene.tri_uvs[0], [[0, 0], [1, 0], [0, 1]], atol=1e-7)


def test_gltf_uv_origin_is_flipped_to_bottom_left_and_normals_transformed(tmp_path):
    """A hand-written glTF: its uv v = 0.25 (from the top) must become v = 0.75 (from the bottom)."""
    import base64

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    nrm = np.array([[0, 0, 1], [0, 0.6, 0.8], [0, 0, 1]], np.float32)
    uv = np.array([[0, 0.25], [1, 0.25], [0, 1]], np.float32)
    blob = pos.tobytes() + nrm.tobytes() + uv.tobytes()
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "translation": [10, 0, 0], "scale": [2, 1, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                "roughnessFactor": 0.0}}],
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 36, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 72, "byteLength": 24}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                       "min": [0, 0, 0], "max": [1, 1, 0]},
                      {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC3"},
                      {"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2"}],
    }
    path = tmp_path / "hand.gltf"
    path.write_text(json.dumps(doc))
    scene = load_scene(path)
    np.testing.assert_allclose(scene.tri_uvs[0], [[0, 0.75], [1, 0.75], [0, 0]], atol=1e-7)
    np.testing.assert_allclose(scene.tri_vertices[0], [[10, 0, 0], [12, 0, 0], [10, 1, 0]])
    expected = np.array([0, 0.6, 0.8]) / np.array([2, 1, 1])  # inverse transpose of the node scale
    np.testing.assert_allclose(scene.tri_normals[0, 1], expected / np.linalg.norm(expected), atol=1e-7)
    m = scene.materials[0]
    assert m[L.ALPHA_X] == pytest.approx(1e-3)  # roughness 0 is clamped to the smallest GGX alpha
    np.testing.assert_allclose(m[L.RHO_D:L.RHO_D + 3] + m[L.RHO_G:L.RHO_G + 3], 1.0)


def test_readme_example_loads(tmp_path):
    """The documented example in assets/README.md is a valid scene file."""
    readme = (ASSETS / "README.md").read_text(encoding="utf-8")
    example = readme.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "textures").mkdir()
    Image.fromarray(np.full((4, 4, 3), 200, np.uint8)).save(tmp_path / "textures" / "wood.png")
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "chair.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = load_scene(write(tmp_path, example, "example.toml"))
    assert scene.name == "example" and list(scene.views) == ["main"]
    assert (scene.view("main").width, scene.view("main").height) == (640, 480)
    assert scene.lobes_present() == L.DIFFUSE | L.GLOSSY  # only materials in use count
    assert row(scene, "brushed")[L.ALPHA_Y] == 0.2 and row(scene, "glass")[L.SPECULAR_MODEL] == L.DIELECTRIC
