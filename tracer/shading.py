"""Shading one path vertex: emission found, next-event estimation, roulette, BSDF sampling.

:func:`shade_vertex` is the one shading routine; the wavefront stage
(``tracer.wavefront.shade``) and the megakernel (``tracer.megakernel.trace_paths``) both
inline it, so the two loops give the film bit-identical sums.
"""
import math

import numpy as np
from numba import njit

from . import lobes as L
from .bsdf import bsdf_eval_rho, bsdf_sample_rho
from .env_kernels import ENV_KIND, ENV_MAP, ENV_NONE, ENV_SELECT, ENV_SKY, env_radiance, map_pdf, map_sample
from .frame import to_local, to_world
from .path_classes import CLASS_H, next_label, reachable, recorded
from .rng import (DIM_CLASS_KEEP, DIM_DIR_U, DIM_LIGHT_PICK, DIM_LIGHT_U, DIM_ROULETTE,
                  draw_2d, uniform, vertex_dim)
from .surface import interpolate2, interpolate3, shading_frame
from .texture_kernels import texture_factor
from .warp import sample_discrete, square_to_cosine_hemisphere, square_to_uniform_triangle


@njit(cache=True, inline="always")
def _dot(a0, a1, a2, b0, b1, b2):
    return a0 * b0 + a1 * b1 + a2 * b2


@njit(cache=True, inline="always")
def mis_power(p, other):
    """Power-heuristic MIS weight p^2 / (p^2 + other^2) of the strategy with density ``p``.

    Written as 1 / (1 + (other / p)^2) (or r^2 / (1 + r^2) with r = p / other) so that the
    ratio of the two densities, never their squares, is formed: densities of 1e300 or more
    (Ward or GGX peaks at extreme grazing) give the right weight instead of inf / inf = NaN.
    p = inf against a finite ``other`` gives 1, p = 0 against a positive one 0; two equal
    densities (both 0 or both inf included) share 1/2; a NaN or negative density gives 0.
    """
    if not (p >= 0.0 and other >= 0.0):
        return 0.0
    if p == other:
        return 0.5
    if p > other:
        r = other / p
        return 1.0 / (1.0 + r * r)
    r = p / other
    r2 = r * r
    return r2 / (1.0 + r2)


@njit(cache=True, inline="always")
def _grid_axis(lo, inv, n, v):
    f = (v - lo) * inv
    if f >= n:
        return int(n) - 1
    if f > 0.0:
        return int(f)
    return 0  # below the grid, or NaN


@njit(cache=True, inline="always")
def grid_cell(params, x, y, z):
    """Flat index of the light-grid cell holding point (x, y, z) (``tracer.light_grid``);
    points outside the grid (or NaN) take the nearest cell."""
    i = _grid_axis(params[0], params[3], params[6], x)
    j = _grid_axis(params[1], params[4], params[7], y)
    k = _grid_axis(params[2], params[5], params[8], z)
    return (i * int(params[7]) + j) * int(params[8]) + k


