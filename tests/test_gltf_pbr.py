"""glTF metallic-roughness and emission textures applied per texel.

The files are written by hand (tests/gltf_writer.py): JSON, a binary buffer and PNG data URIs.
"""
import logging

import numpy as np
import pytest

from gltf_writer import grid, write_gltf
from tracer import lobes as L
from tracer.render import render, render_gbuffer
from tracer.scene_file import load_scene
from tracer.textures import srgb_to_linear

F0 = 0.04


def _texture(scene, column_value):
    """(h, w, 3) texels of the texture a material column names (TEX_D from 0, TEX_G/TEX_E from 1)."""
    k = int(column_value)
    tex = scene.textures
    h, w = int(tex.height[k]), int(tex.width[k])
    return tex.data[tex.offset[k]:tex.offset[k] + h * w].reshape(h, w, 3)


def _quad_file(tmp_path, material, images, name="m.gltf"):
    return write_gltf(tmp_path / name, material, images, *grid(0, 1, 0, 1, 0, 1, 1))


# ---------------------------------------------------------------------- metallic-roughness
@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_rough_dielectric_texture_keeps_the_base_colour(tmp_path, suffix):
    """No factors (glTF's defaults metallic = roughness = 1) and a texture saying non-metal, rough:
    the common layout of textured assets must not load as a black metal."""
    base = np.array([[[200, 100, 50], [10, 250, 90]]], np.uint8)
    mr = np.zeros((1, 2, 3), np.uint8)
    mr[..., 1] = 255  # G: roughness 1; B: metallic 0
    path = _quad_file(tmp_path, {"name": "wood", "pbrMetallicRoughness": {
        "baseColorTexture": {"index": 0}, "metallicRoughnessTexture": {"index": 1}}}, [base, mr], f"m{suffix}")
    scene = load_scene(path)
    m = scene.materials[0]
    assert scene.material_names == ["m/wood"]
    assert m[L.TEX_D] >= 0 and m[L.TEX_G] >= 1
    np.testing.assert_allclose(_texture(scene, m[L.TEX_D]) * m[L.RHO_D:L.RHO_D + 3],
                               srgb_to_linear(base / 255.0) * (1 - F0), rtol=1e-12)
    np.testing.assert_allclose(_texture(scene, m[L.TEX_G] - 1) * m[L.RHO_G:L.RHO_G + 3], F0, rtol=1e-12)
    assert m[L.GLOSSY_MODEL] == L.GGX and m[L.ALPHA_X] == pytest.approx(1.0)
    # The G-buffer shows the texture as diffuse reflectance and F0 as low-gloss reflectance.
    scene.views["top"] = _top_view()
    gb = render_gbuffer(scene, "top")
    hit = gb.material_id == 0
    assert hit.sum() > 10 and gb.rho_d[hit].max() > 0.5
    np.testing.assert_allclose(gb.rho_lg[hit], F0, rtol=1e-12)


def _top_view():
    from tracer.scene import View

    return View("top", np.array([0.5, 0.5, 2.0]), np.array([0.5, 0.5, 0.0]), np.array([0.0, 1.0, 0.0]), 20.0,
                8, 8)


def test_metallic_texture_is_applied_per_texel_and_roughness_reduced_with_a_warning(tmp_path, caplog):
    base = np.full((4, 4, 3), 255, np.uint8)
    base[0, 0] = [255, 0, 0]
    mr = np.zeros((4, 4, 3), np.uint8)
    mr[:, :2, 2] = 255  # left half metal, right half dielectric
    mr[..., 1] = np.array([64, 64, 128, 255])[None, :]  # roughness varies
    path = _quad_file(tmp_path, {"name": "mixed", "pbrMetallicRoughness": {
        "baseColorTexture": {"index": 0}, "metallicRoughnessTexture": {"index": 1},
        "metallicFactor": 0.5, "roughnessFactor": 0.8}}, [base, mr])
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(path)
    m = scene.materials[0]
    diffuse = _texture(scene, m[L.TEX_D]) * m[L.RHO_D:L.RHO_D + 3]
    glossy = _texture(scene, m[L.TEX_G] - 1) * m[L.RHO_G:L.RHO_G + 3]
    np.testing.assert_allclose(diffuse[:, 3], 1 - F0, rtol=1e-12)  # dielectric, white
    np.testing.assert_allclose(glossy[:, 3], F0, rtol=1e-12)
    np.testing.assert_allclose(diffuse[3, 0], 0.5 * (1 - F0), rtol=1e-12)  # half metal (factor 0.5), white
    np.testing.assert_allclose(glossy[3, 0], 0.5 * 1.0 + 0.5 * F0, rtol=1e-12)
    red = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(diffuse[0, 0], 0.5 * red * (1 - F0), atol=1e-15)  # the metal takes its tint
    np.testing.assert_allclose(glossy[0, 0], 0.5 * red + 0.5 * F0, atol=1e-15)
    assert np.all(diffuse + glossy <= 1.0 + 1e-12)
    roughness = 0.8 * np.array([64, 64, 128, 255]) / 255.0
    assert m[L.ALPHA_X] == pytest.approx(np.median(np.tile(roughness, 4)) ** 2)
    assert any("m.gltf" in r.message and "mixed" in r.message and "roughness varies" in r.message
               for r in caplog.records)


