"""The wavefront loop's stages as numba kernels, one stage over all active paths at a time.

``tracer.integrator`` runs them as a loop of named stages, as pbrt's wavefront integrator:
generate camera rays -> intersect -> shade (``shade``: emission, next-event estimation,
roulette, BSDF sampling) -> gather shadow rays (``compact_shadows``) -> occluded ->
``resolve_shadows`` -> ``compact_rays`` -> repeat; finally the film flush
(``tracer.film_kernels``).  The megakernel (``tracer.megakernel``) runs the same shading
path by path instead.
"""
from numba import njit, prange

from .shading import shade_vertex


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
