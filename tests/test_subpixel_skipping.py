"""Skipping pixels for the dedicated estimators must never bias them.

A glossy strip 0.3 px tall lies between the pixel centres of two rows: no G-buffer
ray sees it, so no pixel qualifies for the dedicated IG estimator by its centre.  The
probes must still find it: the dedicated IG image agrees with the full tracer's routed
IG class within the measured standard error.
"""
import math

import numpy as np

from scene_builders import make_scene, material, quad
from tracer import lobes as L
from tracer.render import dedicated_pixels, render
from tracer.scene import View

RES = 16
FOV = 40.0
EYE_Z = 2.0
STRIP_Z = 0.0


def strip_scene():
    half = (EYE_Z - STRIP_Z) * math.tan(math.radians(FOV) / 2.0)
    ph = 2.0 * half / RES
    y7 = half - 7.5 * ph  # centre of row 7 in the strip's plane
    top, bottom = y7 - 0.35 * ph, y7 - 0.65 * ph
    mats = [material(rho_d=(0.8,) * 3),  # walls
            material(rho_g=(0.8,) * 3, glossy=L.PHONG, n=20.0),  # the strip: glossy only
            material(emit=(20.0,) * 3)]  # light
    tris, tri_mat = [], []
    for tri in quad((-3, -3, -1), (6, 0, 0), (0, 6, 0)):  # far wall, facing +z
        tris.append(tri)
        tri_mat.append(0)
    for tri in quad((-3, -3, 3), (0, 6, 0), (6, 0, 0)):  # wall behind the camera, facing -z
        tris.append(tri)
        tri_mat.append(0)
    for tri in quad((-1.5, bottom, STRIP_Z), (3, 0, 0), (0, top - bottom, 0)):  # the strip, facing +z
        tris.append(tri)
        tri_mat.append(1)
    for tri in quad((-0.5, 1.5, 0.5), (1, 0, 0), (0, 0, 1)):  # light, facing -y
        tris.append(tri)
        tri_mat.append(2)
    view = View("main", np.array([0.0, 0.0, EYE_Z]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                FOV, RES, RES)
    return make_scene(tris, mats, tri_mat, {"main": view}, name="strip")


def test_no_pixel_centre_sees_the_strip():
    scene = strip_scene()
    r = render(scene, "main", spp=1, components=("D",))
    assert not np.any(r.gbuffer.material_id == 1)
    assert dedicated_pixels(r.gbuffer, L.material_lobes(scene.materials), L.GLOSSY).size == 0


def test_dedicated_ig_agrees_with_the_full_tracer_on_a_sub_pixel_strip():
    scene = strip_scene()
    r = render(scene, "main", spp=512, components=("IG",), routed=True, seed=3, replicated=True)
    rows = slice(6, 10)  # pixels are independent; the grey channels are not, so one channel
    ded = r.image("IG")[rows, :, 0].sum()
    ded_var = r.mean_variance("IG")[rows, :, 0].sum()
    full = r.routed("IG")[rows, :, 0].sum()
    full_var = r.routed_mean_variance("IG")[rows, :, 0].sum()
    se = math.sqrt(ded_var + full_var)
    assert full > 8.0 * math.sqrt(full_var)  # the strip's glossy light is there, far above noise
    assert abs(ded - full) < 4.0 * se, (ded, full, se)
