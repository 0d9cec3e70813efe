"""Wavefront path-tracing stages as numba kernels (DESIGN.md section 3).

The Python loop in ``tracer.integrator`` reads like pbrt's wavefront
integrator: generate camera rays -> intersect -> shade (emission, next-event
estimation, BSDF sampling, roulette) -> trace shadow rays -> resolve shadows ->
compact -> repeat; finally flush per-path class sums into the film.

Path classes (the light-transport components) are indices 0..4:
D (direct, including emission seen directly), ID, IG, IS, H (hybrid).  A path
carries ``label``, the class of contributions made at its current vertex,
i.e. the class of its eye-side lobes: 0 (none yet, so D) at the visible point,
then the class of the first sampled lobe, becoming H in ``pure`` mode as soon
as a different lobe is sampled (in ``first-lobe`` mode it never changes).
"""
import math

import numpy as np
from numba import njit, prange

from . import lobes as L
from .bsdf import bsdf_eval_rho, bsdf_sample_rho
from .frame import to_local, to_world
from .surface import interpolate2, interpolate3, shading_frame
from .rng import (DIM_DIR_U, DIM_DIR_V, DIM_LIGHT_PICK, DIM_LIGHT_U, DIM_LIGHT_V,
                  DIM_ROULETTE, DIM_CLASS_KEEP, draw_2d, path_key, uniform, vertex_dim)
from .env_kernels import ENV_KIND, ENV_MAP, ENV_NONE, ENV_SELECT, ENV_SKY, env_radiance, map_pdf, map_sample
from .texture_kernels import texture_factor
from .warp import square_to_cosine_hemisphere, square_to_uniform_triangle
from .camera import camera_ray
from .embree_native import intersect1, occluded1, rayhit_view
from .work_split import spread_chunk

CLASS_D = 0
CLASS_ID = 1
CLASS_IG = 2
CLASS_IS = 3
CLASS_H = 4
N_CLASSES = 5
CLASS_NAMES = ("D", "ID", "IG", "IS", "H")


@njit(cache=True, inline="always")
def lobe_class(lobe):
    if lobe == L.DIFFUSE:
        return CLASS_ID
    if lobe == L.GLOSSY:
        return CLASS_IG
    return CLASS_IS


@njit(cache=True, inline="always")
def next_label(label, lobe, first_lobe_mode):
    """Class of the contributions one vertex further down the path after sampling ``lobe``."""
    c = lobe_class(lobe)
    if label == CLASS_D:
        return c
    if first_lobe_mode or label == c:
        return label
    return CLASS_H


@njit(cache=True, inline="always")
def recorded(cls, record_mask):
    return (record_mask >> cls) & 1


@njit(cache=True, inline="always")
def reachable(label, record_mask, first_lobe_mode):
    """Can a path whose current label is ``label`` still add to a recorded class?"""
    if label == CLASS_D:
        return True
    if recorded(label, record_mask):
        return True
    return (not first_lobe_mode) and label != CLASS_H and recorded(CLASS_H, record_mask) == 1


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
def _pick_emitter(cdf, u):
    """Index into the emitter list with P(i) = cdf[i] - cdf[i-1] (binary search)."""
    lo = 0
    hi = cdf.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return lo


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
            g = _pick_emitter(grid_cell_cdf[cell], u_tri)
            c0 = grid_cell_cdf[cell, g - 1] if g > 0 else 0.0
            c1 = grid_cell_cdf[cell, g]
            u_in = min(max((u_tri - c0) / (c1 - c0), 0.0), 1.0) if c1 > c0 else 0.5
            ga = group_start[g]
            lt = group_tri[ga + _pick_emitter(group_cdf[ga:group_start[g + 1]], u_in)]
            p_sel_lt = (1.0 - p_env) * grid_cell_pmf[cell, g] * tri_within[lt]
        else:
            lt = emitter_tri[_pick_emitter(emitter_cdf, u_tri)]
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


