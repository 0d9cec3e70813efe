"""Small analytic scenes built in code for integrator tests (no files needed)."""
from __future__ import annotations

import numpy as np

from tracer import lobes as L
from tracer.scene import Scene, View


def material(rho_d=(0, 0, 0), rho_g=(0, 0, 0), glossy=0, alpha=0.1, n=1.0, rho_s=(0, 0, 0), specular=0,
             ior=1.5, emit=(0, 0, 0), two_sided=False):
    row = np.zeros(L.N_COLS)
    row[L.RHO_D:L.RHO_D + 3] = rho_d
    row[L.RHO_G:L.RHO_G + 3] = rho_g
    row[L.RHO_S:L.RHO_S + 3] = rho_s
    row[L.EMIT:L.EMIT + 3] = emit
    row[L.GLOSSY_MODEL] = glossy
    row[L.ALPHA_X] = row[L.ALPHA_Y] = alpha
    row[L.PHONG_N] = n
    row[L.SPECULAR_MODEL] = specular
    row[L.IOR] = ior
    row[L.TWO_SIDED_EMIT] = 1.0 if two_sided else 0.0
    row[L.TEX_D] = -1
    return row


def quad(p, e1, e2):
    """Two triangles spanning p, p+e1, p+e1+e2, p+e2 (normal along e1 x e2)."""
    p, e1, e2 = (np.asarray(x, float) for x in (p, e1, e2))
    return [[p, p + e1, p + e1 + e2], [p, p + e1 + e2, p + e2]]


def box_inward(lo, hi):
    """Twelve triangles of an axis-aligned box with normals facing inwards."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    tris = []
    tris += quad(lo, dy, dx)  # z = lo (normal +z)
    tris += quad(lo + dz, dx, dy)  # z = hi (normal -z)
    tris += quad(lo, dz, dy)  # x = lo (normal +x)
    tris += quad(lo + dx, dy, dz)  # x = hi (normal -x)
    tris += quad(lo, dx, dz)  # y = lo (normal +y)
    tris += quad(lo + dy, dz, dx)  # y = hi (normal -y)
    return tris


def make_scene(tris, mats, tri_mat, views, name="test", environment=(0, 0, 0)):
    v = np.asarray(tris, float)
    e1 = v[:, 1] - v[:, 0]
    e2 = v[:, 2] - v[:, 0]
    ng = np.cross(e1, e2)
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate input is the scene's to refuse
        ng /= np.linalg.norm(ng, axis=1)[:, None]
    normals = np.repeat(ng[:, None, :], 3, axis=1)
    return Scene(name=name, tri_vertices=v, tri_normals=normals, tri_uvs=np.zeros((len(v), 3, 2)),
                 tri_material=np.asarray(tri_mat, np.int32), materials=np.asarray(mats, float),
                 material_names=[f"m{i}" for i in range(len(mats))], views=views,
                 environment=np.asarray(environment, float)).finalize()


def furnace_box(albedo=0.5, emission=0.5, res=8):
    """A closed box, every wall Lambertian with ``albedo`` and two-sided ``emission``.

    Radiance everywhere inside: L = E / (1 - a) with unlimited depth; with at
    most k scattering vertices L_k = E * sum_{i=0..k} a^i.
    """
    mats = [material(rho_d=(albedo,) * 3, emit=(emission,) * 3, two_sided=True)]
    tris = box_inward((-1, -1, -1), (1, 1, 1))
    view = View("main", np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]),
                90.0, res, res)
    return make_scene(tris, mats, [0] * len(tris), {"main": view}, name="furnace")
