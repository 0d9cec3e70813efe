"""A ground plane under a bare model, as model viewers give one: a large grey Lambertian
square just below the model's lowest point, so that the model stands on something and casts
a (soft, under the default sky) shadow instead of floating.

The square is centred under the model's bounding box, :data:`SIZE` times the larger side of
the box's footprint across, and lies :data:`GAP` of the model's extent below the lowest
corner (a coplanar base would otherwise be hit twice). Its material is
:data:`MATERIAL_NAME`, diffuse reflectance :data:`ALBEDO`, and it faces +y (the world up of
every shipped scene and of :mod:`tracer.framing`). Used by ``pic view --ground``.
"""
from __future__ import annotations

import numpy as np

from tracer.meshes import MaterialSpec
from tracer.scene import Scene

MATERIAL_NAME = "pic ground plane"
ALBEDO = 0.5
SIZE = 60.0  # times the larger side of the model's footprint: its far edge stays out of a framed view
GAP = 1e-4  # of the model's extent, below its lowest point


def ground_quad(lo, hi) -> np.ndarray:
    """(2, 3, 3) triangles of the ground square under the box (lo, hi), winding facing +y."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    extent = float(np.max(hi - lo)) or 1.0
    half = 0.5 * SIZE * max(float(hi[0] - lo[0]), float(hi[2] - lo[2]), 1e-3 * extent)
    cx, cz = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[2] + hi[2])
    y = float(lo[1]) - GAP * extent
    a, b = np.array([cx - half, y, cz - half]), np.array([cx + half, y, cz - half])
    c, d = np.array([cx + half, y, cz + half]), np.array([cx - half, y, cz + half])
    return np.array([[a, d, c], [a, c, b]])  # (d - a) x (c - a) points along +y


def with_ground(scene: Scene) -> Scene:
    """A new scene: ``scene`` standing on the ground square (views, lights and notices kept;
    the BVH is built anew when first used)."""
    from tracer.framing import scene_bounds

    lo, hi = scene_bounds(scene)
    quad = ground_quad(lo, hi)
    row = MaterialSpec(MATERIAL_NAME, rho_d=np.full(3, ALBEDO)).row(-1)
    ground = Scene(
        name=scene.name,
        tri_vertices=np.concatenate([scene.tri_vertices, quad]),
        tri_normals=np.concatenate([scene.tri_normals, np.tile([0.0, 1.0, 0.0], (2, 3, 1))]),
        tri_uvs=np.concatenate([scene.tri_uvs, np.zeros((2, 3, 2))]),
        tri_material=np.concatenate([scene.tri_material, np.full(2, scene.materials.shape[0], np.int32)]),
        materials=np.vstack([scene.materials, row]),
        material_names=[*scene.material_names, MATERIAL_NAME],
        views=dict(scene.views), environment=np.array(scene.environment, np.float64), env=scene.env,
        textures=scene.textures, metric_params=scene.metric_params, path=scene.path)
    ground.notices = dict(scene.notices)
    return ground.finalize()


def has_ground(scene: Scene) -> bool:
    return MATERIAL_NAME in scene.material_names
