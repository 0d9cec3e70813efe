"""Automatic framing: the view ``auto`` that a scene without views gets.

The camera looks at the centre of the scene's axis-aligned bounding box from the model's
front (:func:`front_direction`), turned :data:`AZIMUTH_DEG` about the world up (+y) to the
front's right-hand side (a three-quarter view: from +z it turns towards +x), and
:data:`ELEVATION_DEG` above the horizontal; up is +y and the vertical field of view
:data:`FOV_DEG`.  The eye is placed at the smallest distance at which all eight corners of
the box project inside the frame with a margin of :data:`MARGIN` of the half-width (and
half-height) on every side; the box is convex and lies in front of the eye, so the whole box,
and so every triangle, is then inside the frame whatever its size or offset.

The front: a glTF asset faces +z (the glTF specification's convention), and so does an
OBJ that Blender exports with its default axes. An OBJ follows no convention, so a clearly
elongated model (its longer horizontal side at least :data:`ELONGATED` times the shorter:
an animal, a vehicle) faces along its longer side, towards the end over which the highest
tenth of its surface lies (a quadruped's head and horns stand above its back and rump),
when that end is clear (:data:`CLEAR_OFFSET` of the length); anything else faces +z.
"""
from __future__ import annotations

import math

import numpy as np

from .scene import View

AUTO_VIEW = "auto"
AZIMUTH_DEG = 30.0  # from the front towards its right-hand side (from +z towards +x), about +y
ELEVATION_DEG = 25.0  # above the horizontal plane
FOV_DEG = 40.0  # vertical
MARGIN = 0.05  # of the half-extent of the frame, on every side
UP = np.array([0.0, 1.0, 0.0])
PLUS_Z = np.array([0.0, 0.0, 1.0])
ELONGATED = 1.25  # longer / shorter horizontal side of a model that faces along its length
TOP_FRACTION = 0.1  # the highest tenth of the height: where a model's head is
CLEAR_OFFSET = 0.05  # of the length: the top's offset from the middle that picks an end
GLTF_SUFFIXES = (".gltf", ".glb")


def scene_bounds(scene) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the bounding box of the scene's finite triangle corners
    ((-1, -1, -1), (1, 1, 1) when there are none)."""
    v = np.asarray(scene.tri_vertices, np.float64).reshape(-1, 3)
    v = v[np.all(np.isfinite(v), axis=1)]
    if v.size == 0:
        return -np.ones(3), np.ones(3)
    return v.min(axis=0), v.max(axis=0)


def front_direction(scene) -> tuple[np.ndarray, str]:
    """(unit horizontal direction the model faces, why) - see the module docstring."""
    path = getattr(scene, "path", None)
    if path is not None and str(path).lower().endswith(GLTF_SUFFIXES):
        return PLUS_Z.copy(), "+z (glTF's front)"
    v = np.asarray(scene.tri_vertices, np.float64)
    v = v[np.all(np.isfinite(v.reshape(len(v), -1)), axis=1)] if v.ndim == 3 and len(v) else v
    if v.ndim != 3 or len(v) == 0:
        return PLUS_Z.copy(), "+z"
    lo, hi = v.reshape(-1, 3).min(axis=0), v.reshape(-1, 3).max(axis=0)
    extent = hi - lo
    long_axis, short_axis = (0, 2) if extent[0] >= extent[2] else (2, 0)
    if not extent[long_axis] > ELONGATED * extent[short_axis]:
        return PLUS_Z.copy(), "+z (a compact model: glTF's and Blender's front)"
    centres = v.mean(axis=1)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    top = (centres[:, 1] >= hi[1] - TOP_FRACTION * extent[1]) & (area > 0)
    if not np.any(top):
        return PLUS_Z.copy(), "+z"
    lean = float(np.average(centres[top, long_axis], weights=area[top])) - 0.5 * (lo + hi)[long_axis]
    if abs(lean) < CLEAR_OFFSET * extent[long_axis]:
        return PLUS_Z.copy(), "+z (no end of the model stands out)"
    front = np.zeros(3)
    front[long_axis] = math.copysign(1.0, lean)
    name = f"{'+' if lean > 0 else '-'}{'xyz'[long_axis]}"
    return front, f"{name} (the end of its length under its highest part)"


def view_direction(front=PLUS_Z) -> np.ndarray:
    """Unit direction from the eye towards the box centre, for a model facing ``front``."""
    f = np.asarray(front, np.float64)
    f = f - float(f @ UP) * UP
    f = f / np.linalg.norm(f) if np.linalg.norm(f) > 0 else PLUS_Z
    side = np.cross(UP, f)  # the front's right-hand side seen from the eye: +x for +z
    az, el = math.radians(AZIMUTH_DEG), math.radians(ELEVATION_DEG)
    towards_eye = math.cos(el) * (math.cos(az) * f + math.sin(az) * side) + math.sin(el) * UP
    return -towards_eye


def frame_box(lo, hi, width: int, height: int, *, fov_deg: float = FOV_DEG, margin: float = MARGIN,
              name: str = AUTO_VIEW, front=PLUS_Z) -> View:
    """The view of :func:`auto_view` for the box (lo, hi) of a model facing ``front``."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    size = float(np.max(hi - lo))
    scale = max(size, float(np.max(np.abs(centre))) * 1e-6, 1e-12)  # a point or a flat box still gets a frame
    forward = view_direction(front)
    right = np.cross(forward, UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    ty = math.tan(math.radians(fov_deg) / 2.0) * (1.0 - margin)
    tx = ty * width / height
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    cx, cy, cz = corners @ right, corners @ up, corners @ forward
    # Corner c at depth distance + cz must satisfy |cx| <= tx (distance + cz), |cy| <= ty (distance + cz).
    distance = float(np.max(np.concatenate([np.abs(cx) / tx - cz, np.abs(cy) / ty - cz])))
    distance = max(distance, float(np.max(-cz)) + 1e-3 * scale, 1e-3 * scale)
    eye = centre - distance * forward
    return View(name, eye, centre, UP.copy(), float(fov_deg), int(width), int(height))


def auto_view(scene, width: int = 512, height: int = 512) -> View:
    """The view named ``auto`` that frames ``scene``'s bounding box from the model's front
    (see the module docstring)."""
    lo, hi = scene_bounds(scene)
    return frame_box(lo, hi, width, height, front=front_direction(scene)[0])


def describe(scene=None) -> str:
    """One line on how ``auto`` is placed, for notices."""
    front = f"its front, {front_direction(scene)[1]}" if scene is not None else "its front"
    return (f"framing its bounding box from {front}, {AZIMUTH_DEG:g} degrees to the side and "
            f"{ELEVATION_DEG:g} degrees above, vertical fov {FOV_DEG:g} degrees")
