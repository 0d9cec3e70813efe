"""OBJ through trimesh: geometry, normals and uvs from trimesh's reader, the MTL
fields from trimesh's MTL reader, mapped to lobes by the project's own mtl_material."""
import logging

import numpy as np
import pytest
import trimesh
from PIL import Image

from app.cli import main
from app.files.imageio import read_exr
from tracer import lobes as L
from tracer.errors import SceneError
from tracer.meshes import load_obj, read_mtl
from tracer.scene_file import load_scene
from cli_checks import one_line_error

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def mat_row(scene, name):
    return scene.materials[scene.material_names.index(name)]


def test_a_trimesh_export_reads_back_as_trimesh_reads_it(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.export(tmp_path / "ico.obj")
    data = load_obj(tmp_path / "ico.obj")
    ref = trimesh.load(tmp_path / "ico.obj", process=False)
    np.testing.assert_array_equal(data.vertices, np.asarray(ref.vertices)[np.asarray(ref.faces)])
    assert data.vertices.shape == (len(mesh.faces), 3, 3)
    np.testing.assert_allclose(data.vertices, np.asarray(mesh.vertices)[np.asarray(mesh.faces)], atol=1e-7)


def test_every_mtl_field_survives_trimesh_and_maps_to_lobes(tmp_path):
    (tmp_path / "m.mtl").write_text(
        "newmtl lamp\nKd 0.1 0.1 0.1\nKe 5 4 3\n"
        "newmtl glass\nillum 4\nNi 1.33\nTf 0.9 0.8 0.7\n"
        "newmtl plastic\nKd 0.5 0.4 0.3  # a comment\nKs 0.2\nNs 120\nillum 2\n"
        "newmtl metal\nKs 0.9 0.8 0.7\nNs 250\nillum 3\n")
    raw = read_mtl(tmp_path / "m.mtl")
    np.testing.assert_array_equal(raw["lamp"]["ke"], [5, 4, 3])
    assert raw["glass"]["illum"] == 4 and raw["glass"]["ni"] == 1.33
    np.testing.assert_array_equal(raw["glass"]["tf"], [0.9, 0.8, 0.7])
    np.testing.assert_array_equal(raw["plastic"]["ks"], [0.2, 0.2, 0.2])  # one number means grey
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + QUAD + "".join(
        f"usemtl {n}\nf 1 2 3\n" for n in ("lamp", "glass", "plastic", "metal")))
    scene = load_scene(tmp_path / "m.obj")
    assert scene.material_names == ["m/lamp", "m/glass", "m/plastic", "m/metal"]  # the file's order
    np.testing.assert_array_equal(mat_row(scene, "m/lamp")[L.EMIT:L.EMIT + 3], [5, 4, 3])
    glass = mat_row(scene, "m/glass")
    assert glass[L.SPECULAR_MODEL] == L.DIELECTRIC and glass[L.IOR] == 1.33
    np.testing.assert_array_equal(glass[L.RHO_S:L.RHO_S + 3], [0.9, 0.8, 0.7])
    plastic = mat_row(scene, "m/plastic")
    assert plastic[L.GLOSSY_MODEL] == L.PHONG and plastic[L.PHONG_N] == 120
    np.testing.assert_array_equal(plastic[L.RHO_D:L.RHO_D + 3], [0.5, 0.4, 0.3])
    metal = mat_row(scene, "m/metal")
    assert metal[L.GLOSSY_MODEL] == L.GGX and metal[L.ALPHA_X] == pytest.approx(0.25)
    assert scene.env_select == 0.0 and "light" not in scene.notices  # the lamp lights it


def test_missing_mtl_warns_and_renders_grey(tmp_path, caplog, capsys):
    (tmp_path / "m.obj").write_text("mtllib nowhere.mtl\n" + QUAD + "usemtl wood\nf 1 2 3 4\n")
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(tmp_path / "m.obj")
    assert any("nowhere.mtl" in r.message and "grey" in r.message for r in caplog.records)
    assert any("usemtl wood" in r.message for r in caplog.records)
    assert mat_row(scene, "m/wood")[L.RHO_D] == 0.5 and scene.triangle_count == 2
    out = tmp_path / "o"
    assert main(["render", "--scene", str(tmp_path / "m.obj"), "--spp", "1", "--res", "8x8", "--out", str(out),
                 "--quiet"]) == 0
    assert read_exr(out / "gold.exr").max() > 0  # the default sky lights the grey quad


