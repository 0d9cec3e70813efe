"""The inverse of the pinhole camera: world points and directions to film positions.

``tracer.camera`` maps a film position (fx, fy) in pixels (x to the right, y down, row 0 at
the top; pixel p covers [px, px + 1) x [py, py + 1), its centre at +0.5) to the direction
``fwd + sx right + sy up`` with sx = 2 fx / W - 1 and sy = 1 - 2 fy / H.  ``fwd``, ``right``
and ``up`` are mutually orthogonal, so a direction d gives back sx = (d . right) /
(|right|^2 (d . fwd)) and sy likewise: the exact inverse, for points in front of the camera.

Also here: the first-hit points of a G-buffer's pixel-centre rays (the G-buffer stores the
distance along the ray, ``tracer.gbuffer``) and the pixel footprint at a distance.

The device functions that take arrays skip numba's reference counting (``_nrt=False``,
docs/speed.md section 4) and are inlined: they only read their arrays, so numba's lost writes
through inlined functions in parallel loops (docs/design.md section 2) cannot touch them.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .camera import CameraBasis, _camera_dir


@njit(cache=True, _nrt=False, inline="always")
def project_direction(fwd, right, up, width, height, dx, dy, dz):
    """(fx, fy, in_front): the film position in pixels of direction (dx, dy, dz) from the eye;
    ``in_front`` False (and fx = fy = -1) where it does not point into the camera's half space."""
    z = dx * fwd[0] + dy * fwd[1] + dz * fwd[2]
    if not z > 0.0:
        return -1.0, -1.0, False
    r2 = right[0] * right[0] + right[1] * right[1] + right[2] * right[2]
    u2 = up[0] * up[0] + up[1] * up[1] + up[2] * up[2]
    sx = (dx * right[0] + dy * right[1] + dz * right[2]) / (r2 * z)
    sy = (dx * up[0] + dy * up[1] + dz * up[2]) / (u2 * z)
    fx = (sx + 1.0) * width * 0.5
    fy = (1.0 - sy) * height * 0.5
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return -1.0, -1.0, False
    return fx, fy, True


@njit(cache=True, _nrt=False)
def project_point(eye, fwd, right, up, width, height, x, y, z):
    """(fx, fy, in_front) of world point (x, y, z): ``project_direction`` of the point seen from ``eye``."""
    return project_direction(fwd, right, up, width, height, x - eye[0], y - eye[1], z - eye[2])


@njit(cache=True, _nrt=False, inline="always")
def pixel_centre_direction(fwd, right, up, width, height, p):
    """Unit direction of the ray through the centre of pixel ``p`` (row-major), as the G-buffer
    traces it (``tracer.camera.camera_ray`` without jitter)."""
    px = p % width
    py = p // width
    sx = 2.0 * (px + 0.5) / width - 1.0
    sy = 1.0 - 2.0 * (py + 0.5) / height
    return _camera_dir(fwd, right, up, sx, sy)


@njit(cache=True, parallel=True)
def _pixel_points(eye, fwd, right, up, width, height, depth, points, directions):
    for p in prange(depth.shape[0]):
        dx, dy, dz = pixel_centre_direction(fwd, right, up, width, height, p)
        directions[p, 0] = dx
        directions[p, 1] = dy
        directions[p, 2] = dz
        t = depth[p]
        if math.isfinite(t):
            points[p, 0] = eye[0] + t * dx
            points[p, 1] = eye[1] + t * dy
            points[p, 2] = eye[2] + t * dz
        else:
            points[p, 0] = 0.0
            points[p, 1] = 0.0
            points[p, 2] = 0.0


def pixel_points(camera: CameraBasis, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, directions): (H*W, 3) float64 first-hit points eye + depth * direction of the
    pixel-centre rays (0 where depth is not finite: nothing hit) and their unit directions.
    ``depth``: (H, W) or (H*W,) distances along the rays, as ``GBuffer.depth``."""
    d = np.ascontiguousarray(depth, np.float64).reshape(-1)
    if d.size != camera.width * camera.height:
        raise ValueError(f"depth has {d.size} pixels, the camera {camera.width}x{camera.height}")
    points = np.empty((d.size, 3))
    directions = np.empty((d.size, 3))
    _pixel_points(camera.eye, camera.forward, camera.right, camera.up, camera.width, camera.height, d,
                  points, directions)
    return points, directions


def pixel_footprint(camera: CameraBasis, distance) -> np.ndarray:
    """World-space size of one pixel at ``distance`` along the view: distance * 2 tan(fov/2) / H
    (``camera.up`` holds tan(fov/2)); float64 array shaped as ``distance``."""
    return np.asarray(distance, np.float64) * (2.0 * float(np.linalg.norm(camera.up)) / camera.height)


def project_points(camera: CameraBasis, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(positions, in_front): (n, 2) float64 film positions (fx, fy) in pixels of world points
    (n, 3) and (n,) bool whether each lies in front of the camera (positions -1 where not)."""
    pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    pos = np.empty((pts.shape[0], 2))
    front = np.empty(pts.shape[0], np.bool_)
    _project_points(camera.eye, camera.forward, camera.right, camera.up, camera.width, camera.height, pts,
                    pos, front)
    return pos, front


@njit(cache=True, parallel=True)
def _project_points(eye, fwd, right, up, width, height, points, pos, front):
    for i in prange(points.shape[0]):
        fx, fy, ok = project_point(eye, fwd, right, up, width, height, points[i, 0], points[i, 1], points[i, 2])
        pos[i, 0] = fx
        pos[i, 1] = fy
        front[i] = ok
