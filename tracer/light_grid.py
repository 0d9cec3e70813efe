"""Spatial light selection: a grid over the scene whose cells know which lights reach them.

The scene-wide light pmf (half by power, half uniform) spends most next-event samples of a
room on its brightest emitter even where that emitter is hidden, as the kitchen's sun outside
the window is from most of the room (docs/design.md, section 2, "Spatial light selection").
Here the emitters are put in groups (one per lamp: a connected piece of emissive surface),
a pilot pass estimates at points spread over the surfaces how much unoccluded light each
group sends into each grid cell, and next-event estimation at a point picks a group from
its cell's pmf, then a triangle of that group by the scene-wide pmf restricted to it:

    p(tri | cell) = q_cell(group(tri)) * p_scene(tri) / p_scene(group(tri)),
    q_cell(g) = d p_scene(g) + (1 - d) L_cell(g) / sum_g' L_cell(g'),   d = DEFENSIVE.

The defensive share d keeps every light that the scene pmf can pick pickable everywhere, so
the estimator stays unbiased whatever the pilot saw (and the variance grows at most 1 / d
times where the pilot is wrong); MIS weights of BSDF-sampled hits on an emitter use the pmf of
the cell of the vertex that sampled the direction, so both strategies agree on it.
A scene with one group gets no grid (``LightGrid.on`` False): nothing changes for it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metric.colour import LUMINANCE_709

from . import lobes as L

MAX_GROUPS = 32
MAX_CELLS_PER_AXIS = 16
PILOT_POINTS = 1 << 15
PILOT_SAMPLES_PER_GROUP = 2
PILOT_RAYS = 1 << 19  # at most this many shadow rays: fewer points when there are many lamps
PARAMS = 10  # lo (3), 1 / cell size (3), cells per axis (3), on
DEFENSIVE = 0.2  # share of the scene-wide pmf in every cell


@dataclass
class LightGrid:
    params: np.ndarray  # (10,) float64: lo, inverse cell size, cells per axis, on (1.0 or 0.0)
    cell_pmf: np.ndarray  # (C, G) float64: q_cell(g)
    cell_cdf: np.ndarray  # (C, G) float64: its running sum (last column 1)
    tri_group: np.ndarray  # (T,) int32: group of each emissive triangle, -1 for the others
    tri_within: np.ndarray  # (T,) float64: p_scene(tri) / p_scene(group(tri))
    group_start: np.ndarray  # (G + 1,) int64: each group's range in group_tri
    group_tri: np.ndarray  # (E,) int32: emissive triangles, group by group
    group_cdf: np.ndarray  # (E,) float64: running sum of tri_within inside each group (1 at its end)
    pilot_seconds: float = 0.0

    @property
    def on(self) -> bool:
        return bool(self.params[9] > 0.5)

    def kernel_arrays(self) -> tuple:
        return (self.params, self.cell_pmf, self.cell_cdf, self.tri_group, self.tri_within,
                self.group_start, self.group_tri, self.group_cdf)


def disabled(triangles: int) -> LightGrid:
    """A grid that is off: the kernels use the scene-wide pmf."""
    params = np.zeros(PARAMS)
    params[6:9] = 1.0
    return LightGrid(params, np.ones((1, 1)), np.ones((1, 1)), np.full(triangles, -1, np.int32),
                     np.zeros(triangles), np.zeros(2, np.int64), np.zeros(0, np.int32), np.zeros(0))


def emitter_groups(scene) -> np.ndarray:
    """(E,) int group of each emitter of ``scene.emitter_tri``, numbered 0..G-1: the connected
    pieces of emissive surface (triangles sharing a corner) of one material, so each lamp is
    a group; where that gives more than MAX_GROUPS, one group per emissive material."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tris = scene.emitter_tri
    mats = scene.tri_material[tris]
    corners = np.round(scene.tri_vertices[tris].reshape(-1, 3) / (4.0 * scene.epsilon)).astype(np.int64)
    _, corner_id = np.unique(corners, axis=0, return_inverse=True)
    corner_id = corner_id.reshape(-1)
    n = tris.size
    # Triangle i is linked to corner node n + c; pieces are the components of that graph.
    rows = np.repeat(np.arange(n), 3)
    graph = coo_matrix((np.ones(rows.size), (rows, n + corner_id)), shape=(n + corner_id.max() + 1,) * 2)
    _, comp = connected_components(graph, directed=False)
    _, groups = np.unique(mats.astype(np.int64) * (n + 1) + comp[:n], return_inverse=True)
    if groups.max(initial=0) + 1 > MAX_GROUPS:
        _, groups = np.unique(mats, return_inverse=True)
    return groups.reshape(-1).astype(np.int64)


