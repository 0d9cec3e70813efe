"""The G-buffer of the visible surfaces: per-pixel lobe reflectances for the metric.

One camera ray through each pixel centre.  rho_hg / rho_lg hold the glossy
lobe's reflectance (times its texture, if any) in the high- or low-gloss array
by the paper's 5.4 split.  ``tangent`` is the direction anisotropic lobes put
alpha_x along, from the same ``surface.shading_frame`` rule the shading kernel uses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from . import lobes as L
from .bsdf import glossy_is_high
from .camera import CameraBasis, generate_camera_rays
from .frame import tangent_frame
from .surface import interpolate2, interpolate3, triangle_tangent
from .texture_kernels import texture_factor


@dataclass
class GBuffer:
    """Per-pixel data at the visible point; row 0 is the top of the image.

    rho_d, rho_hg, rho_lg, rho_s : (H, W, 3) float64 linear RGB lobe reflectances
    material_id : (H, W) int32, -1 where the ray leaves the scene
    depth : (H, W) float64 distance along the camera ray, inf where nothing is hit
    normal : (H, W, 3) float64 unit shading normal facing the camera (0 where nothing is hit)
    tangent : (H, W, 3) float64 unit tangent of the anisotropic-lobe frame, perpendicular to
      ``normal`` (dp/du of the triangle, or the documented world-axis fallback; 0 where nothing is hit)
    """

    rho_d: np.ndarray
    rho_hg: np.ndarray
    rho_lg: np.ndarray
    rho_s: np.ndarray
    material_id: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray | None = None

    def lobe_mask(self, material_lobes: np.ndarray) -> np.ndarray:
        """(H, W) int32 lobes of the visible material, or 0 where nothing is hit."""
        ids = self.material_id
        out = np.zeros(ids.shape, np.int32)
        hit = ids >= 0
        out[hit] = material_lobes[ids[hit]]
        return out


@njit(cache=True, parallel=True)
def _fill(tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, materials, tex_data, tex_offset,
          tex_width, tex_height, d64, hit_t, hit_prim, hit_u, hit_v,
          rho_d, rho_hg, rho_lg, rho_s, material_id, depth, normal, tangent):
    for i in prange(hit_prim.shape[0]):
        prim = hit_prim[i]
        for c in range(3):
            rho_d[i, c] = 0.0
            rho_hg[i, c] = 0.0
            rho_lg[i, c] = 0.0
            rho_s[i, c] = 0.0
            normal[i, c] = 0.0
            tangent[i, c] = 0.0
        if prim < 0:
            material_id[i] = -1
            depth[i] = np.inf
            continue
        m = tri_material[prim]
        material_id[i] = m
        depth[i] = hit_t[i]
        bu = np.float64(hit_u[i])
        bv = np.float64(hit_v[i])
        bw = 1.0 - bu - bv
        n0, n1, n2 = interpolate3(tri_normals, prim, bw, bu, bv)
        nl = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if nl < 1e-12:
            n0, n1, n2, nl = tri_geo_normal[prim, 0], tri_geo_normal[prim, 1], tri_geo_normal[prim, 2], 1.0
        if n0 * d64[i, 0] + n1 * d64[i, 1] + n2 * d64[i, 2] > 0.0:
            nl = -nl
        normal[i, 0] = n0 / nl
        normal[i, 1] = n1 / nl
        normal[i, 2] = n2 / nl
        t_ax, _ = tangent_frame((normal[i, 0], normal[i, 1], normal[i, 2]),
                                triangle_tangent(tri_vertices, tri_uvs, tri_geo_normal, prim))
        for c in range(3):
            tangent[i, c] = t_ax[c]
        tu, tv = interpolate2(tri_uvs, prim, bw, bu, bv)
        cr, cg, cb = texture_factor(tex_data, tex_offset, tex_width, tex_height, int(materials[m, L.TEX_D]), tu, tv)
        rho_d[i, 0] = materials[m, L.RHO_D] * cr
        rho_d[i, 1] = materials[m, L.RHO_D + 1] * cg
        rho_d[i, 2] = materials[m, L.RHO_D + 2] * cb
        if materials[m, L.GLOSSY_MODEL] > 0:
            high = glossy_is_high(materials, m)
            gr, gg, gb = texture_factor(tex_data, tex_offset, tex_width, tex_height,
                                        int(materials[m, L.TEX_G]) - 1, tu, tv)
            glossy = (materials[m, L.RHO_G] * gr, materials[m, L.RHO_G + 1] * gg, materials[m, L.RHO_G + 2] * gb)
            for c in range(3):
                if high:
                    rho_hg[i, c] = glossy[c]
                else:
                    rho_lg[i, c] = glossy[c]
        if materials[m, L.SPECULAR_MODEL] > 0:
            for c in range(3):
                rho_s[i, c] = materials[m, L.RHO_S + c]


def render_gbuffer_with(scene, camera: CameraBasis) -> GBuffer:
    w, h = camera.width, camera.height
    n = w * h
    pixel = np.arange(n, dtype=np.int64)
    key = np.zeros(n, np.uint64)
    o32 = np.zeros((n, 3), np.float32)
    d32 = np.zeros((n, 3), np.float32)
    d64 = np.zeros((n, 3))
    generate_camera_rays(camera.eye, camera.forward, camera.right, camera.up, w, h, pixel,
                         np.zeros(n, np.int64), 0, 0, False, False, key, o32, d32, d64)
    return _gbuffer_of(scene, o32, d32, d64, h, w)


def gbuffer_of_rays(scene, origins: np.ndarray, directions: np.ndarray) -> GBuffer:
    """The G-buffer of arbitrary rays ((n, 3) origins and unit directions, e.g. the reflections
    of visible mirror points), shaped as an image of one row: (1, n, ...) arrays; ``depth`` is
    the distance from each origin (inf where the ray leaves the scene)."""
    d64 = np.ascontiguousarray(directions, np.float64).reshape(-1, 3)
    o = np.ascontiguousarray(origins, np.float64).reshape(-1, 3)
    if o.shape != d64.shape:
        raise ValueError(f"gbuffer_of_rays: {o.shape[0]} origins, {d64.shape[0]} directions")
    return _gbuffer_of(scene, o.astype(np.float32), d64.astype(np.float32), d64, 1, d64.shape[0])


def _gbuffer_of(scene, o32, d32, d64, h: int, w: int) -> GBuffer:
    n = d64.shape[0]
    t = np.zeros(n, np.float32)
    prim = np.zeros(n, np.int32)
    u = np.zeros(n, np.float32)
    v = np.zeros(n, np.float32)
    scene.bvh.intersect(o32, d32, t, prim, u, v)
    rho = [np.zeros((n, 3)) for _ in range(4)]
    mat = np.zeros(n, np.int32)
    depth = np.zeros(n)
    normal = np.zeros((n, 3))
    tangent = np.zeros((n, 3))
    tx = scene.textures
    _fill(scene.tri_vertices, scene.tri_normals, scene.tri_uvs, scene.tri_geo_normal, scene.tri_material,
          scene.materials, tx.data, tx.offset, tx.width, tx.height, d64, t, prim, u, v, *rho, mat, depth,
          normal, tangent)
    return GBuffer(*(r.reshape(h, w, 3) for r in rho), mat.reshape(h, w), depth.reshape(h, w),
                   normal.reshape(h, w, 3), tangent.reshape(h, w, 3))
