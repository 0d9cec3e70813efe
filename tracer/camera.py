"""Pinhole camera: basis from a View, and the camera-ray generation stage."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .errors import SceneError
from .rng import draw_2d, path_key
from .scene import MAX_COORDINATE, View


class CameraBasis(NamedTuple):
    """Everything the ray kernel needs; ``right``/``up`` are pre-scaled by the half extents."""

    eye: np.ndarray  # (3,) float64
    forward: np.ndarray  # (3,) unit
    right: np.ndarray  # (3,) = unit right * tan(fov/2) * aspect
    up: np.ndarray  # (3,) = unit up * tan(fov/2)
    width: int
    height: int


def camera_basis(view: View) -> CameraBasis:
    eye = np.asarray(view.eye, np.float64)
    if not np.all(np.abs(eye) <= MAX_COORDINATE):
        raise SceneError(f"view {view.name}: eye {eye.tolist()} lies beyond +-{MAX_COORDINATE:g} scene units, "
                         "the range pic renders")
    fwd = np.asarray(view.look_at, np.float64) - eye
    norm = np.linalg.norm(fwd)
    if not np.isfinite(norm) or norm <= 0:
        raise SceneError(f"view {view.name}: look_at equals eye")
    fwd = fwd / norm
    right = np.cross(fwd, np.asarray(view.up, np.float64))
    rn = np.linalg.norm(right)
    if not np.isfinite(rn) or rn < 1e-9:
        raise SceneError(f"view {view.name}: up is parallel to the view direction")
    right /= rn
    up = np.cross(right, fwd)
    if view.width <= 0 or view.height <= 0:
        raise SceneError(f"view {view.name}: resolution {view.width}x{view.height} is empty")
    if not 0.0 < view.fov_deg < 180.0:
        raise SceneError(f"view {view.name}: fov {view.fov_deg} outside (0, 180)")
    th = math.tan(math.radians(view.fov_deg) / 2.0)
    aspect = view.width / view.height
    # Right-handed look-at with up: the image x axis runs along fwd x up.
    return CameraBasis(eye, fwd, right * th * aspect, up * th, int(view.width), int(view.height))


@njit(cache=True, inline="always")
def _camera_dir(fwd, right, up, sx, sy):
    """Unit direction through film position (sx, sy) in [-1, 1]^2 (sy = +1 at the top)."""
    dx = fwd[0] + sx * right[0] + sy * up[0]
    dy = fwd[1] + sx * right[1] + sy * up[1]
    dz = fwd[2] + sx * right[2] + sy * up[2]
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx * inv, dy * inv, dz * inv


@njit(cache=True, inline="always")
def camera_ray(eye, fwd, right, up, width, height, p, s, seed, stream, jitter, sobol):
    """(key, dx, dy, dz) of the camera ray of sample ``s`` of pixel ``p`` (row-major, row 0 =
    top): its path key and unit direction; the origin is ``eye``.  ``sobol``: the position in
    the pixel from the stratified sampler (``tracer.rng.sample_2d``), else independent."""
    px = p % width
    py = p // width
    key = path_key(seed, stream, p, s)
    if jitter:
        jx, jy = draw_2d(key, 0, sobol)
    else:
        jx = 0.5
        jy = 0.5
    sx = 2.0 * (px + jx) / width - 1.0
    sy = 1.0 - 2.0 * (py + jy) / height
    dx, dy, dz = _camera_dir(fwd, right, up, sx, sy)
    return key, dx, dy, dz


@njit(cache=True, parallel=True)
def generate_camera_rays(eye, fwd, right, up, width, height, pixel, sample, seed, stream, jitter, sobol,
                         key_out, o32, d32, d64):
    """Stage 1: one camera ray per path.

    pixel, sample : (n,) int64 pixel index (row-major, row 0 = top) and sample number
    jitter : True for a uniform position inside the pixel (box filter), False for the centre
    sobol : the jitter from the stratified sampler (True) or independent (False)
    key_out : (n,) uint64 path keys;  o32, d32 : (n, 3) float32 rays for embree;  d64 : (n, 3) float64
    """
    n = pixel.shape[0]
    for i in prange(n):
        key, dx, dy, dz = camera_ray(eye, fwd, right, up, width, height, pixel[i], sample[i], seed, stream,
                                     jitter, sobol)
        key_out[i] = key
        d64[i, 0] = dx
        d64[i, 1] = dy
        d64[i, 2] = dz
        d32[i, 0] = dx
        d32[i, 1] = dy
        d32[i, 2] = dz
        o32[i, 0] = eye[0]
        o32[i, 1] = eye[1]
        o32[i, 2] = eye[2]
