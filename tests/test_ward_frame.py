"""The tangent of anisotropic lobes: dp/du of the triangle, else a world axis.

The brushing direction of an anisotropic Ward lobe must keep its angle to a cylinder's axis
all the way round, in the G-buffer and in the shading kernel alike.
"""
import numpy as np
import pytest

from tracer import lobes as L
from tracer.frame import make_frame
from tracer.render import render, render_gbuffer
from tracer.scene_file import load_scene, rotation_matrix
from tracer.surface import shading_frame, triangle_tangent

BRUSHED = '{ model = "ward", rho = 0.8, alpha_x = 0.03, alpha_y = 0.4 }'


def _cylinder_scene(tmp_path, rotation=np.eye(3), name="c.toml"):
    """A brushed-metal cylinder along z (times ``rotation``), a lamp beside the camera, a camera."""
    r = np.asarray(rotation, float)

    def vec(p):
        return "[" + ", ".join(f"{x:.17g}" for x in r @ np.asarray(p, float)) + "]"

    lamp = [(-0.6, 1.5, -0.5), (-0.6, 1.5, 0.5), (-0.6, 2.5, 0.5), (-0.6, 2.5, -0.5)]  # normal -x... faces -x
    text = f"""
[materials.brushed]
glossy = {BRUSHED}
[materials.lamp]
emission = 20
two_sided = true
[[cylinders]]
base = {vec((0, 0, -1))}
top = {vec((0, 0, 1))}
radius = 0.5
segments = 48
caps = false
material = "brushed"
[[quads]]
corners = [{", ".join(vec(p) for p in lamp)}]
material = "lamp"
[views.v]
eye = {vec((-3, 0.4, 0.3))}
look_at = {vec((0, 0, 0))}
up = {vec((0, 0, 1))}
fov = 35
resolution = [24, 24]
"""
    path = tmp_path / name
    path.write_text(text)
    return load_scene(path)


def _side_pixels(gb):
    hit = gb.material_id == 0
    assert hit.sum() > 100
    return hit


def test_gbuffer_tangent_keeps_its_angle_to_the_axis_around_a_cylinder(tmp_path):
    scene = _cylinder_scene(tmp_path)
    gb = render_gbuffer(scene, "v")
    hit = _side_pixels(gb)
    t = gb.tangent[hit]
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t, gb.normal[hit]), 0.0, atol=1e-12)
    # The cylinder's u runs round it: dp/du is perpendicular to the axis (z) everywhere.
    np.testing.assert_allclose(t[:, 2], 0.0, atol=1e-9)


@pytest.mark.parametrize("uvs", [True, False], ids=["dp/du", "world-axis"])
def test_kernel_frame_keeps_its_angle_to_the_axis(tmp_path, uvs):
    """shading_frame (what shade() calls) on every side triangle, at its centroid's normal."""
    scene = _cylinder_scene(tmp_path)
    if not uvs:
        scene.tri_uvs[:] = 0.0  # no texture coordinates: the stated world-axis fallback
    m = scene.material_names.index("brushed")
    tris = np.nonzero(scene.tri_material == m)[0]
    cos_axis, cos_axis_old = [], []
    for prim in tris:
        n = scene.tri_normals[prim].mean(axis=0)
        n = tuple(n / np.linalg.norm(n))
        t, b = shading_frame(scene.materials, m, n, scene.tri_vertices, scene.tri_uvs, scene.tri_geo_normal, prim)
        assert abs(np.dot(t, n)) < 1e-12 and abs(np.dot(b, n)) < 1e-12 and abs(np.dot(t, b)) < 1e-12
        np.testing.assert_allclose(np.cross(t, b), n, atol=1e-12)  # right-handed, like make_frame
        cos_axis.append(abs(t[2]))
        cos_axis_old.append(abs(make_frame(n)[0][2]))
    # dp/du runs round the cylinder (angle 90 degrees to the axis); without uvs the world axis
    # least aligned with the normal is z itself, so the tangent is the axis (angle 0).
    expected = 0.0 if uvs else 1.0
    np.testing.assert_allclose(cos_axis, expected, atol=1e-9)
    assert np.ptp(cos_axis_old) > 0.5  # the normal-only frame turns round the cylinder


def test_triangle_tangent_is_dp_du():
    v = np.array([[[0.0, 0, 0], [2, 0, 0], [0, 3, 0]]])
    uv = np.array([[[0.0, 0], [0, 1], [1, 0]]])  # u grows along y, v along x
    g = np.array([[0.0, 0, 1]])
    np.testing.assert_allclose(triangle_tangent(v, uv, g, 0), (0, 3, 0))
    uv[:] = 0.5  # degenerate uvs: the world axis least aligned with the normal, x before y
    assert triangle_tangent(v, uv, g, 0) == (1.0, 0.0, 0.0)
    g[0] = (0.8, 0.0, 0.6)
    assert triangle_tangent(v, uv, g, 0) == (0.0, 1.0, 0.0)


def test_rotating_the_whole_scene_rotates_the_image_of_a_brushed_cylinder(tmp_path):
    """The frame is a property of the surface, not of its orientation in the world.

    The same scene turned by 90 degrees about x (the cylinder then runs along y) renders the
    same image; with a tangent from the normal alone the two highlights differ.  The mean over
    independent seeds of each pixel's difference is compared with its measured standard error.
    """
    turned = rotation_matrix(np.array([-90.0, 0.0, 0.0]))
    assert np.allclose(turned @ [0, 0, 1], [0, 1, 0])
    scenes = [_cylinder_scene(tmp_path, np.eye(3), "a.toml"), _cylinder_scene(tmp_path, turned, "b.toml")]
    assert all(s.materials[s.material_names.index("brushed"), L.GLOSSY_MODEL] == L.WARD for s in scenes)
    seeds = range(6)
    means = np.array([[render(s, "v", spp=8, seed=seed, components=("D",)).image("D").mean(axis=2)
                       for seed in seeds] for s in scenes])  # (2, seeds, H, W)
    per_seed = means[0] - means[1]
    hit = render_gbuffer(scenes[0], "v").material_id == 0
    diff = per_seed[:, hit].mean(axis=1)  # per seed: mean difference over the cylinder
    level = means[0][:, hit].mean()
    assert level > 0.01  # the highlight is lit
    se = diff.std(ddof=1) / np.sqrt(len(seeds))
    assert abs(diff.mean()) <= 4.0 * se + 1e-6 * level, (diff.mean(), se, level)
    # Pixel by pixel too: no pixel's mean difference beyond 5 standard errors.
    pix_mean = per_seed[:, hit].mean(axis=0)
    pix_se = per_seed[:, hit].std(axis=0, ddof=1) / np.sqrt(len(seeds))
    assert np.all(np.abs(pix_mean) <= 5.0 * pix_se + 1e-6 * level)