@njit(cache=True, inline="always", error_model="numpy", _nrt=False)
def shade_vertex(k, pid, a, scene, params, state, hits, outs):
    """Shade the hit of the path whose state is in slot ``pid`` of the state arrays, its sums in
    row ``a`` of ``acc``, its ray and hit in slot ``k`` of the ray, hit and output arrays:
    emission, next-event estimation, roulette, BSDF sampling (see :func:`shade`).  The
    wavefront passes the path's id as both ``pid`` and ``a``; the megakernel keeps a path's
    state in its work item's slot while it runs and only its sums in the path's row.

    The arguments come packed in five tuples (``scene``, ``params``, ``state``, ``hits``,
    ``outs``, in :func:`shade`'s order) so that the call stays under CPython's limit for plain
    calls and numba can inline it: called out of line, passing some fifty arrays by value cost
    as much as the shading itself.
    """
    (tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, tri_area, tri_light_pdf,
     materials, tex_data, tex_offset, tex_width, tex_height, emitter_tri, emitter_cdf,
     env_params, env_texels, env_row_cdf, env_col_cdf, eps, grid) = scene
    grid_params, grid_cell_pmf, grid_cell_cdf, tri_group, tri_within, group_start, group_tri, group_cdf = grid
    record_mask, first_mask, max_vertex, first_lobe_mode, rr_start, sobol_vertices, class_keep = params
    key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, acc, prev_cell = state
    ray_d64, hit_t, hit_prim, hit_u, hit_v = hits
    next_d64, next_o32, next_d32, next_alive, sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class = outs
    grid_on = grid_params[9] > 0.5
    n_emit = emitter_tri.shape[0]
    env_kind = int(env_params[ENV_KIND])
    env_on = env_kind != ENV_NONE
    p_env = env_params[ENV_SELECT]
    next_alive[k] = False
    sh_has[k] = False
    v_idx = vertex[pid]
    ecls = emit_class[pid]
    prim = hit_prim[k]
    tr = throughput[pid, 0]
    tg = throughput[pid, 1]
    tb = throughput[pid, 2]
    dx = ray_d64[k, 0]
    dy = ray_d64[k, 1]
    dz = ray_d64[k, 2]
    if prim < 0:  # escaped: the environment
        if env_on and recorded(ecls, record_mask):
            lr, lg, lb = env_radiance(env_params, env_texels, dx, dy, dz)
            w = 1.0
            if v_idx > 1 and not prev_delta[pid] and p_env > 0.0:
                w = mis_power(prev_pdf[pid], prev_env_pdf[pid])
            acc[a, ecls, 0] += tr * lr * w
            acc[a, ecls, 1] += tg * lg * w
            acc[a, ecls, 2] += tb * lb * w
        return
    m = tri_material[prim]
    bu = np.float64(hit_u[k])
    bv = np.float64(hit_v[k])
    bw = 1.0 - bu - bv
    px, py, pz = interpolate3(tri_vertices, prim, bw, bu, bv)
    gx = tri_geo_normal[prim, 0]
    gy = tri_geo_normal[prim, 1]
    gz = tri_geo_normal[prim, 2]
    wox = -dx
    woy = -dy
    woz = -dz
    cos_go = _dot(gx, gy, gz, wox, woy, woz)
    tu, tv = interpolate2(tri_uvs, prim, bw, bu, bv)

    # Emission reaching the previous vertex (or the camera), times the emission texture there.
    er = materials[m, L.EMIT]
    eg = materials[m, L.EMIT + 1]
    eb = materials[m, L.EMIT + 2]
    if (er > 0.0 or eg > 0.0 or eb > 0.0) and recorded(ecls, record_mask):
        if cos_go > 0.0 or materials[m, L.TWO_SIDED_EMIT] > 0.5:
            cr, cg, cb = texture_factor(tex_data, tex_offset, tex_width, tex_height,
                                        int(materials[m, L.TEX_E]) - 1, tu, tv)
            er *= cr
            eg *= cg
            eb *= cb
            w = 1.0
            if v_idx > 1 and not prev_delta[pid]:
                # The light pmf is per triangle (its power with the texture averaged over it);
                # a triangle that is no emitter (tri_light_pdf 0) is found by BSDF sampling alone.
                dist = hit_t[k]
                p_sel = tri_light_pdf[prim]
                if grid_on:  # the pmf of the cell of the vertex that sampled this direction
                    gi = tri_group[prim]
                    p_sel = (1.0 - p_env) * grid_cell_pmf[prev_cell[pid], gi] * tri_within[prim] if gi >= 0 else 0.0
                p_light = p_sel / tri_area[prim] * dist * dist / max(abs(cos_go), 1e-12)
                w = mis_power(prev_pdf[pid], p_light)
            acc[a, ecls, 0] += tr * er * w
            acc[a, ecls, 1] += tg * eg * w
            acc[a, ecls, 2] += tb * eb * w

    lab = label[pid]
    if v_idx > max_vertex or not reachable(lab, record_mask, first_lobe_mode):
        return

    # Per-class survival (a progressive session's allocation): a path at the first vertex
    # of its class (ID/IG/IS: the first indirect vertex; H: the first vertex after its
    # lobes mixed) goes on with probability class_keep[class], weighted by the inverse.
    # Everything before that vertex (D, the emission found from the visible point) is
    # unaffected.  A class that is not recorded reaches this point only when H is (its
    # paths may turn hybrid), and its probability then thins those H-only paths.
    if v_idx == 2 or (lab == CLASS_H and ecls != CLASS_H):
        qk = class_keep[lab]
        if qk < 1.0:
            if qk <= 0.0 or uniform(key[pid], vertex_dim(v_idx, DIM_CLASS_KEEP)) >= qk:
                return
            inv_qk = 1.0 / qk
            tr *= inv_qk
            tg *= inv_qk
            tb *= inv_qk

    # Shading frame: two-sided reflection flips to the side of wo; a dielectric keeps its sides.
    dielectric = materials[m, L.SPECULAR_MODEL] == L.DIELECTRIC
    nx = tri_normals[prim, 0, 0]
    ny = tri_normals[prim, 0, 1]
    nz = tri_normals[prim, 0, 2]
    if not (nx == tri_normals[prim, 1, 0] and ny == tri_normals[prim, 1, 1] and nz == tri_normals[prim, 1, 2]
            and nx == tri_normals[prim, 2, 0] and ny == tri_normals[prim, 2, 1] and nz == tri_normals[prim, 2, 2]):
        # Smooth shading.  A flat triangle (its corners share one unit normal, as every
        # triangle of a mesh without normals does) keeps that normal as it is: interpolated
        # and normalised it would be the same up to rounding, after a square root and a
        # division that the rest of the vertex waits for.
        nx, ny, nz = interpolate3(tri_normals, prim, bw, bu, bv)
        nl = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nl > 1e-12:  # one division and three products: the division's latency is the path's
            inl = 1.0 / nl
            nx *= inl
            ny *= inl
            nz *= inl
        else:
            nx, ny, nz = gx, gy, gz
    if _dot(nx, ny, nz, gx, gy, gz) < 0.0:  # shading normal must share the geometric side
        nx, ny, nz = -nx, -ny, -nz
    if not dielectric and cos_go < 0.0:
        gx, gy, gz = -gx, -gy, -gz
        nx, ny, nz = -nx, -ny, -nz
    if not dielectric and _dot(nx, ny, nz, wox, woy, woz) <= 0.0:
        nx, ny, nz = gx, gy, gz  # wo below the shading hemisphere: fall back to flat shading
    n = (nx, ny, nz)
    t_ax, b_ax = shading_frame(materials, m, n, tri_vertices, tri_uvs, tri_geo_normal, prim)
    wo_l = to_local(t_ax, b_ax, n, (wox, woy, woz))

    cr, cg, cb = texture_factor(tex_data, tex_offset, tex_width, tex_height,
                                int(materials[m, L.TEX_D]), tu, tv)
    rho_d = (materials[m, L.RHO_D] * cr, materials[m, L.RHO_D + 1] * cg, materials[m, L.RHO_D + 2] * cb)
    cr, cg, cb = texture_factor(tex_data, tex_offset, tex_width, tex_height,
                                int(materials[m, L.TEX_G]) - 1, tu, tv)
    rho_g = (materials[m, L.RHO_G] * cr, materials[m, L.RHO_G + 1] * cg, materials[m, L.RHO_G + 2] * cb)
    pkey = key[pid]

    cell = grid_cell(grid_params, px, py, pz) if grid_on else 0
    # Next-event estimation with the full BSDF (any lobe X at the lit vertex), MIS weighted:
    # the environment with probability p_env, else an emissive triangle.
    # The sampler's stratified dimensions (tracer.rng) at the first sobol_vertices vertices.
    lds = v_idx <= sobol_vertices
    u_pick, u_lobe = draw_2d(pkey, vertex_dim(v_idx, DIM_LIGHT_PICK), lds)  # with DIM_LOBE
    if p_env > 0.0 and u_pick < p_env and recorded(lab, record_mask):
        ul, vl = draw_2d(pkey, vertex_dim(v_idx, DIM_LIGHT_U), lds)
        if env_kind == ENV_SKY:  # cosine-weighted about the shading normal
            wi_l = square_to_cosine_hemisphere(ul, vl)
            lx, ly, lz = to_world(t_ax, b_ax, n, wi_l)
            pdf_dir = wi_l[2] / math.pi
        else:
            lx, ly, lz, pdf_dir = map_sample(env_params, env_row_cdf, env_col_cdf, ul, vl)
            wi_l = to_local(t_ax, b_ax, n, (lx, ly, lz))
        cos_g = _dot(gx, gy, gz, lx, ly, lz)
        if pdf_dir > 0.0 and (dielectric or cos_g > 0.0):
            fr, fg, fb, pdf_b = bsdf_eval_rho(materials, m, rho_d, rho_g, wo_l, wi_l, L.ALL_LOBES)
            if fr > 0.0 or fg > 0.0 or fb > 0.0:
                er, eg, eb = env_radiance(env_params, env_texels, lx, ly, lz)
                if er > 0.0 or eg > 0.0 or eb > 0.0:
                    p_light = p_env * pdf_dir
                    w = mis_power(p_light, pdf_b)
                    c = abs(wi_l[2]) * w / p_light
                    nee_val[k, 0] = tr * fr * er * c
                    nee_val[k, 1] = tg * fg * eg * c
                    nee_val[k, 2] = tb * fb * eb * c
                    nee_class[k] = lab
                    side = 1.0 if cos_g > 0.0 else -1.0
                    sh_o32[k, 0] = px + side * eps * gx
                    sh_o32[k, 1] = py + side * eps * gy
                    sh_o32[k, 2] = pz + side * eps * gz
                    sh_d32[k, 0] = lx
                    sh_d32[k, 1] = ly
                    sh_d32[k, 2] = lz
                    sh_t[k] = 1e30
                    sh_has[k] = True
    elif n_emit > 0 and recorded(lab, record_mask):
        u_tri = min(max((u_pick - p_env) / (1.0 - p_env) if p_env > 0.0 else u_pick, 0.0), 1.0)
        if grid_on:  # a group by this cell's pmf, then a triangle of it by the scene's pmf
            g = sample_discrete(grid_cell_cdf[cell], 0, grid_cell_cdf.shape[1], u_tri)
            c0 = grid_cell_cdf[cell, g - 1] if g > 0 else 0.0
            c1 = grid_cell_cdf[cell, g]
            u_in = min(max((u_tri - c0) / (c1 - c0), 0.0), 1.0) if c1 > c0 else 0.5
            ga = group_start[g]
            lt = group_tri[sample_discrete(group_cdf, ga, group_start[g + 1], u_in)]
            p_sel_lt = (1.0 - p_env) * grid_cell_pmf[cell, g] * tri_within[lt]
        else:
            lt = emitter_tri[sample_discrete(emitter_cdf, 0, emitter_cdf.shape[0], u_tri)]
            p_sel_lt = tri_light_pdf[lt]
        ul, vl = draw_2d(pkey, vertex_dim(v_idx, DIM_LIGHT_U), lds)
        b0, b1 = square_to_uniform_triangle(ul, vl)
        b2 = 1.0 - b0 - b1
        qx, qy, qz = interpolate3(tri_vertices, lt, b0, b1, b2)
        lx = qx - px
        ly = qy - py
        lz = qz - pz
        d2 = lx * lx + ly * ly + lz * lz
        if d2 > 0.0:
            dist = math.sqrt(d2)
            inv_dist = 1.0 / dist
            lx *= inv_dist
            ly *= inv_dist
            lz *= inv_dist
            lm = tri_material[lt]
            cos_l = -_dot(tri_geo_normal[lt, 0], tri_geo_normal[lt, 1], tri_geo_normal[lt, 2], lx, ly, lz)
            if materials[lm, L.TWO_SIDED_EMIT] > 0.5:
                cos_l = abs(cos_l)
            cos_g = _dot(gx, gy, gz, lx, ly, lz)
            # Emission of the texel actually sampled (the pdf is the triangle pmf's).
            lu, lv = interpolate2(tri_uvs, lt, b0, b1, b2)
            er, eg, eb = texture_factor(tex_data, tex_offset, tex_width, tex_height,
                                        int(materials[lm, L.TEX_E]) - 1, lu, lv)
            lit = er > 0.0 or eg > 0.0 or eb > 0.0
            if lit and cos_l > 1e-9 and (dielectric or cos_g > 0.0):
                wi_l = to_local(t_ax, b_ax, n, (lx, ly, lz))
                fr, fg, fb, pdf_b = bsdf_eval_rho(materials, m, rho_d, rho_g, wo_l, wi_l, L.ALL_LOBES)
                if fr > 0.0 or fg > 0.0 or fb > 0.0:
                    p_light = p_sel_lt / tri_area[lt] * d2 / cos_l
                    w = mis_power(p_light, pdf_b)
                    c = abs(wi_l[2]) * w / p_light
                    nee_val[k, 0] = tr * fr * materials[lm, L.EMIT] * er * c
                    nee_val[k, 1] = tg * fg * materials[lm, L.EMIT + 1] * eg * c
                    nee_val[k, 2] = tb * fb * materials[lm, L.EMIT + 2] * eb * c
                    nee_class[k] = lab
                    side = 1.0 if cos_g > 0.0 else -1.0
                    sh_o32[k, 0] = px + side * eps * gx
                    sh_o32[k, 1] = py + side * eps * gy
                    sh_o32[k, 2] = pz + side * eps * gz
                    sh_d32[k, 0] = lx
                    sh_d32[k, 1] = ly
                    sh_d32[k, 2] = lz
                    sh_t[k] = dist - 4.0 * eps
                    sh_has[k] = sh_t[k] > 0.0

    # Russian roulette after a minimum depth, unbiased (divided by the survival).  Survival is the
    # throughput's largest channel while that is below 1, and certain above: a survivor's
    # throughput is lifted back to about 1, so a path dies only as its contribution fades.  A
    # fixed cap below 1 would make deep paths of a bright, high-albedo scene (a furnace of albedo
    # 0.999) so rare that the tail goes unsampled and the variance estimate claims certainty.
    if v_idx >= rr_start:
        q = max(tr, max(tg, tb))
        if q < 1.0:
            if q <= 0.0 or uniform(pkey, vertex_dim(v_idx, DIM_ROULETTE)) >= q:
                return
            inv_q = 1.0 / q
            tr *= inv_q
            tg *= inv_q
            tb *= inv_q

    # BSDF sampling: only the first lobe is restricted (dedicated estimators).
    mask = first_mask if v_idx == 1 else L.ALL_LOBES
    ud, vd = draw_2d(pkey, vertex_dim(v_idx, DIM_DIR_U), lds)
    wi_l, wr, wg, wb, pdf_s, lobe, delta = bsdf_sample_rho(
        materials, m, rho_d, rho_g, wo_l, mask, u_lobe, ud, vd)
    if lobe == 0 or not (wr > 0.0 or wg > 0.0 or wb > 0.0):
        return
    wix, wiy, wiz = to_world(t_ax, b_ax, n, wi_l)
    cos_gi = _dot(gx, gy, gz, wix, wiy, wiz)
    if not dielectric and cos_gi <= 0.0:
        return  # shading-normal sample that would pass through the surface
    new_label = next_label(lab, lobe, first_lobe_mode)
    if not (recorded(lab, record_mask) or reachable(new_label, record_mask, first_lobe_mode)):
        return
    throughput[pid, 0] = tr * wr
    throughput[pid, 1] = tg * wg
    throughput[pid, 2] = tb * wb
    emit_class[pid] = lab
    label[pid] = new_label
    prev_pdf[pid] = pdf_s
    prev_cell[pid] = cell
    # The environment's next-event density of this direction at this vertex, for MIS on escape.
    p_env_dir = 0.0
    if p_env > 0.0 and not delta:
        if env_kind == ENV_SKY:
            p_env_dir = p_env * max(wi_l[2], 0.0) / math.pi
        elif env_kind == ENV_MAP:
            p_env_dir = p_env * map_pdf(env_params, env_row_cdf, env_col_cdf, wix, wiy, wiz)
    prev_env_pdf[pid] = p_env_dir
    prev_delta[pid] = delta
    vertex[pid] = v_idx + 1
    side = 1.0 if cos_gi > 0.0 else -1.0
    ox = px + side * eps * gx
    oy = py + side * eps * gy
    oz = pz + side * eps * gz
    next_d64[k, 0] = wix
    next_d64[k, 1] = wiy
    next_d64[k, 2] = wiz
    next_o32[k, 0] = ox
    next_o32[k, 1] = oy
    next_o32[k, 2] = oz
    next_d32[k, 0] = wix
    next_d32[k, 1] = wiy
    next_d32[k, 2] = wiz
    next_alive[k] = True
