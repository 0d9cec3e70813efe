"""The world-space irradiance cache (tracer/irradiance_cache.py): cells, keys, the table, its
statistics against numpy, a parallel insert against a serial one, and the cell-size bias on
an analytic case (a plane under a point lamp)."""
from __future__ import annotations

import numpy as np
import pytest

from tracer.irradiance_cache import (CELL_OFFSET, LEVEL_MIN, IrradianceCache, footprint_level, lookup_jitter,
                                     normal_class)
from tracer.rng import mix64

UP = np.array([0.0, 0.0, 1.0])


def _one(x, y, z=0.0):
    return np.array([[x, y, z]], float)


def _rows(v, n):
    return np.tile(np.asarray(v, float), (n, 1))


def _cache(capacity=1 << 10, **kw):
    """Cells of size 1 at footprint 1 (level 0)."""
    return IrradianceCache(capacity, base_size=1.0, pixels_per_cell=1.0, **kw)


def _boundary(axis, n=3, size=1.0):
    """World coordinate of the n-th cell boundary along ``axis`` at cell size ``size``."""
    return (n - CELL_OFFSET[axis]) * size


def test_nearby_points_share_a_cell_and_a_boundary_separates_them():
    c = _cache()
    b = _boundary(0)
    xs = [b - 0.9, b - 0.5, b - 1e-9, b + 1e-9, b + 0.5]
    pts = np.array([[x, 0.2, 0.0] for x in xs])
    keys = c.keys_of(pts, _rows(UP, 5), np.ones(5))
    assert keys[0] == keys[1] == keys[2]
    assert keys[3] == keys[4]
    assert keys[2] != keys[3]
    # y and z boundaries too
    for axis in (1, 2):
        p = np.zeros((2, 3))
        p[:, axis] = [_boundary(axis) - 1e-9, _boundary(axis) + 1e-9]
        k = c.keys_of(p, _rows(UP, 2), np.ones(2))
        assert k[0] != k[1]


def test_walls_at_round_coordinates_do_not_straddle_cells():
    """A floor at z = 0 whose points carry round-off stays in one layer of cells."""
    c = _cache()
    z = np.array([-1e-12, 0.0, 1e-12, -3e-16])
    pts = np.stack([np.full(4, 0.3), np.full(4, 0.3), z], axis=1)
    normals = np.array([[1e-13, 0.0, 1.0], [0.0, 0.0, 1.0], [-1e-13, 2e-13, 1.0], [0.0, -0.0, 1.0]])
    assert len(set(c.keys_of(pts, normals, np.ones(4)).tolist())) == 1


def test_opposite_normals_never_share_a_cell():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(2000, 3))
    n[np.arange(200), rng.integers(0, 3, 200)] = 0.0  # a zero component
    n[200:300] = [[1.0, 1.0, 0.0]] * 100  # ties between axes
    n[300:310] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [-0.0, 0.0, 1.0], [1.0, -1.0, 1.0]] * 2
    n /= np.linalg.norm(n, axis=1)[:, None]
    for v in n:
        assert normal_class(*v) != normal_class(*(-v))
    c = _cache()
    pts = rng.uniform(-5, 5, size=(n.shape[0], 3))
    assert np.all(c.keys_of(pts, n, np.ones(len(n))) != c.keys_of(pts, -n, np.ones(len(n))))
    # both sides of one wall, written and read at the same points
    p = _rows([0.3, 0.3, 0.0], 2)
    c.insert(p, np.array([UP, -UP]), np.ones(2), np.array([[1.0] * 3, [5.0] * 3]))
    assert c.lookup(p[:1], UP[None], np.ones(1)).mean[0, 0] == 1.0
    assert c.lookup(p[:1], -UP[None], np.ones(1)).mean[0, 0] == 5.0


def _cells_with_home(c, home, count):
    """``count`` distinct cells (centres, keys) whose table index before probing is ``home``."""
    found = []
    for i in range(4096):
        p = _one(i + 0.5 - CELL_OFFSET[0], 0.5 - CELL_OFFSET[1], 0.5 - CELL_OFFSET[2])
        k = c.keys_of(p, UP[None], np.ones(1))[0]
        if int(mix64(k)) & (c.capacity - 1) == home:
            found.append(p)
        if len(found) == count:
            return np.concatenate(found)
    raise AssertionError("no such cells")


