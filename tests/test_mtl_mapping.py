"""MTL -> lobes: Blender's reading of Blender-written files, the classic reading
of others, one common energy-conservation factor, warnings for dissolve and map options."""
import logging

import numpy as np
import pytest
from PIL import Image

from tracer import lobes as L
from tracer.errors import SceneError
from tracer.scene_file import load_scene
from tracer.textures import srgb_to_linear

BLENDER_HEADER = "# Blender 4.1.0 MTL File: 'scene.blend'\n# www.blender.org\n"


def _blender_material(name, *, ns, ks=0.5, ka=1.0, kd=(0.8, 0.5, 0.2), illum=2, extra=""):
    """One material exactly as Blender's OBJ exporter writes it."""
    return (f"\nnewmtl {name}\nNs {ns:.6f}\nKa {ka:.6f} {ka:.6f} {ka:.6f}\n"
            f"Kd {kd[0]:.6f} {kd[1]:.6f} {kd[2]:.6f}\nKs {ks:.6f} {ks:.6f} {ks:.6f}\n"
            f"Ke 0.000000 0.000000 0.000000\nNi 1.450000\nd 1.000000\nillum {illum}\n{extra}")


def _load(tmp_path, mtl_text, names, caplog=None, uv=True):
    faces = "".join(f"usemtl {n}\nf 1/1 2/2 3/3\n" if uv else f"usemtl {n}\nf 1 2 3\n" for n in names)
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n" + faces)
    (tmp_path / "m.mtl").write_text(mtl_text)
    if caplog is not None:
        with caplog.at_level(logging.WARNING, logger="tracer.scene"):
            return load_scene(tmp_path / "m.obj")
    return load_scene(tmp_path / "m.obj")


def _row(scene, name):
    return scene.materials[scene.material_names.index(f"m/{name}")]


def _rgb(row, column):
    return row[column:column + 3]


# ---------------------------------------------------------------------- Blender-written files
def test_blender_rough_metal_is_ggx_not_a_mirror(tmp_path):
    """illum 3, Ns 250, Ks 0.5 (Blender: metallic 1, roughness 0.5) is a rough GGX metal tinted by Kd."""
    scene = _load(tmp_path, BLENDER_HEADER + _blender_material("metal", ns=250, illum=3), ["metal"])
    m = _row(scene, "metal")
    assert m[L.SPECULAR_MODEL] == 0 and m[L.GLOSSY_MODEL] == L.GGX
    assert m[L.ALPHA_X] == m[L.ALPHA_Y] == pytest.approx((1 - np.sqrt(0.25)) ** 2)  # roughness 0.5
    np.testing.assert_allclose(_rgb(m, L.RHO_G), [0.8, 0.5, 0.2])  # a metal reflects its base colour
    np.testing.assert_allclose(_rgb(m, L.RHO_D), 0.0)


def test_blender_half_metal_from_ka(tmp_path):
    scene = _load(tmp_path, BLENDER_HEADER + _blender_material("half", ns=640, ka=0.5, illum=3), ["half"])
    m = _row(scene, "half")
    f0 = 0.08 * 0.5
    np.testing.assert_allclose(_rgb(m, L.RHO_G), 0.5 * np.array([0.8, 0.5, 0.2]) + 0.5 * f0)
    np.testing.assert_allclose(_rgb(m, L.RHO_D), np.array([0.8, 0.5, 0.2]) * 0.5 * (1 - f0))
    assert m[L.ALPHA_X] == pytest.approx((1 - np.sqrt(0.64)) ** 2)


def test_blender_rough_dielectric_keeps_its_highlight_small(tmp_path, caplog):
    """Ns 0 with Ks 0.5: Blender's fully rough dielectric with F0 = 0.04, not a Phong n = 0 lobe
    holding 38 % of the energy."""
    scene = _load(tmp_path, BLENDER_HEADER + _blender_material("matte", ns=0, kd=(0.8, 0.8, 0.8)), ["matte"],
                  caplog)
    m = _row(scene, "matte")
    assert m[L.GLOSSY_MODEL] == L.GGX and m[L.ALPHA_X] == pytest.approx(1.0)
    np.testing.assert_allclose(_rgb(m, L.RHO_G), 0.04)
    np.testing.assert_allclose(_rgb(m, L.RHO_D), 0.8 * 0.96)
    share = m[L.RHO_G] / (m[L.RHO_G] + m[L.RHO_D])
    assert share < 0.06
    assert not any("exceeds 1" in r.message for r in caplog.records)  # nothing to scale


def test_blender_smooth_and_pbr_overrides(tmp_path):
    text = (BLENDER_HEADER + _blender_material("smooth", ns=1000)
            + _blender_material("pbr", ns=250, illum=3, extra="Pr 0.2\nPm 0.0\n"))
    scene = _load(tmp_path, text, ["smooth", "pbr"])
    assert _row(scene, "smooth")[L.ALPHA_X] == pytest.approx(1e-3)  # roughness 0: the smallest GGX alpha
    pbr = _row(scene, "pbr")
    assert pbr[L.ALPHA_X] == pytest.approx(0.04)  # Pr wins over Ns
    np.testing.assert_allclose(_rgb(pbr, L.RHO_G), 0.04)  # Pm 0: a dielectric despite illum 3