def build(scene, *, seed: int = 12345) -> LightGrid:
    """The light grid of ``scene`` (off where it has fewer than two groups, or too many)."""
    import time

    t0 = time.perf_counter()
    n_tri = scene.triangle_count
    tris = scene.emitter_tri
    if tris.size < 2:
        return disabled(n_tri)
    groups = emitter_groups(scene)
    n_groups = int(groups.max()) + 1
    if n_groups < 2 or n_groups > MAX_GROUPS:
        return disabled(n_tri)
    p_scene = np.diff(np.concatenate([[0.0], scene.emitter_cdf]))
    p_group = np.bincount(groups, weights=p_scene, minlength=n_groups)
    order = np.argsort(groups, kind="stable")
    group_tri = tris[order].astype(np.int32)
    group_start = np.concatenate([[0], np.cumsum(np.bincount(groups, minlength=n_groups))]).astype(np.int64)
    within = p_scene / p_group[groups]
    group_cdf = np.zeros(tris.size)
    for g in range(n_groups):
        a, b = group_start[g], group_start[g + 1]
        c = np.cumsum(within[order][a:b])
        group_cdf[a:b] = c / c[-1]
    tri_group = np.full(n_tri, -1, np.int32)
    tri_group[tris] = groups
    tri_within = np.zeros(n_tri)
    tri_within[tris] = within

    pts = scene.tri_vertices.reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ext = np.maximum(hi - lo, 1e-9)
    dims = np.clip(np.round(MAX_CELLS_PER_AXIS * ext / ext.max()), 1, MAX_CELLS_PER_AXIS).astype(np.int64)
    inv = dims / ext
    received = _pilot(scene, groups, group_start, group_tri, group_cdf, lo, inv, dims, seed)
    total = received.sum(axis=1, keepdims=True)
    learned = np.where(total > 0, received / np.where(total > 0, total, 1.0), p_group[None, :])
    cell_pmf = DEFENSIVE * p_group[None, :] + (1.0 - DEFENSIVE) * learned
    cell_pmf /= cell_pmf.sum(axis=1, keepdims=True)
    cell_cdf = np.cumsum(cell_pmf, axis=1)
    cell_cdf[:, -1] = 1.0
    params = np.concatenate([lo, inv, dims.astype(np.float64), [1.0]])
    return LightGrid(params, cell_pmf, cell_cdf, tri_group, tri_within, group_start, group_tri, group_cdf,
                     time.perf_counter() - t0)


def _pilot(scene, groups, group_start, group_tri, group_cdf, lo, inv, dims, seed) -> np.ndarray:
    """(cells, groups) mean unoccluded irradiance-like contribution of each group at surface
    points in each cell (points uniform over the surface area, both sides of a surface; a
    Lambertian receiver, so the BSDF is left out; at most PILOT_RAYS shadow rays)."""
    rng = np.random.default_rng(seed)
    n_groups = group_start.size - 1
    n_cells = int(np.prod(dims))
    area = scene.tri_area
    cdf = np.cumsum(area)
    points = min(PILOT_POINTS, PILOT_RAYS // (PILOT_SAMPLES_PER_GROUP * n_groups))
    t = np.minimum(np.searchsorted(cdf, rng.random(points) * cdf[-1], side="right"), area.size - 1)
    p = _uniform_on_triangles(scene.tri_vertices[t], rng)
    ng = scene.tri_geo_normal[t]
    cell = _cells(p, lo, inv, dims)
    sums = np.zeros((n_cells, n_groups))
    eps = scene.epsilon
    for g in range(n_groups):
        a, b = group_start[g], group_start[g + 1]
        for _ in range(PILOT_SAMPLES_PER_GROUP):
            j = a + np.minimum(np.searchsorted(group_cdf[a:b], rng.random(p.shape[0]), side="right"), b - a - 1)
            lt = group_tri[j]
            q = _uniform_on_triangles(scene.tri_vertices[lt], rng)
            pdf_tri = np.diff(np.concatenate([[0.0], group_cdf[a:b]]))[j - a] / area[lt]
            d = q - p
            d2 = np.einsum("ij,ij->i", d, d)
            dist = np.sqrt(d2)
            ok = dist > 0
            w = d / np.where(ok, dist, 1.0)[:, None]
            mat = scene.tri_material[lt]
            cos_l = -np.einsum("ij,ij->i", scene.tri_geo_normal[lt], w)
            two = scene.materials[mat, L.TWO_SIDED_EMIT] > 0.5
            cos_l = np.where(two, np.abs(cos_l), cos_l)
            cos_r = np.einsum("ij,ij->i", ng, w)
            emit = scene.materials[mat, L.EMIT:L.EMIT + 3] @ LUMINANCE_709
            value = np.where(ok & (cos_l > 0), emit * np.abs(cos_r) * cos_l / np.maximum(d2, 1e-300) / pdf_tri, 0.0)
            test = value > 0
            if test.any():
                side = np.sign(cos_r[test])[:, None]
                origin = (p[test] + side * eps * ng[test]).astype(np.float32)
                tmax = (dist[test] - 4.0 * eps).astype(np.float32)
                blocked = np.zeros(int(test.sum()), np.bool_)
                ok_t = tmax > 0
                scene.bvh.occluded(np.ascontiguousarray(origin), np.ascontiguousarray(w[test].astype(np.float32)),
                                   np.ascontiguousarray(np.maximum(tmax, 1e-6)), blocked)
                vis = np.zeros(p.shape[0], np.bool_)
                vis[np.flatnonzero(test)] = ~blocked & ok_t
                value = np.where(vis, value, 0.0)
            sums[:, g] += np.bincount(cell, weights=value, minlength=n_cells) / PILOT_SAMPLES_PER_GROUP
    counts = np.bincount(cell, minlength=n_cells).astype(np.float64)
    return sums / np.maximum(counts, 1.0)[:, None]


def _uniform_on_triangles(corners: np.ndarray, rng) -> np.ndarray:
    u, v = rng.random(corners.shape[0]), rng.random(corners.shape[0])
    s = np.sqrt(u)
    return ((1 - s)[:, None] * corners[:, 0] + (s * (1 - v))[:, None] * corners[:, 1]
            + (s * v)[:, None] * corners[:, 2])


def _cells(p: np.ndarray, lo, inv, dims) -> np.ndarray:
    """Flat cell index of points (the kernels' ``grid_cell``)."""
    ijk = np.clip(np.floor((p - lo) * inv).astype(np.int64), 0, dims - 1)
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