def test_colliding_table_indices_keep_their_cells_apart():
    c = _cache(8, max_fill=1.0)
    pts = _cells_with_home(c, 5, 4)  # four cells, one home slot: probing wraps past the end
    values = np.arange(1.0, 5.0)[:, None] * np.ones(3)
    report = c.insert(pts, _rows(UP, 4), np.ones(4), values)
    assert (report.inserted, report.dropped, report.cells_created) == (4, 0, 4)
    assert sorted(np.flatnonzero(c.keys).tolist()) == [0, 5, 6, 7]
    got = c.lookup(pts, _rows(UP, 4), np.ones(4))
    assert np.array_equal(got.mean, values) and np.array_equal(got.count, np.ones(4, np.int64))
    # a fifth cell of that home, never inserted, is a miss (not aliased onto another's values)
    other = _cells_with_home(c, 5, 5)[4:]
    assert c.lookup(other, UP[None], np.ones(1)).count[0] == 0


def test_a_full_table_reports_what_it_dropped_and_eviction_frees_cells():
    c = _cache(4, max_fill=1.0)
    pts = np.array([[i + 0.5 - CELL_OFFSET[0], 0.1, 0.1] for i in range(6)])
    report = c.insert(np.repeat(pts, 2, axis=0), _rows(UP, 12), np.ones(12), np.ones((12, 3)), frame=1)
    assert (report.inserted, report.dropped, report.cells_created) == (8, 4, 4)
    assert c.cells == 4 and c.statistics()["fill"] == 1.0 and c.statistics()["dropped"] == 4
    again = c.insert(pts, _rows(UP, 6), np.ones(6), np.ones((6, 3)), frame=2)  # finds its cells, no free slot
    assert (again.inserted, again.dropped) == (4, 2)
    miss = c.lookup(_one(100.5, 0.1, 0.1), UP[None], np.ones(1))  # probes the whole full table, terminates
    assert miss.count[0] == 0 and c.misses == 1
    # the cells touched at frame 2 stay; those last touched at frame 1 go (none here: all four at 2)
    assert c.evict(2) == 0 and c.cells == 4
    assert c.evict(3) == 4 and c.cells == 0
    refill = c.insert(pts[4:], _rows(UP, 2), np.ones(2), np.full((2, 3), 7.0), frame=3)
    assert (refill.inserted, refill.dropped) == (2, 0)
    assert np.all(c.lookup(pts[4:], _rows(UP, 2), np.ones(2)).mean == 7.0)


def test_partial_eviction_keeps_the_others_readable():
    c = _cache(16, max_fill=1.0)
    pts = np.array([[i + 0.5 - CELL_OFFSET[0], 0.1, 0.1] for i in range(10)])
    for i, p in enumerate(pts):
        c.insert(p[None], UP[None], np.ones(1), np.full((1, 3), float(i)), frame=i)
    assert c.evict(5) == 5 and c.cells == 5 and c.statistics()["evicted"] == 5
    got = c.lookup(pts, _rows(UP, 10), np.ones(10))
    assert np.array_equal(got.count, np.array([0] * 5 + [1] * 5))
    assert np.array_equal(got.mean[5:, 0], np.arange(5.0, 10.0))


def test_a_lookup_with_a_frame_keeps_its_cells_from_eviction():
    c = _cache(16, max_fill=1.0)
    pts = np.array([[i + 0.5 - CELL_OFFSET[0], 0.1, 0.1] for i in range(4)])
    c.insert(pts, _rows(UP, 4), np.ones(4), np.ones((4, 3)), frame=1)
    c.lookup(pts[:2], _rows(UP, 2), np.ones(2))  # no frame: stamps unchanged
    c.lookup(pts[2:3], UP[None], np.ones(1), frame=9)
    assert c.evict(5) == 3
    assert np.array_equal(c.lookup(pts, _rows(UP, 4), np.ones(4)).count, [0, 0, 1, 0])


def test_an_insert_past_max_fill_evicts_the_oldest_frames():
    c = _cache(16, max_fill=0.5)  # past 8 cells, back to at most 4
    pts = np.array([[i + 0.5 - CELL_OFFSET[0], 0.1, 0.1] for i in range(9)])
    for i in range(8):
        assert c.insert(pts[i:i + 1], UP[None], np.ones(1), np.ones((1, 3)), frame=i).evicted == 0
    report = c.insert(pts[8:], UP[None], np.ones(1), np.ones((1, 3)), frame=8)
    assert report.evicted == 5 and c.cells == 4
    assert np.array_equal(c.lookup(pts, _rows(UP, 9), np.ones(9)).count, np.array([0] * 5 + [1] * 4))