def test_blender_metal_with_map_kd_bakes_the_glossy_tint_per_texel(tmp_path):
    Image.fromarray(np.array([[[255, 0, 0], [0, 0, 255]]], np.uint8)).save(tmp_path / "t.png")
    text = BLENDER_HEADER + _blender_material("tex", ns=250, ka=0.75, kd=(1, 1, 1), illum=3,
                                              extra="map_Kd t.png\n")
    scene = _load(tmp_path, text, ["tex"])
    m = _row(scene, "tex")
    assert m[L.TEX_D] >= 0 and m[L.TEX_G] >= 1
    np.testing.assert_allclose(_rgb(m, L.RHO_G), 1.0)
    tex = scene.textures
    k = int(m[L.TEX_G]) - 1
    glossy = tex.data[tex.offset[k]:tex.offset[k] + tex.width[k] * tex.height[k]]
    f0 = 0.04
    texels = srgb_to_linear(np.array([[1.0, 0, 0], [0, 0, 1.0]]))
    np.testing.assert_allclose(glossy, 0.75 * texels + 0.25 * f0)


# ---------------------------------------------------------------------- other files
CLASSIC = """# written by hand
newmtl rough_metal
Kd 0.1 0.1 0.1
Ks 0.5 0.5 0.5
Ns 250
illum 3
newmtl polished
Kd 0.1 0.1 0.1
Ks 0.9 0.9 0.9
Ns 1000
illum 3
newmtl chrome
Ks 0.9 0.8 0.7
illum 3
newmtl red_plastic
Kd 0.9 0.1 0.1
Ks 0.5 0.5 0.5
Ns 50
illum 2
"""


def test_classic_illum_3_is_a_mirror_only_when_ns_is_high(tmp_path):
    scene = _load(tmp_path, CLASSIC, ["rough_metal", "polished", "chrome"])
    rough = _row(scene, "rough_metal")
    assert rough[L.SPECULAR_MODEL] == 0 and rough[L.GLOSSY_MODEL] == L.GGX
    assert rough[L.ALPHA_X] == pytest.approx(0.25)
    np.testing.assert_allclose(_rgb(rough, L.RHO_G), 0.5)
    np.testing.assert_allclose(_rgb(rough, L.RHO_D), 0.1)
    for name in ("polished", "chrome"):  # Ns 1000 or no Ns: the ideal mirror of the classic reading
        m = _row(scene, name)
        assert m[L.SPECULAR_MODEL] == L.MIRROR and m[L.GLOSSY_MODEL] == 0, name


def test_energy_clamp_is_one_factor_so_a_grey_highlight_stays_grey(tmp_path, caplog):
    scene = _load(tmp_path, CLASSIC, ["red_plastic"], caplog)
    m = _row(scene, "red_plastic")
    rho_d, rho_g = _rgb(m, L.RHO_D), _rgb(m, L.RHO_G)
    assert rho_g[0] == rho_g[1] == rho_g[2]  # per-channel scaling would tint it cyan
    np.testing.assert_allclose(rho_g, 0.5 / 1.4)
    np.testing.assert_allclose(rho_d, np.array([0.9, 0.1, 0.1]) / 1.4)
    assert (rho_d + rho_g).max() == pytest.approx(1.0)
    assert any("red_plastic" in r.message and "one factor" in r.message for r in caplog.records)


# ---------------------------------------------------------------------- warnings and options
def test_dissolve_and_transparency_are_warned_about(tmp_path, caplog):
    text = ("newmtl half\nKd 0.5 0.5 0.5\nd 0.5\nnewmtl tr\nKd 0.5 0.5 0.5\nTr 0.25\n"
            "newmtl opaque\nKd 0.5 0.5 0.5\nd 1\nnewmtl glass\nNi 1.5\nd 0.2\nillum 4\n")
    _load(tmp_path, text, ["half", "tr", "opaque", "glass"], caplog)
    messages = [r.message for r in caplog.records]
    assert any("m.mtl" in s and "materials.half" in s and "d 0.5" in s and "opaque" in s for s in messages)
    assert any("materials.tr" in s and "Tr 0.25" in s for s in messages)
    assert not any("materials.opaque" in s for s in messages)
    assert not any("materials.glass" in s and "transparent" in s for s in messages)  # glass is transparent


def test_map_kd_scale_and_offset_apply_to_the_uvs(tmp_path, caplog):
    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(tmp_path / "t.png")
    text = ("newmtl tiled\nmap_Kd -s 2 3 1 -o 0.25 0.5 0 t.png\n"
            "newmtl odd\nmap_Kd -bm 0.5 -clamp on t.png\nnewmtl plain\nmap_Kd t.png\n")
    scene = _load(tmp_path, text, ["tiled", "odd", "plain"], caplog)
    uv = np.array([[0, 0], [1, 0], [0, 1]], float)
    names = [scene.material_names[k] for k in scene.tri_material]
    np.testing.assert_allclose(scene.tri_uvs[names.index("m/tiled")], uv * [2, 3] + [0.25, 0.5])
    np.testing.assert_allclose(scene.tri_uvs[names.index("m/plain")], uv)
    np.testing.assert_allclose(scene.tri_uvs[names.index("m/odd")], uv)
    messages = [r.message for r in caplog.records]
    assert any("materials.odd.map_Kd" in s and "-bm 0.5" in s and "-clamp on" in s for s in messages)
    assert not any("materials.tiled" in s or "materials.plain" in s for s in messages)


@pytest.mark.parametrize("statement, field", [("d 1.5", "d"), ("Tr -0.1", "Tr"), ("Ns nan", "Ns"),
                                              ("Pr 2", "Pr")])
def test_bad_values_name_the_file_and_field(tmp_path, statement, field):
    with pytest.raises(SceneError, match=rf"m.mtl: materials.a.{field}: invalid value"):
        _load(tmp_path, f"newmtl a\nKd 0.5 0.5 0.5\n{statement}\n", ["a"])
