"""The megakernel: each path followed to its end in one numba thread, Embree called ray by ray.

The same shading as the wavefront's (``tracer.shading.shade_vertex``), with no compaction
between bounces; ``tracer.integrator`` uses it whenever the native Embree library is found.
"""
import numpy as np
from numba import njit, prange

from .camera import camera_ray
from .embree_native import intersect1, occluded1, rayhit_view
from .path_classes import CLASS_D, CLASS_H, N_CLASSES
from .rng import path_key
from .shading import shade_vertex
from .work_split import spread_chunk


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
    of per-path state is far larger, and writing it slowed the loop); the stride keeps the
    slots of work items that run at once on other threads on other cache lines.  The kernel
    makes each path's key and camera ray (the same as ``camera.generate_camera_rays``).
    primary_given : path i instead starts from camera ray src[i] of ``p_*`` and its hit
    (shared by several estimators: not traced or counted again), for pixel[src[i]] and
    sample[src[i]], with its own key (``stream``).
    rayhits : ``embree_native.rayhit_buffers(chunks)``.
    counts : (chunks, 4, 5) int64, zeroed, one row block per work item (item c takes the
    contiguous paths r n / chunks .. (r + 1) n / chunks - 1, r = ``spread_chunk(c, chunks)``);
    rows as ``COUNT_*``.
    """
    for c in prange(counts.shape[0]):
        # numba types c as int64 when it types this function and as uint64 in the parallel
        # loop it then builds, and compiled _trace_chunk (the shading inlined) for each, twice
        # the compile.  uint64 is what ran; it keeps the slot indices unsigned (no
        # negative-index wraparound).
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
