"""The ground plane `pic view` puts under a bare model (app/viewer/ground.py): where
it lies, and that the model casts a shadow on it under the default sky."""
import numpy as np
import pytest

from app.viewer.ground import ALBEDO, MATERIAL_NAME, SIZE, has_ground, with_ground
from tracer.camera import camera_basis
from tracer.scene import View
from tracer.scene_file import load_scene

CUBE_OBJ = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
            "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 4 8 7 3\nf 1 5 8 4\nf 2 3 7 6\n")


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    path = tmp_path_factory.mktemp("ground") / "cube.obj"
    path.write_text(CUBE_OBJ)
    return load_scene(path)


def test_the_ground_is_a_large_grey_square_just_below_the_model(cube):
    g = with_ground(cube)
    assert len(g.tri_vertices) == len(cube.tri_vertices) + 2 and len(cube.material_names) == 1  # a copy
    quad = g.tri_vertices[-2:].reshape(-1, 3)
    assert np.all(quad[:, 1] < 0.0) and np.all(quad[:, 1] > -1e-3)  # under the lowest point (y = 0), close
    span = quad.max(axis=0) - quad.min(axis=0)
    assert span[0] == pytest.approx(SIZE) and span[2] == pytest.approx(SIZE)
    np.testing.assert_allclose(quad.mean(axis=0)[[0, 2]], [0.5, 0.5])  # centred under the model
    np.testing.assert_allclose(g.tri_geo_normal[-2:], [[0, 1, 0], [0, 1, 0]])  # facing up
    row = g.materials[g.tri_material[-1]]
    assert g.material_names[g.tri_material[-1]] == MATERIAL_NAME
    np.testing.assert_allclose(row[:3], ALBEDO) and not np.any(row[3:9])
    assert has_ground(g) and not has_ground(cube)
    assert list(g.views) == list(cube.views) and g.env is cube.env and g.notices == cube.notices


def test_the_model_casts_a_shadow_on_the_ground(cube):
    from tracer.render import render

    g = with_ground(cube)
    view = View("top", np.array([0.5, 6.0, 0.5001]), np.array([0.5, 0.0, 0.5]), np.array([0.0, 0.0, -1.0]), 50.0,
                48, 48)
    result = render(g, view, spp=64, components=("D",), seed=3)
    mean, var = result.image("D").mean(axis=2), result.mean_variance("D").mean(axis=2)
    gb = result.gbuffer
    cam = camera_basis(view)
    h, w = gb.depth.shape
    jj, ii = np.mgrid[0:h, 0:w]
    sx, sy = 2.0 * (ii + 0.5) / w - 1.0, 1.0 - 2.0 * (jj + 0.5) / h
    rays = cam.forward + sx[..., None] * cam.right + sy[..., None] * cam.up
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    hit = cam.eye + np.where(np.isfinite(gb.depth), gb.depth, 0.0)[..., None] * rays
    on_ground = gb.material_id == g.tri_material[-1]
    gap = np.maximum(np.abs(hit[..., 0] - 0.5), np.abs(hit[..., 2] - 0.5)) - 0.5  # distance outside the cube
    near, far = on_ground & (gap > 0.02) & (gap < 0.15), on_ground & (gap > 1.2)
    assert near.sum() > 30 and far.sum() > 30
    diff = mean[far].mean() - mean[near].mean()
    se = np.sqrt(var[far].sum() / far.sum() ** 2 + var[near].sum() / near.sum() ** 2)
    assert diff > 6 * se and diff > 0.15 * mean[far].mean(), (diff, se, mean[far].mean())