@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def shade(
    # scene
    tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, tri_area, tri_light_pdf,
    materials, tex_data, tex_offset, tex_width, tex_height, emitter_tri, emitter_cdf,
    env_params, env_texels, env_row_cdf, env_col_cdf,
    eps,
    # spatial light selection (tracer.light_grid.LightGrid.kernel_arrays)
    grid_params, grid_cell_pmf, grid_cell_cdf, tri_group, tri_within, group_start, group_tri, group_cdf,
    # estimator parameters
    record_mask, first_mask, max_vertex, first_lobe_mode, rr_start, sobol_vertices, class_keep,
    # per-path state (indexed by path id)
    key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, acc, prev_cell,
    # current rays and their hits (indexed by active slot k)
    active, ray_d64, hit_t, hit_prim, hit_u, hit_v,
    # outputs (indexed by k)
    next_d64, next_o32, next_d32, next_alive,
    sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class,
):
    """Stage: shade every active hit; write the continuation ray and at most one shadow ray.

    Next-event estimation picks the environment with probability env_params[ENV_SELECT] and an
    emissive triangle otherwise (the triangles' ``tri_light_pdf`` already includes the factor
    1 - that probability); a ray that escapes after BSDF sampling gets the power-heuristic weight
    of its BSDF density ``prev_pdf`` against the environment's ``prev_env_pdf`` (both recorded at
    the vertex that sampled it).
    """
    n = active.shape[0]
    for c in prange((n + _SHADE_CHUNK - 1) // _SHADE_CHUNK):
        _shade_range(c * _SHADE_CHUNK, min(n, (c + 1) * _SHADE_CHUNK), active,
                     (tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, tri_area, tri_light_pdf,
                      materials, tex_data, tex_offset, tex_width, tex_height, emitter_tri, emitter_cdf,
                      env_params, env_texels, env_row_cdf, env_col_cdf, eps,
                      (grid_params, grid_cell_pmf, grid_cell_cdf, tri_group, tri_within, group_start, group_tri,
                       group_cdf)),
                     (record_mask, first_mask, max_vertex, first_lobe_mode, rr_start, sobol_vertices, class_keep),
                     (key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, acc,
                      prev_cell),
                     (ray_d64, hit_t, hit_prim, hit_u, hit_v),
                     (next_d64, next_o32, next_d32, next_alive, sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class))


# Work items of the parallel kernels call a serial function per range of paths, which inlines
# shade_vertex: numba's parallel loops lose writes made through arrays that an inlined
# function unpacks from a tuple (numba 0.68), and an out-of-line call per vertex would pass
# fifty arrays by value.
_SHADE_CHUNK = 256


@njit(cache=True, error_model="numpy", _nrt=False)
def _shade_range(k0, k1, active, scene, params, state, hits, outs):
    for k in range(k0, k1):
        pid = active[k]
        shade_vertex(k, pid, pid, scene, params, state, hits, outs)


# Rows of the megakernel's per-chunk counters: ClassCounts' rays, arrivals and hybrid_from
# per class, then [closest-hit rays, shadow rays, 0, 0, 0].
COUNT_RAYS = 0
COUNT_ARRIVALS = 1
COUNT_HYBRID_FROM = 2
COUNT_TOTALS = 3


@njit(cache=True, _nrt=False)
def _count_hit(counts, c, lab, ecls, v_idx, prim):
    """One closest-hit ray of a path in the megakernel: ``ClassCounts.count_hits`` per ray."""
    counts[c, COUNT_TOTALS, 0] += 1
    if v_idx <= 2:
        counts[c, COUNT_RAYS, 0] += 1
    else:
        counts[c, COUNT_RAYS, lab] += 1
    if prim >= 0:
        if v_idx == 2 and lab != CLASS_D:
            counts[c, COUNT_ARRIVALS, lab] += 1
        if lab == CLASS_H and ecls != CLASS_H:
            counts[c, COUNT_ARRIVALS, CLASS_H] += 1
            counts[c, COUNT_HYBRID_FROM, ecls] += 1


@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def trace_paths(
    rtc_scene, rayhits,
    # camera: eye, forward, right, up, width, height, then per path pixel and sample, seed, stream
    cam_eye, cam_fwd, cam_right, cam_up, cam_width, cam_height, pixel, sample, seed, stream,
    # shared primary: path i continues camera ray src[i] of these (when primary_given)
    src, p_o32, p_d32, p_d64, p_t, p_prim, p_u, p_v,
    # scene
    tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, tri_area, tri_light_pdf,
    materials, tex_data, tex_offset, tex_width, tex_height, emitter_tri, emitter_cdf,
    env_params, env_texels, env_row_cdf, env_col_cdf,
    eps,
    # spatial light selection (tracer.light_grid.LightGrid.kernel_arrays)
    grid_params, grid_cell_pmf, grid_cell_cdf, tri_group, tri_within, group_start, group_tri, group_cdf,
    # estimator parameters
    record_mask, first_mask, max_vertex, first_lobe_mode, rr_start, sobol_vertices, class_keep, primary_given,
    # per path (indexed by path id): initial throughput (read), class sums (written)
    weight, acc,
    # the state of the path a work item is following (indexed by work item)
    key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, prev_cell,
    ray_d64, ray_o32, ray_d32, hit_t, hit_prim, hit_u, hit_v,
    next_d64, next_o32, next_d32, next_alive,
    sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class,
    counts,
):
    """The whole loop of :class:`tracer.integrator.Integrator` for ``n`` paths at once: each
    path is followed to its end in one thread, Embree called ray by ray
    (``tracer.embree_native``), with no compaction between bounces.

    Every stage is the wavefront's (the same :func:`shade_vertex`, the shadow ray resolved
    right after the vertex that cast it), so the film gets bit-identical sums.  Path ``i`` starts
    with throughput weight[i] and leaves its class sums in acc[i]; while work item ``c``
    follows it, its state, ray and hit live in slot ``c * SLOT_STRIDE`` of the other arrays
    (``chunks * SLOT_STRIDE`` long), which therefore stay in the core's cache (a batch's worth
    of per-path state is some 50 MB, and writing it cost 2-3 % of the loop); the stride keeps
    the slots of work items that run at once on other threads on other cache lines.  The kernel makes each path's
    key and camera ray (the same as ``camera.generate_camera_rays``).  primary_given : path i instead starts from camera ray
    src[i] of ``p_*`` and its hit (shared by several estimators: not traced or counted again),
    for pixel[src[i]] and sample[src[i]], with its own key (``stream``).
    rayhits : ``embree_native.rayhit_buffers(chunks)``.
    counts : (chunks, 4, 5) int64, zeroed, one row block per work item (item c takes the
    contiguous paths r n / chunks .. (r + 1) n / chunks - 1, r = ``spread_chunk(c, chunks)``);
    rows as ``COUNT_*``.
    """
    for c in prange(counts.shape[0]):
        # numba types c as int64 when it types this function and as uint64 in the parallel
        # loop it then builds, and compiled _trace_chunk (the shading inlined) for each: half
        # of a cold render's first compile.  uint64 is what ran; it keeps the slot indices
        # unsigned (no negative-index wraparound).
        _trace_chunk(np.uint64(c), rtc_scene, rayhits, counts, primary_given, ray_o32, ray_d32,
                     (cam_eye, cam_fwd, cam_right, cam_up, cam_width, cam_height, pixel, sample, seed, stream),
                     (src, p_o32, p_d32, p_d64, p_t, p_prim, p_u, p_v),
                     (tri_vertices, tri_normals, tri_uvs, tri_geo_normal, tri_material, tri_area, tri_light_pdf,
                      materials, tex_data, tex_offset, tex_width, tex_height, emitter_tri, emitter_cdf,
                      env_params, env_texels, env_row_cdf, env_col_cdf, eps,
                      (grid_params, grid_cell_pmf, grid_cell_cdf, tri_group, tri_within, group_start, group_tri,
                       group_cdf)),
                     (record_mask, first_mask, max_vertex, first_lobe_mode, rr_start, sobol_vertices, class_keep),
                     weight,
                     (key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, acc,
                      prev_cell),
                     (ray_d64, hit_t, hit_prim, hit_u, hit_v),
                     (next_d64, next_o32, next_d32, next_alive, sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class))


SLOT_STRIDE = 64  # trace_paths' state slot of work item c is c * SLOT_STRIDE (one-byte flags: a cache line)


@njit(cache=True, error_model="numpy", _nrt=False)
def _trace_chunk(c, rtc_scene, rayhits, counts, primary_given, ray_o32, ray_d32, camera, primary, scene, params,
                 weight, state, hits, outs):
    """Work item ``c`` of :func:`trace_paths`: its range of paths, each to its end, its state in
    slot ``c * SLOT_STRIDE``."""
    key, throughput, label, emit_class, prev_pdf, prev_env_pdf, prev_delta, vertex, acc, prev_cell = state
    ray_d64, hit_t, hit_prim, hit_u, hit_v = hits
    next_d64, next_o32, next_d32, next_alive, sh_o32, sh_d32, sh_t, sh_has, nee_val, nee_class = outs
    eye, fwd, right, up, width, height, pixel, sample, seed, stream = camera
    src, p_o32, p_d32, p_d64, p_t, p_prim, p_u, p_v = primary
    _, _, _, _, _, sobol_vertices, _ = params  # shade_vertex unpacks the rest
    n = acc.shape[0]
    chunks = counts.shape[0]
    f, u, addr = rayhit_view(rayhits, c)
    r = spread_chunk(c, chunks)
    k = c * SLOT_STRIDE
    for pid in range(r * n // chunks, (r + 1) * n // chunks):
        # The path's state at its camera vertex.
        for j in range(3):
            throughput[k, j] = weight[pid, j]
        label[k] = CLASS_D
        emit_class[k] = CLASS_D
        prev_pdf[k] = 0.0
        prev_env_pdf[k] = 0.0
        prev_delta[k] = True
        prev_cell[k] = 0
        vertex[k] = 1
        for i in range(N_CLASSES):
            for j in range(3):
                acc[pid, i, j] = 0.0
        if primary_given:
            q = src[pid]
            key[k] = path_key(seed, stream, pixel[q], sample[q])
            for j in range(3):
                ray_o32[k, j] = p_o32[q, j]
                ray_d32[k, j] = p_d32[q, j]
                ray_d64[k, j] = p_d64[q, j]
            hit_t[k] = p_t[q]
            hit_prim[k] = p_prim[q]
            hit_u[k] = p_u[q]
            hit_v[k] = p_v[q]
        else:
            kp, dx, dy, dz = camera_ray(eye, fwd, right, up, width, height, pixel[pid], sample[pid], seed,
                                        stream, True, sobol_vertices > 0)
            key[k] = kp
            ray_d64[k, 0] = dx
            ray_d64[k, 1] = dy
            ray_d64[k, 2] = dz
            for j in range(3):
                ray_d32[k, j] = ray_d64[k, j]
                ray_o32[k, j] = eye[j]
        # The ray travels to Embree in these locals; intersect1 writes it into the RTCRayHit with
        # 16-byte stores (embree_native._store_ray), which Embree's 16-byte loads can forward.
        ox, oy, oz = ray_o32[k, 0], ray_o32[k, 1], ray_o32[k, 2]
        rx, ry, rz = ray_d32[k, 0], ray_d32[k, 1], ray_d32[k, 2]
        given = primary_given
        while True:
            if given:  # the camera ray's hit is already in hit_* (shared primary)
                given = False
            else:
                t, prim, bu, bv = intersect1(rtc_scene, f, u, addr, ox, oy, oz, rx, ry, rz)
                hit_t[k] = t
                hit_prim[k] = prim
                hit_u[k] = bu
                hit_v[k] = bv
                _count_hit(counts, c, label[k], emit_class[k], vertex[k], prim)
            shade_vertex(k, k, pid, scene, params, state, hits, outs)
            if sh_has[k]:
                cls = nee_class[k]
                counts[c, COUNT_TOTALS, 1] += 1
                counts[c, COUNT_RAYS, cls] += 1
                if not occluded1(rtc_scene, f, u, addr, sh_o32[k, 0], sh_o32[k, 1], sh_o32[k, 2],
                                 sh_d32[k, 0], sh_d32[k, 1], sh_d32[k, 2], sh_t[k]):
                    acc[pid, cls, 0] += nee_val[k, 0]
                    acc[pid, cls, 1] += nee_val[k, 1]
                    acc[pid, cls, 2] += nee_val[k, 2]
            if not next_alive[k]:
                break
            for j in range(3):  # the float32 ray stays in locals, for Embree alone
                ray_d64[k, j] = next_d64[k, j]
            ox, oy, oz = next_o32[k, 0], next_o32[k, 1], next_o32[k, 2]
            rx, ry, rz = next_d32[k, 0], next_d32[k, 1], next_d32[k, 2]


@njit(cache=True)
def compact_rays(active, next_alive, next_d64, next_o32, next_d32,
                 out_active, ray_d64, ray_o32, ray_d32):
    """Stage: keep the surviving paths, contiguous for embree. Returns their count."""
    n = 0
    for k in range(active.shape[0]):
        if next_alive[k]:
            out_active[n] = active[k]
            for c in range(3):
                ray_d64[n, c] = next_d64[k, c]
                ray_o32[n, c] = next_o32[k, c]
                ray_d32[n, c] = next_d32[k, c]
            n += 1
    return n


@njit(cache=True)
def compact_shadows(sh_has, sh_o32, sh_d32, sh_t, out_slot, out_o32, out_d32, out_t):
    """Stage: gather the pending shadow rays. Returns their count."""
    n = 0
    for k in range(sh_has.shape[0]):
        if sh_has[k]:
            out_slot[n] = k
            for c in range(3):
                out_o32[n, c] = sh_o32[k, c]
                out_d32[n, c] = sh_d32[k, c]
            out_t[n] = sh_t[k]
            n += 1
    return n


@njit(cache=True)
def resolve_shadows(slot, blocked, active, nee_val, nee_class, acc):
    """Stage: add the next-event contributions whose shadow ray reached the light."""
    for i in range(slot.shape[0]):
        if not blocked[i]:
            k = slot[i]
            pid = active[k]
            c = nee_class[k]
            acc[pid, c, 0] += nee_val[k, 0]
            acc[pid, c, 1] += nee_val[k, 1]
            acc[pid, c, 2] += nee_val[k, 2]


@njit(cache=True, inline="always")
def _sample_finite(acc, i, class_slot):
    """Whether every recorded class of path sample ``i`` is finite (else it is discarded whole)."""
    for c in range(N_CLASSES):
        if class_slot[c] >= 0:
            for ch in range(3):
                if not math.isfinite(acc[i, c, ch]):
                    return False
    return True


_FLUSH_PARTS = 4  # disjoint pixel ranges flushed in parallel (spread over the threads, as the paths)


@njit(cache=True, parallel=True)
def flush_paths(pixel, acc, class_slot, film_sum, film_sumsq, film_count):
    """Stage: add each finished path sample to its pixel, per class (float64).

    class_slot : (5,) int32, film slot of each class or -1 when not recorded.
    A sample with any non-finite value is discarded whole (counted as a zero
    sample, so the estimate stays consistent) and reported.  Returns the number discarded.
    The pixels are split into disjoint ranges flushed in parallel; each range takes its
    samples in batch order, so the sums are the same as a serial flush's.  The ranges go to
    the threads interleaved (``spread_chunk``): a batch of half an image's pixels (512x512)
    still keeps both threads busy.
    """
    n_pix = film_count.shape[1]
    discarded = np.zeros(_FLUSH_PARTS, np.int64)
    for part in prange(_FLUSH_PARTS):
        r = spread_chunk(part, _FLUSH_PARTS)
        lo = r * n_pix // _FLUSH_PARTS
        hi = (r + 1) * n_pix // _FLUSH_PARTS
        for i in range(pixel.shape[0]):
            p = pixel[i]
            if p < lo or p >= hi:
                continue
            finite = _sample_finite(acc, i, class_slot)
            if not finite:
                discarded[part] += 1
            for c in range(N_CLASSES):
                s = class_slot[c]
                if s < 0:
                    continue
                film_count[s, p] += 1
                if finite:
                    for ch in range(3):
                        x = acc[i, c, ch]
                        film_sum[s, p, ch] += x
                        film_sumsq[s, p, ch] += x * x
    return discarded.sum()


@njit(cache=True, parallel=True)
def flush_paths_weighted(pixel, acc, class_slot, class_weight, film_sum, film_sumsq, film_count,
                         film_wsum, film_w2sum):
    """:func:`flush_paths` for a weighted film: class c's sample x counts as w x with weight
    w = class_weight[c] (``tracer.film``); a discarded sample adds its weight but no value."""
    n_pix = film_count.shape[1]
    discarded = np.zeros(_FLUSH_PARTS, np.int64)
    for part in prange(_FLUSH_PARTS):
        r = spread_chunk(part, _FLUSH_PARTS)
        lo = r * n_pix // _FLUSH_PARTS
        hi = (r + 1) * n_pix // _FLUSH_PARTS
        for i in range(pixel.shape[0]):
            p = pixel[i]
            if p < lo or p >= hi:
                continue
            finite = _sample_finite(acc, i, class_slot)
            if not finite:
                discarded[part] += 1
            for c in range(N_CLASSES):
                s = class_slot[c]
                if s < 0:
                    continue
                w = class_weight[c]
                film_count[s, p] += 1
                film_wsum[s, p] += w
                film_w2sum[s, p] += w * w
                if finite:
                    for ch in range(3):
                        x = w * acc[i, c, ch]
                        film_sum[s, p, ch] += x
                        film_sumsq[s, p, ch] += x * x
    return discarded.sum()


@njit(cache=True, parallel=True)
def flush_replica(pixel, replica, acc, class_slot, class_weight, film_rsum, film_rwsum):
    """Stage (replicated films, ``tracer.film``): add the samples of replicate 0 (replica[i] == 0;
    1 is the other replicate, -1 a pixel that is not replicated) to the replicate sums, as
    the flush adds them to the film's: w x and w, a non-finite sample its weight alone."""
    n_pix = film_rwsum.shape[1]
    for part in prange(_FLUSH_PARTS):
        r = spread_chunk(part, _FLUSH_PARTS)
        lo = r * n_pix // _FLUSH_PARTS
        hi = (r + 1) * n_pix // _FLUSH_PARTS
        for i in range(pixel.shape[0]):
            p = pixel[i]
            if p < lo or p >= hi or replica[i] != 0:
                continue
            finite = _sample_finite(acc, i, class_slot)
            for c in range(N_CLASSES):
                s = class_slot[c]
                if s < 0:
                    continue
                w = class_weight[c]
                film_rwsum[s, p] += w
                if finite:
                    for ch in range(3):
                        film_rsum[s, p, ch] += w * acc[i, c, ch]