def test_several_mtllibs_continuations_crlf_ngons_negative_indices_and_faces_before_usemtl(tmp_path):
    (tmp_path / "a.mtl").write_text("newmtl red\nKd 0.8 0 0\n")
    (tmp_path / "b.mtl").write_text("newmtl blue\nKd 0 0 \\\n 0.8\n")
    text = ("mtllib a.mtl b.mtl\n" + QUAD + "v 2 0.5 0\n"
            "f 1 2 5\n"  # before any usemtl: the default grey
            "usemtl red\nf -5 -4 -3 -2\n"  # negative indices: the quad
            "usemtl blue\nf 1 2 \\\n 5 3 4\n")  # a pentagon over a continuation: a fan of three
    (tmp_path / "m.obj").write_bytes(text.replace("\n", "\r\n").encode())
    scene = load_scene(tmp_path / "m.obj")
    assert scene.triangle_count == 1 + 2 + 3
    np.testing.assert_array_equal(mat_row(scene, "m/red")[L.RHO_D:L.RHO_D + 3], [0.8, 0, 0])
    np.testing.assert_array_equal(mat_row(scene, "m/blue")[L.RHO_D:L.RHO_D + 3], [0, 0, 0.8])
    assert "m/default" in scene.material_names
    red = scene.tri_material == scene.material_names.index("m/red")
    np.testing.assert_array_equal(np.unique(scene.tri_vertices[red].reshape(-1, 3), axis=0),
                                  [[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0]])


def test_map_kd_options_and_textures_through_trimesh(tmp_path, caplog):
    Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]]], np.uint8)).save(tmp_path / "t.png")
    (tmp_path / "m.mtl").write_text("newmtl tex\nmap_Kd -s 2 3 1 -o 0.5 0 0 -bm 1 t.png\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + QUAD + "vt 0 0\nvt 1 0\nvt 1 1\nusemtl tex\nf 1/1 2/2 3/3\n")
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(tmp_path / "m.obj")
    tex = mat_row(scene, "m/tex")
    assert tex[L.TEX_D] == 0 and scene.textures.count == 1
    np.testing.assert_allclose(scene.tri_uvs[0], [[0.5, 0], [2.5, 0], [2.5, 3]])
    assert any("-bm" in r.message for r in caplog.records)


def test_mixed_face_forms_in_one_material(tmp_path):
    """Corners without vn get the face normal, corners without vt uv (0, 0)."""
    (tmp_path / "m.obj").write_text(QUAD + "vt 0.5 0.5\nvn 0 0.6 0.8\nf 1/1/1 2/1/1 3/1/1\nf 1 3 4\n")
    scene = load_scene(tmp_path / "m.obj")
    assert scene.triangle_count == 2
    with_vn = np.all(np.isclose(scene.tri_normals, [0, 0.6, 0.8]), axis=(1, 2))
    without = np.all(np.isclose(scene.tri_normals, [0, 0, 1]), axis=(1, 2))
    assert with_vn.sum() + without.sum() == 2


@pytest.mark.parametrize("text,needle", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 9\n", "missing vertex"),
    ("v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "non-finite coordinates in vertex 2"),
    ("# nothing here\n", "no faces"),
    ("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n", "materials.a.Kd: not a number"),
])
def test_bad_files_are_one_line_and_exit_2(tmp_path, capsys, text, needle):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 0.5 x 0.5\n")
    (tmp_path / "bad.obj").write_text(text)
    with pytest.raises(SceneError, match=needle):
        load_scene(tmp_path / "bad.obj")
    out = tmp_path / "o"
    assert main(["render", "--scene", str(tmp_path / "bad.obj"), "--out", str(out), "--quiet"]) == 2
    err = one_line_error(capsys)
    assert "bad.obj" in err or "m.mtl" in err
    assert not out.exists()
