"""Automatic framing: the view ``auto`` that a scene without views gets.

The camera looks at the centre of the scene's axis-aligned bounding box from the front
right, above: the view direction comes from :data:`AZIMUTH_DEG` about the world up (+y)
away from +z towards +x, and :data:`ELEVATION_DEG` above the horizontal; up is +y and the
vertical field of view :data:`FOV_DEG`.  The eye is placed at the smallest distance at which
all eight corners of the box project inside the frame with a margin of :data:`MARGIN` of the
half-width (and half-height) on every side; the box is convex and lies in front of the eye, so
the whole box, and so every triangle, is then inside the frame whatever its size or offset.
"""
from __future__ import annotations

import math

import numpy as np

from .scene import View

AUTO_VIEW = "auto"
AZIMUTH_DEG = 30.0  # from +z towards +x, about +y
ELEVATION_DEG = 25.0  # above the horizontal plane
FOV_DEG = 40.0  # vertical
MARGIN = 0.05  # of the half-extent of the frame, on every side
UP = np.array([0.0, 1.0, 0.0])


def scene_bounds(scene) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the bounding box of the scene's finite triangle corners
    ((-1, -1, -1), (1, 1, 1) when there are none)."""
    v = np.asarray(scene.tri_vertices, np.float64).reshape(-1, 3)
    v = v[np.all(np.isfinite(v), axis=1)]
    if v.size == 0:
        return -np.ones(3), np.ones(3)
    return v.min(axis=0), v.max(axis=0)


def view_direction() -> np.ndarray:
    """Unit direction from the eye towards the box centre."""
    az, el = math.radians(AZIMUTH_DEG), math.radians(ELEVATION_DEG)
    towards_eye = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
    return -towards_eye


def frame_box(lo, hi, width: int, height: int, *, fov_deg: float = FOV_DEG, margin: float = MARGIN,
              name: str = AUTO_VIEW) -> View:
    """The view of :func:`auto_view` for the box (lo, hi)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    size = float(np.max(hi - lo))
    scale = max(size, float(np.max(np.abs(centre))) * 1e-6, 1e-12)  # a point or a flat box still gets a frame
    forward = view_direction()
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
    """The view named ``auto`` that frames ``scene``'s bounding box (see the module docstring)."""
    lo, hi = scene_bounds(scene)
    return frame_box(lo, hi, width, height)


def describe() -> str:
    """One line on how ``auto`` is placed, for notices."""
    return (f"framing its bounding box from the front right, {ELEVATION_DEG:g} degrees above, "
            f"vertical fov {FOV_DEG:g} degrees")