def test_a_footprint_change_reads_another_level():
    c = _cache()
    p = _one(0.3, 0.3)
    c.insert(p, UP[None], np.ones(1), np.full((1, 3), 2.0))
    assert c.lookup(p, UP[None], np.array([1.2])).count[0] == 1  # rounds to the same level
    assert footprint_level(4.0, 1.0, 1.0) == 2
    coarse = c.lookup(p, UP[None], np.array([4.0]))
    assert coarse.count[0] == 0 and c.misses == 1
    fine = c.lookup(p, UP[None], np.array([0.25]))
    assert fine.count[0] == 0
    assert c.lookup(p, UP[None], np.array([0.25]), coarser_levels=1).count[0] == 0
    assert c.lookup(p, UP[None], np.array([0.25]), coarser_levels=2).mean[0, 0] == 2.0
    keys = c.keys_of(np.repeat(p, 2, 0), _rows(UP, 2), np.array([1.0, 4.0]))
    assert keys[0] != keys[1]


def test_points_far_from_the_origin_take_a_coarser_level_that_fits():
    c = _cache()
    far = _one(3e5, 0.0)  # beyond 2^17 cells of size 1
    c.insert(far, UP[None], np.ones(1), np.ones((1, 3)))
    assert c.cells == 1 and c.lookup(far, UP[None], np.ones(1)).count[0] == 1
    assert footprint_level(1e-30, 1.0, 1.0) == LEVEL_MIN