def test_textures_of_different_sizes_are_baked_on_the_finer_grid(tmp_path):
    base = np.full((2, 2, 3), [255, 128, 0], np.uint8)
    mr = np.zeros((3, 5, 3), np.uint8)
    mr[:, :, 2] = np.array([0, 255, 0, 255, 0])[None, :]
    path = _quad_file(tmp_path, {"pbrMetallicRoughness": {
        "baseColorTexture": {"index": 0}, "metallicRoughnessTexture": {"index": 1}}}, [base, mr])
    scene = load_scene(path)
    m = scene.materials[0]
    diffuse = _texture(scene, m[L.TEX_D]) * m[L.RHO_D:L.RHO_D + 3]
    glossy = _texture(scene, m[L.TEX_G] - 1) * m[L.RHO_G:L.RHO_G + 3]
    assert diffuse.shape == glossy.shape == (3, 5, 3)
    colour = srgb_to_linear(np.array([255, 128, 0]) / 255.0)
    metal = (mr[..., 2] / 255.0)[..., None]
    np.testing.assert_allclose(diffuse, colour * (1 - metal) * (1 - F0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(glossy, metal * colour + (1 - metal) * F0, rtol=1e-12)


def test_constant_roughness_texture_gives_no_warning(tmp_path, caplog):
    mr = np.zeros((2, 2, 3), np.uint8)
    mr[..., 1] = 128
    path = _quad_file(tmp_path, {"pbrMetallicRoughness": {"metallicRoughnessTexture": {"index": 0}}}, [mr])
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        scene = load_scene(path)
    assert scene.materials[0, L.ALPHA_X] == pytest.approx((128 / 255) ** 2)
    assert not any("roughness varies" in r.message for r in caplog.records)


# ---------------------------------------------------------------------- emission
def _emissive_material(texture=True, strength=None, factor=(1.0, 1.0, 1.0)):
    material = {"name": "lamp", "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 1], "metallicFactor": 0.0},
                "emissiveFactor": list(factor)}
    if texture:
        material["emissiveTexture"] = {"index": 0}
    if strength is not None:
        material["extensions"] = {"KHR_materials_emissive_strength": {"emissiveStrength": strength}}
    return material


def _half_black(width=8):
    image = np.zeros((2, width, 3), np.uint8)
    image[:, width // 2:] = 255  # left half black (u < 0.5), right half white
    return image


def test_emission_texture_is_kept_per_texel_with_emissive_strength(tmp_path):
    path = _quad_file(tmp_path, _emissive_material(strength=6.0, factor=(1.0, 0.5, 0.25)), [_half_black()])
    scene = load_scene(path)
    m = scene.materials[0]
    np.testing.assert_allclose(m[L.EMIT:L.EMIT + 3], [6.0, 3.0, 1.5])  # factor x strength
    assert m[L.TEX_E] >= 1
    np.testing.assert_array_equal(_texture(scene, m[L.TEX_E] - 1), srgb_to_linear(_half_black() / 255.0))


def test_emissive_strength_without_texture(tmp_path):
    scene = load_scene(_quad_file(tmp_path, _emissive_material(texture=False, strength=250.0), []))
    np.testing.assert_allclose(scene.materials[0, L.EMIT:L.EMIT + 3], 250.0)
    assert scene.materials[0, L.TEX_E] == 0


def test_black_emission_texture_makes_no_emitters(tmp_path):
    path = _quad_file(tmp_path, _emissive_material(), [np.zeros((2, 2, 3), np.uint8)])
    scene = load_scene(path)
    assert scene.emitter_tri.size == 0 and scene.emitter_power == 0.0


def test_emitter_power_uses_the_texture_over_each_triangle(tmp_path):
    """Two quads reading the black and the white half of one texture: only the white one emits."""
    black = grid(0, 1, 0, 1, 0, 1, 1, u0=0.1, u1=0.4)  # fully black under bilinear filtering
    white = grid(2, 3, 0, 1, 0, 1, 1, u0=0.6, u1=0.9)
    positions = np.concatenate([black[0], white[0]])
    uvs = np.concatenate([black[1], white[1]])
    indices = np.concatenate([black[2], white[2] + len(black[0])])
    path = write_gltf(tmp_path / "two.gltf", _emissive_material(strength=2.0), [_half_black()], positions, uvs,
                      indices)
    scene = load_scene(path)
    white_tris = np.nonzero(scene.tri_vertices[:, :, 0].min(axis=1) >= 2)[0]
    np.testing.assert_array_equal(np.sort(scene.emitter_tri), white_tris)
    assert scene.emitter_power == pytest.approx(2.0 * 1.0)  # luminance 2 over area 1, one-sided


def test_camera_sees_the_emission_texture_per_texel(tmp_path):
    path = _quad_file(tmp_path, _emissive_material(strength=4.0), [_half_black()])
    scene = load_scene(path)
    scene.views["top"] = _top_view()
    image = render(scene, "top", spp=2, components=("D",)).image("D")
    # Pixel columns 1 and 6 of 8 look at the middle of the left (black) and right (white) halves.
    np.testing.assert_allclose(image[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(image[:, 6], 4.0, rtol=1e-12)


LIT_RECEIVERS = """
[materials.left]
rho_d = 0.8
[materials.right]
rho_d = 0.8
[[quads]]
corners = [[-1.5, -0.25, 1], [-1.5, 0.25, 1], [-1.0, 0.25, 1], [-1.0, -0.25, 1]]
material = "left"
[[quads]]
corners = [[1.0, -0.25, 1], [1.0, 0.25, 1], [1.5, 0.25, 1], [1.5, -0.25, 1]]
material = "right"
[[meshes]]
path = "lamp.gltf"
[views.v]
eye = [0, 0, -1.5]
look_at = [0, 0, 1]
fov = 70
resolution = [32, 32]
"""


def _receiver_scene(tmp_path, image, name):
    folder = tmp_path / name
    folder.mkdir()
    # 8 x 2 quads (32 triangles) so that whole triangles fall in the black half and are no emitters.
    write_gltf(folder / "lamp.gltf", _emissive_material(strength=3.0), [image], *grid(-0.5, 0.5, -0.5, 0.5, 0, 8, 2))
    (folder / "s.toml").write_text(LIT_RECEIVERS)
    return load_scene(folder / "s.toml")


def test_half_black_emission_gives_half_the_power_and_lights_its_own_side(tmp_path):
    """Direct light (NEE + MIS) on two receivers placed mirror-symmetrically about the emitter.

    The half-black texture is its own complement under the mirror (texel value v(u) + v(1 - u) = 1,
    bilinear filtering included), so the two receivers together get exactly half of what they get
    from the all-white texture, whatever the geometry; and the receiver on the white side gets
    more than the other.  Tolerances are 4 standard errors measured over independent seeds.
    """
    half = _receiver_scene(tmp_path, _half_black(), "half")
    white = _receiver_scene(tmp_path, np.full((2, 8, 3), 255, np.uint8), "white")
    assert 0 < half.emitter_tri.size < white.emitter_tri.size == 32  # black triangles are no emitters
    assert half.emitter_power == pytest.approx(0.5 * white.emitter_power, rel=1e-12)

    def receivers(scene, seeds):
        gb = render_gbuffer(scene, "v")
        masks = [gb.material_id == scene.material_names.index(side) for side in ("left", "right")]
        assert all(mask.sum() >= 16 for mask in masks)
        out = []
        for seed in seeds:
            image = render(scene, "v", spp=16, seed=seed, components=("D",)).image("D").mean(axis=2)
            out.append([image[mask].mean() for mask in masks])
        return np.array(out)  # (seeds, 2)

    h = receivers(half, range(8))
    w = receivers(white, range(100, 108))
    n = len(h)
    total_h, total_w = h.sum(axis=1), w.sum(axis=1)
    se = np.hypot(total_h.std(ddof=1), 0.5 * total_w.std(ddof=1)) / np.sqrt(n)
    assert abs(total_h.mean() - 0.5 * total_w.mean()) <= 4.0 * se, (total_h.mean(), total_w.mean(), se)
    assert total_w.mean() > 25 * se  # the test resolves a few per cent
    # Per texel: the receiver beside the white half (+x, where u > 0.5) is the brighter one.
    contrast = h[:, 1] - h[:, 0]
    assert contrast.mean() > 4.0 * contrast.std(ddof=1) / np.sqrt(n) + 0.2 * h.mean()
    # The all-white emitter lights both alike.
    balance = w[:, 1] - w[:, 0]
    assert abs(balance.mean()) <= 4.0 * balance.std(ddof=1) / np.sqrt(n)


# ---------------------------------------------------------------------- what cannot be applied
def test_unsupported_texture_options_and_extensions_are_warned_about(tmp_path, caplog):
    material = {"name": "odd", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 1}},
                "extensions": {"KHR_materials_clearcoat": {"clearcoatFactor": 1.0}}}
    with caplog.at_level(logging.WARNING, logger="tracer.scene"):
        load_scene(_quad_file(tmp_path, material, [np.full((1, 1, 3), 128, np.uint8)]))
    messages = [r.message for r in caplog.records]
    assert any("materials[0] (odd).baseColorTexture: texCoord 1" in s for s in messages)
    assert any("(odd): extension KHR_materials_clearcoat not supported" in s for s in messages)


def test_bad_emissive_strength_names_the_file_and_field(tmp_path):
    from tracer.errors import SceneError

    with pytest.raises(SceneError, match=r"m.gltf: materials\[0\].extensions.KHR_materials_emissive_strength"):
        load_scene(_quad_file(tmp_path, _emissive_material(texture=False, strength=-1.0), []))