def test_cell_mean_and_variance_equal_numpys():
    rng = np.random.default_rng(11)
    x = rng.gamma(2.0, 1.5, size=(257, 3))
    w = rng.uniform(0.05, 1.0, size=257)
    pts = _rows([0.2, 0.7, 0.0], 257) + rng.uniform(-0.01, 0.01, (257, 3)) * [1, 1, 0]
    c = _cache()
    c.insert(pts, _rows(UP, 257), np.ones(257), x)
    got = c.lookup(pts[:1], UP[None], np.ones(1))
    assert got.count[0] == 257 and got.n_eff[0] == 257.0
    np.testing.assert_allclose(got.mean[0], x.mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(got.variance[0], x.var(axis=0, ddof=1) / 257, rtol=1e-11)
    cw = _cache()
    cw.insert(pts, _rows(UP, 257), np.ones(257), x, weights=w)
    got = cw.lookup(pts[:1], UP[None], np.ones(1))
    m = np.average(x, axis=0, weights=w)
    q1, q2 = w.sum(), (w * w).sum()
    var = ((w[:, None] * x) ** 2).sum(axis=0) - q2 * m * m
    np.testing.assert_allclose(got.mean[0], m, rtol=1e-13)
    np.testing.assert_allclose(got.variance[0], var / (q1 * q1 - q2), rtol=1e-11)
    np.testing.assert_allclose(got.n_eff[0], q1 * q1 / q2, rtol=1e-13)


def test_invalid_samples_are_rejected_and_reach_no_cell():
    c = _cache()
    pts = _rows([0.2, 0.2, 0.0], 6)
    pts[0, 0] = np.nan
    normals = _rows(UP, 6)
    normals[1] = 0.0
    fp = np.ones(6)
    fp[2] = 0.0
    values = np.ones((6, 3))
    values[3, 1] = np.inf
    w = np.ones(6)
    w[4] = -1.0
    report = c.insert(pts, normals, fp, values, weights=w)
    assert (report.inserted, report.rejected) == (1, 5)
    got = c.lookup(pts[5:], UP[None], np.ones(1))
    assert got.count[0] == 1 and np.all(np.isfinite(got.mean)) and np.all(np.isfinite(got.variance))
    assert c.lookup(pts[:1], UP[None], np.ones(1)).count[0] == 0


def test_parallel_insert_equals_a_serial_insert():
    rng = np.random.default_rng(5)
    n = 20000
    pts = rng.uniform(-6, 6, (n, 3))
    normals = rng.normal(size=(n, 3))
    fp = rng.choice([0.5, 1.0, 2.0], n)
    values = rng.gamma(1.0, 1.0, (n, 3))
    w = rng.uniform(0.1, 1.0, n)
    a = _cache(512, max_fill=1.0, max_probes=8)  # more cells than slots: collisions and drops
    b = _cache(512, max_fill=1.0, max_probes=8)
    dropped = 0
    for frame, part in enumerate(np.array_split(np.arange(n), 3)):
        r = a.insert(pts[part], normals[part], fp[part], values[part], weights=w[part], frame=frame)
        dropped += r.dropped
        assert r.dropped == b.insert_serial(pts[part], normals[part], fp[part], values[part], weights=w[part],
                                            frame=frame)
    assert dropped > 0 and a.cells > 400
    for name in ("keys", "sum", "sumsq", "wsum", "w2sum", "count", "stamp"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_statistics_and_clear():
    c = _cache(64)
    c.insert(np.array([[0.1, 0.1, 0.0], [5.1, 0.1, 0.0]]), _rows(UP, 2), np.ones(2), np.ones((2, 3)))
    c.lookup(np.array([[0.1, 0.1, 0.0], [9.1, 0.1, 0.0], [5.2, 0.2, 0.0]]), _rows(UP, 3), np.ones(3))
    s = c.statistics()
    assert (s["cells"], s["capacity"], s["hits"], s["misses"]) == (2, 64, 2, 1)
    assert s["fill"] == 2 / 64 and s["memory_bytes"] == 64 * (8 + 24 + 24 + 8 + 8 + 8 + 8)
    c.clear()
    assert c.cells == 0 and c.statistics()["inserted"] == 0
    assert c.lookup(np.array([[0.1, 0.1, 0.0]]), UP[None], np.ones(1)).count[0] == 0


def test_jitter_is_reproducible_uniform_and_stays_in_the_tangent_plane():
    j = lookup_jitter(7, np.arange(4096), 3)
    assert np.array_equal(j, lookup_jitter(7, np.arange(4096), 3))
    assert not np.array_equal(j, lookup_jitter(7, np.arange(4096), 4))
    assert j.min() >= 0.0 and j.max() < 1.0 and abs(j.mean() - 0.5) < 0.01
    # A floor query a quarter cell right of its cell's centre: the jitter reads the cell to the
    # right a quarter of the time, never the cell above (it moves in the tangent plane), and
    # falls back to its own cell where it lands in an empty one.
    c = _cache()
    x0, y0 = 0.5 - CELL_OFFSET[0], 0.5 - CELL_OFFSET[1]
    c.insert(_one(x0, y0, 0.0), UP[None], np.ones(1), np.full((1, 3), 1.0))
    c.insert(_one(x0 + 1.0, y0, 0.0), UP[None], np.ones(1), np.full((1, 3), 3.0))
    c.insert(_one(x0, y0, 1.0), UP[None], np.ones(1), np.full((1, 3), 9.0))  # the cell above, same class
    got = c.lookup(_rows([x0 + 0.25, y0, 0.0], 4096), _rows(UP, 4096), np.ones(4096), j)
    assert set(got.mean[:, 0].tolist()) == {1.0, 3.0} and c.hits == 4096
    assert abs(np.mean(got.mean[:, 0] == 3.0) - 0.25) < 0.03  # 4 standard errors
    assert c.fallbacks == 0  # x0 + 0.25 +- 0.5 in x, y0 +- 0.5 in y: never an empty cell


# --- the cell-size bias on an analytic case ------------------------------------------
H_LAMP = 1.0  # a unit point lamp at height 1 over the plane z = 0: E = h / (r^2 + h^2)^1.5


def _irradiance(x, y):
    return H_LAMP / (x * x + y * y + H_LAMP ** 2) ** 1.5


def _derivatives(x, y):
    """(E_x, E_y, E_xx, E_yy) of the lamp's irradiance."""
    r2 = x * x + y * y + H_LAMP ** 2
    ex = -3 * H_LAMP * x * r2 ** -2.5
    ey = -3 * H_LAMP * y * r2 ** -2.5
    exx = -3 * H_LAMP * r2 ** -2.5 + 15 * H_LAMP * x * x * r2 ** -3.5
    eyy = -3 * H_LAMP * r2 ** -2.5 + 15 * H_LAMP * y * y * r2 ** -3.5
    return ex, ey, exx, eyy


def _filled_plane(level, half=1.5, per_cell=8):
    """A cache of cell size 2^level over [-half, half]^2, each cell holding the exact irradiance at
    ``per_cell``^2 points at its sub-cell midpoints (its mean: the cell average, to O((s / m)^2))."""
    s = 2.0 ** level
    c = IrradianceCache(1 << 14, base_size=1.0, pixels_per_cell=1.0, max_fill=1.0)
    axes = []
    for a in (0, 1):
        first = np.floor(-half / s + CELL_OFFSET[a]) - CELL_OFFSET[a]
        cells = int(np.ceil(2 * half / s)) + 2
        axes.append(((first + np.arange(cells)[:, None] + (np.arange(per_cell) + 0.5) / per_cell) * s).ravel())
    gx, gy = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    e = _irradiance(pts[:, 0], pts[:, 1])
    report = c.insert(pts, _rows(UP, len(pts)), np.full(len(pts), s), np.repeat(e[:, None], 3, 1))
    assert report.dropped == 0
    return c, s


def _cell_fraction(v, s, axis):
    """t in [0, 1): where v lies between the centres of the cells around it, in cell sizes."""
    g = v / s + CELL_OFFSET[axis] - 0.5
    return g - np.floor(g)


def _jittered_expectation(c, q, s):
    """The exact expectation over the jitter of a lookup at each query: the jittered point
    crosses one cell boundary per axis, so four lookups weighted by the fractions of the
    jitter square on each side give it."""
    n = len(q)
    tx, ty = _cell_fraction(q[:, 0], s, 0), _cell_fraction(q[:, 1], s, 1)
    total = np.zeros(n)
    for left_x in (True, False):
        for left_y in (True, False):
            fx = (1 - tx) if left_x else tx  # the part of [x - s/2, x + s/2] below the boundary is 1 - t
            fy = (1 - ty) if left_y else ty
            ux = (1 - tx) / 2 if left_x else 1 - tx / 2
            uy = (1 - ty) / 2 if left_y else 1 - ty / 2
            got = c.lookup(q, _rows(UP, n), np.full(n, s), np.stack([ux, uy], 1))
            assert c.hits == n and c.fallbacks == 0
            total += fx * fy * got.mean[:, 0]
    return total


@pytest.fixture(scope="module")
def bias_by_cell_size():
    rng = np.random.default_rng(2)
    q = np.concatenate([rng.uniform(-1.0, 1.0, (3000, 2)), np.zeros((3000, 1))], axis=1)
    exact = _irradiance(q[:, 0], q[:, 1])
    ex, ey, exx, eyy = _derivatives(q[:, 0], q[:, 1])
    rows = {}
    for level in (-2, -3, -4):
        c, s = _filled_plane(level)
        nearest = c.lookup(q, _rows(UP, len(q)), np.full(len(q), s)).mean[:, 0] - exact
        jittered = _jittered_expectation(c, q, s) - exact
        tx, ty = _cell_fraction(q[:, 0], s, 0), _cell_fraction(q[:, 1], s, 1)
        predicted = s * s * (exx * (1 / 24 + tx * (1 - tx) / 2) + eyy * (1 / 24 + ty * (1 - ty) / 2))
        rows[s] = dict(nearest_rms=np.sqrt(np.mean(nearest ** 2)),
                       nearest_predicted=s * np.sqrt(np.mean(ex * ex + ey * ey) / 12),
                       jitter_rms=np.sqrt(np.mean(jittered ** 2)), jitter_predicted=predicted,
                       jitter_residual=np.sqrt(np.mean((jittered - predicted) ** 2)),
                       peak=_jittered_expectation(c, np.zeros((1, 3)), s)[0] / _irradiance(0.0, 0.0) - 1)
    return rows


def test_nearest_cell_error_is_first_order_in_the_cell_size(bias_by_cell_size):
    sizes = sorted(bias_by_cell_size)
    for s in sizes:
        r = bias_by_cell_size[s]
        assert 0.9 < r["nearest_rms"] / r["nearest_predicted"] < 1.1, (s, r)
    for a, b in zip(sizes, sizes[1:]):
        assert 1.8 < bias_by_cell_size[b]["nearest_rms"] / bias_by_cell_size[a]["nearest_rms"] < 2.2


def test_jittered_bias_is_second_order_and_as_predicted(bias_by_cell_size):
    sizes = sorted(bias_by_cell_size)
    for s in sizes:
        r = bias_by_cell_size[s]
        # the second-order prediction explains the bias up to third-order terms
        assert r["jitter_residual"] < 0.1 * r["jitter_rms"], (s, r)
        # at the lamp's foot E'' = -3 / h^4 per axis, E = 1 / h^2: relative bias -6 (s/h)^2 (1/24 + t(1-t)/2)
        t = _cell_fraction(np.zeros(1), s, 0)[0], _cell_fraction(np.zeros(1), s, 1)[0]
        foot = -3 * s * s * sum(1 / 24 + u * (1 - u) / 2 for u in t)
        assert abs(r["peak"] - foot) < 0.1 * abs(foot), (s, r["peak"], foot)
    for a, b in zip(sizes, sizes[1:]):
        assert 3.6 < bias_by_cell_size[b]["jitter_rms"] / bias_by_cell_size[a]["jitter_rms"] < 4.4
