"""A world-space cache of indirect diffuse irradiance: a hash grid over numpy arrays.

Indirect diffuse light does not depend on the camera, so its samples can outlive a camera
move.  The cache keeps, per cell of a hashed grid, sums of irradiance samples E = (ID
radiance) / (diffuse albedo) in the weighted-film form of ``tracer.film``: S1 = sum w E,
S2 = sum (w E)^2 (RGB), Q1 = sum w, Q2 = sum w^2, the sample count and the frame that last
touched the cell.  A cell's mean S1 / Q1 and the variance of that mean (S2 - Q2 m^2) /
(Q1^2 - Q2) then read as a film pixel's do (NVIDIA SHaRC; Binder, Fricke and Keller 2019,
path space filtering).

**Cells.**  A sample at point p with pixel footprint f (the world size of a pixel at that
distance, ``tracer.projection.pixel_footprint``) falls in a cell of size base_size * 2^level
with level = round(log2(f * pixels_per_cell / base_size)): a cell spans about
``pixels_per_cell`` pixels wherever it is seen from.  The cell's integer coordinates are
floor((p - origin) / size + CELL_OFFSET), the offset a fixed irrational fraction of a cell per
axis, so that the walls and floors at round coordinates that scenes are full of do not lie on
cell boundaries (where round-off would scatter one plane over two layers of cells).  The
normal's class is its dominant axis and that component's sign (six classes): the two sides of a
surface always differ in it (the dominant component of -n is that of n, negated), and a flat
floor whose interpolated normals carry a round-off x or z component stays in one class, which
the normal's three sign bits would not.

**Keys.**  level (5 bits, LEVEL_MIN..LEVEL_MAX), normal class (3 bits) and the three
coordinates (18 bits each, two's complement offset) pack into a 64-bit key with bit 62 set,
so 0 marks an empty slot: distinct cells have distinct keys, and the table stores the key, so
cells whose hashes meet in the table index never alias.  A cell whose coordinates do not fit
in 18 bits at its level takes the next coarser level that fits (deterministic in position and
footprint, so inserts and lookups agree).  The table index is the key's splitmix64 finaliser
(``tracer.rng.mix64``) modulo the capacity, a power of two, with linear probing over at most
``max_probes`` slots: an insert that finds neither its cell nor a free slot there is dropped
and reported, never looped on.

**Inserting in parallel.**  numba has no atomic adds on the CPU, so a batch is sorted by key
(numpy's stable sort): each run of one key is one cell, and the runs add their samples in
parallel, each into its own slot, in the batch's order.  New cells claim their slots serially
(in the order their first samples come in the batch), which costs one probe sequence per
distinct cell of the batch, not per sample.  The result equals a serial insert of the batch
bit for bit, the slots included.

**Lookups** read the cell of a point moved in its tangent plane by a random offset of up to
half a cell each way (the jitter, from ``tracer.rng``; path space filtering): over the jitter
the expected value interpolates between neighbouring cells instead of stepping at their
boundaries, so the cell-size bias becomes noise.  A jittered point whose cell is empty falls
back to the point's own cell; ``coarser_levels`` lets a miss read coarser levels too.

**Bias.**  A cell's mean is the average of E over the cell's samples, so the cache is biased
by its cell size s: to first order the error at a point is grad E . (cell centre - p), of RMS
|grad E| s / sqrt(12) over a cell without jitter; with the jitter the expectation is a linear
interpolation of cell means, whose bias is second order, (s^2 / 8) * laplacian(E) on average
over a cell (tests/test_irradiance_cache.py measures both on a plane under a point lamp).

**Eviction.**  ``evict(older_than)`` frees the cells not touched since a frame (and rebuilds
the table, so that no probe sequence keeps a hole).  An insert that leaves the table fuller
than ``max_fill`` evicts the cells of the oldest frames until at most half of ``max_fill`` is
used (cells touched in the current frame are never evicted).

Device functions that take arrays skip numba's reference counting (``_nrt=False``,
docs/speed.md section 4).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .camera import CameraBasis
from .frame import make_frame
from .gbuffer import GBuffer
from .projection import pixel_footprint, pixel_points
from .rng import mix64, uniform_array

COORD_BITS = 18
COORD_HALF = 1 << (COORD_BITS - 1)
LEVEL_MIN = -24
LEVEL_MAX = 7
CELL_OFFSET = np.array([0.31830988618379067, 0.5772156649015329, 0.41421356237309515])  # 1/pi, Euler's gamma, sqrt 2 - 1
CACHE_JITTER_STREAM = 16  # the RNG stream of lookup jitter (the estimators use 1-6)

_U18 = np.uint64(18)
_U36 = np.uint64(36)
_U54 = np.uint64(54)
_U57 = np.uint64(57)
_OCCUPIED = np.uint64(1 << 62)
_NO_KEY = np.uint64(0)


@njit(cache=True)
def normal_class(nx, ny, nz):
    """0..5: twice the normal's dominant axis plus 1 where that component is negative; -1 for a
    zero or non-finite normal."""
    ax = abs(nx)
    ay = abs(ny)
    az = abs(nz)
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)) or ax + ay + az == 0.0:
        return -1
    if ax >= ay and ax >= az:
        return 1 if nx < 0.0 else 0
    if ay >= az:
        return 3 if ny < 0.0 else 2
    return 5 if nz < 0.0 else 4


@njit(cache=True)
def footprint_level(footprint, base_size, pixels_per_cell):
    """round(log2(footprint * pixels_per_cell / base_size)) clamped to the key's levels;
    LEVEL_MAX + 1 for a footprint that is not a positive finite number."""
    f = footprint * pixels_per_cell / base_size
    if not (f > 0.0 and math.isfinite(f)):
        return LEVEL_MAX + 1
    level = int(math.floor(math.log2(f) + 0.5))
    return min(max(level, LEVEL_MIN), LEVEL_MAX)


@njit(cache=True, _nrt=False)
def cell_key(x, y, z, cls, level, origin, base_size):
    """(key, level): the key of the cell of (x, y, z) with normal class ``cls`` at ``level``, or
    at the first coarser level whose coordinates fit; key 0 where none fits or the input is
    invalid (module docstring)."""
    if cls < 0:
        return _NO_KEY, level
    while level <= LEVEL_MAX:
        size = math.ldexp(base_size, level)
        vx = (x - origin[0]) / size + CELL_OFFSET[0]
        vy = (y - origin[1]) / size + CELL_OFFSET[1]
        vz = (z - origin[2]) / size + CELL_OFFSET[2]
        if (-COORD_HALF <= vx < COORD_HALF and -COORD_HALF <= vy < COORD_HALF
                and -COORD_HALF <= vz < COORD_HALF):
            ix = np.uint64(int(math.floor(vx)) + COORD_HALF)
            iy = np.uint64(int(math.floor(vy)) + COORD_HALF)
            iz = np.uint64(int(math.floor(vz)) + COORD_HALF)
            key = (_OCCUPIED | (np.uint64(level - LEVEL_MIN) << _U57) | (np.uint64(cls) << _U54)
                   | (iz << _U36) | (iy << _U18) | ix)
            return key, level
        level += 1
    return _NO_KEY, level


@njit(cache=True, _nrt=False)
def _find_slot(keys, key, max_probes):
    """Slot holding ``key``, or -(1 + first free slot on its probe sequence), or -(capacity + 1)
    when neither lies within ``max_probes`` slots."""
    mask = keys.shape[0] - 1
    i = np.int64(mix64(key) & np.uint64(mask))
    for _ in range(min(max_probes, keys.shape[0])):
        k = keys[i]
        if k == key:
            return i
        if k == _NO_KEY:
            return -(1 + i)
        i = (i + 1) & mask
    return -(keys.shape[0] + 1)


@njit(cache=True, _nrt=False)
def _sample_is_valid(values, weights, i):
    w = weights[i]
    if not (w > 0.0 and math.isfinite(w)):
        return False
    for c in range(3):
        if not math.isfinite(values[i, c]):
            return False
    return True


@njit(cache=True, parallel=True)
def _sample_keys(points, normals, footprints, values, weights, origin, base_size, pixels_per_cell, keys):
    """(n,) uint64 cell keys of the samples; 0 for a sample with a non-finite or invalid field."""
    for i in prange(points.shape[0]):
        keys[i] = _NO_KEY
        if not _sample_is_valid(values, weights, i):
            continue
        cls = normal_class(normals[i, 0], normals[i, 1], normals[i, 2])
        level = footprint_level(footprints[i], base_size, pixels_per_cell)
        if level > LEVEL_MAX:
            continue
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            continue
        keys[i] = cell_key(x, y, z, cls, level, origin, base_size)[0]


@njit(cache=True)
def _claim_slots(table_keys, run_keys, max_probes, run_slot):
    """Serially: each run's slot, its cell's if present, else a free one claimed for it; -1 where
    the probe sequence is full.  Returns the number of cells created."""
    created = 0
    for r in range(run_keys.shape[0]):
        s = _find_slot(table_keys, run_keys[r], max_probes)
        if s >= 0:
            run_slot[r] = s
        elif s >= -table_keys.shape[0]:
            slot = -s - 1
            table_keys[slot] = run_keys[r]
            run_slot[r] = slot
            created += 1
        else:
            run_slot[r] = -1
    return created


@njit(cache=True, parallel=True)
def _accumulate_runs(order, run_start, run_end, run_slot, values, weights, frame,
                     c_sum, c_sumsq, c_wsum, c_w2sum, c_count, c_stamp):
    """Each run (one cell) adds its samples, in batch order, to its own slot: no two runs share one."""
    for r in prange(run_start.shape[0]):
        slot = run_slot[r]
        if slot < 0:
            continue
        for j in range(run_start[r], run_end[r]):
            i = order[j]
            w = weights[i]
            c_wsum[slot] += w
            c_w2sum[slot] += w * w
            c_count[slot] += 1
            for c in range(3):
                x = w * values[i, c]
                c_sum[slot, c] += x
                c_sumsq[slot, c] += x * x
        c_stamp[slot] = frame


@njit(cache=True)
def _insert_serial(keys, values, weights, frame, table_keys, max_probes,
                   c_sum, c_sumsq, c_wsum, c_w2sum, c_count, c_stamp):
    """The reference a parallel insert must equal: one sample after another.  Returns the
    number of samples dropped for want of a slot."""
    dropped = 0
    for i in range(keys.shape[0]):
        key = keys[i]
        if key == _NO_KEY:
            continue
        s = _find_slot(table_keys, key, max_probes)
        if s < -table_keys.shape[0]:
            dropped += 1
            continue
        if s < 0:
            s = -s - 1
            table_keys[s] = key
        w = weights[i]
        c_wsum[s] += w
        c_w2sum[s] += w * w
        c_count[s] += 1
        for c in range(3):
            x = w * values[i, c]
            c_sum[s, c] += x
            c_sumsq[s, c] += x * x
        c_stamp[s] = frame
    return dropped


@njit(cache=True, _nrt=False)
def _cell_moments(c_sum, c_sumsq, c_wsum, c_w2sum, c_count, slot, c):
    """(mean, variance of the mean) of channel ``c`` of a cell, as ``tracer.film`` reads a pixel."""
    w1 = c_wsum[slot]
    if w1 <= 0.0:
        return 0.0, 0.0
    m = c_sum[slot, c] / w1
    if c_count[slot] < 2:
        return m, 0.0
    w2 = c_w2sum[slot]
    den = w1 * w1 - w2
    if den > 1e-12 * w1 * w1:
        return m, max((c_sumsq[slot, c] - w2 * m * m) / den, 0.0)
    return m, 0.0


@njit(cache=True, _nrt=False)
def _find_cell(table_keys, x, y, z, cls, level, coarser_levels, origin, base_size, max_probes):
    """Slot of the first filled cell of (x, y, z) from ``level`` up to ``coarser_levels`` coarser; -1 if none."""
    for extra in range(coarser_levels + 1):
        key, _ = cell_key(x, y, z, cls, level + extra, origin, base_size)
        if key == _NO_KEY:
            return -1
        s = _find_slot(table_keys, key, max_probes)
        if s >= 0:
            return s
    return -1


@njit(cache=True, parallel=True)
def _lookup(points, normals, footprints, jitter, use_jitter, coarser_levels, origin, base_size, pixels_per_cell,
            max_probes, table_keys, c_sum, c_sumsq, c_wsum, c_w2sum, c_count,
            mean, variance, count, n_eff, slot_out, fell_back):
    for i in prange(points.shape[0]):
        slot_out[i] = -1
        fell_back[i] = False
        count[i] = 0
        n_eff[i] = 0.0
        for c in range(3):
            mean[i, c] = 0.0
            variance[i, c] = 0.0
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        cls = normal_class(normals[i, 0], normals[i, 1], normals[i, 2])
        level = footprint_level(footprints[i], base_size, pixels_per_cell)
        if cls < 0 or level > LEVEL_MAX or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            continue
        s = -1
        if use_jitter:
            inv = 1.0 / math.sqrt(normals[i, 0] ** 2 + normals[i, 1] ** 2 + normals[i, 2] ** 2)
            t, b = make_frame((normals[i, 0] * inv, normals[i, 1] * inv, normals[i, 2] * inv))
            u = jitter[i, 0] - 0.5
            v = jitter[i, 1] - 0.5
            for extra in range(coarser_levels + 1):
                size = math.ldexp(base_size, level + extra)
                jx = x + size * (u * t[0] + v * b[0])
                jy = y + size * (u * t[1] + v * b[1])
                jz = z + size * (u * t[2] + v * b[2])
                s = _find_cell(table_keys, jx, jy, jz, cls, level + extra, 0, origin, base_size, max_probes)
                if s >= 0:
                    break
        if s < 0:
            s = _find_cell(table_keys, x, y, z, cls, level, coarser_levels, origin, base_size, max_probes)
            fell_back[i] = use_jitter and s >= 0
        if s < 0:
            continue
        slot_out[i] = s
        count[i] = c_count[s]
        w2 = c_w2sum[s]
        n_eff[i] = c_wsum[s] * c_wsum[s] / w2 if w2 > 0.0 else 0.0
        for c in range(3):
            m, var = _cell_moments(c_sum, c_sumsq, c_wsum, c_w2sum, c_count, s, c)
            mean[i, c] = m
            variance[i, c] = var


@njit(cache=True)
def _rebuild(keep, old_keys, o_sum, o_sumsq, o_wsum, o_w2sum, o_count, o_stamp, max_probes,
             keys, c_sum, c_sumsq, c_wsum, c_w2sum, c_count, c_stamp):
    """Re-insert the kept cells, slot by slot, into the empty arrays; returns the number of kept
    cells that found no slot (lost, counted as evicted)."""
    lost = 0
    for i in range(old_keys.shape[0]):
        if old_keys[i] == _NO_KEY or not keep[i]:
            continue
        s = _find_slot(keys, old_keys[i], max_probes)
        if s < -keys.shape[0]:
            lost += 1
            continue
        s = -s - 1
        keys[s] = old_keys[i]
        c_wsum[s] = o_wsum[i]
        c_w2sum[s] = o_w2sum[i]
        c_count[s] = o_count[i]
        c_stamp[s] = o_stamp[i]
        for c in range(3):
            c_sum[s, c] = o_sum[i, c]
            c_sumsq[s, c] = o_sumsq[i, c]
    return lost


class InsertReport(NamedTuple):
    """What an insert did: samples added, dropped for want of a slot, rejected (a non-finite or
    invalid point, normal, footprint, value or weight); cells created; cells evicted after it."""

    inserted: int
    dropped: int
    rejected: int
    cells_created: int
    evicted: int


class CacheLookup(NamedTuple):
    """Per query (n of them): mean (n, 3) float64 irradiance of the cell read (0 on a miss),
    variance (n, 3) float64 the variance of that mean (the cache's own noise), count (n,) int64
    its samples (0 on a miss), n_eff (n,) float64 its effective sample count Q1^2 / Q2
    (variance * n_eff is the spread of the cell's samples, noise and variation over the cell)."""

    mean: np.ndarray
    variance: np.ndarray
    count: np.ndarray
    n_eff: np.ndarray


def _rows(a, n: int, cols: int | None, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(a, np.float64)
    shape = (n,) if cols is None else (n, cols)
    if arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
    return arr


class IrradianceCache:
    """The hash grid (module docstring).

    capacity : slots, a power of two (at least 2)
    base_size : the cell size at level 0, in scene units; levels step by factors of 2 from it
    pixels_per_cell : the cell's size in pixel footprints (k in the level formula)
    origin : (3,) the grid's origin
    max_probes : the longest probe sequence an insert or lookup follows
    max_fill : the fill fraction past which an insert evicts the oldest cells
    """

    def __init__(self, capacity: int = 1 << 18, *, base_size: float = 1.0, pixels_per_cell: float = 8.0,
                 origin=(0.0, 0.0, 0.0), max_probes: int = 32, max_fill: float = 0.75):
        if not (isinstance(capacity, (int, np.integer)) and capacity >= 2 and capacity & (capacity - 1) == 0):
            raise ValueError(f"capacity must be a power of two >= 2, got {capacity!r}")
        for name, v in (("base_size", base_size), ("pixels_per_cell", pixels_per_cell)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not (isinstance(max_probes, (int, np.integer)) and max_probes >= 1):
            raise ValueError(f"max_probes must be an integer >= 1, got {max_probes!r}")
        if not 0.0 < max_fill <= 1.0:
            raise ValueError(f"max_fill must lie in (0, 1], got {max_fill!r}")
        self.origin = np.asarray(origin, np.float64).reshape(3)
        if not np.all(np.isfinite(self.origin)):
            raise ValueError(f"origin must be finite, got {origin!r}")
        self.capacity = int(capacity)
        self.base_size = float(base_size)
        self.pixels_per_cell = float(pixels_per_cell)
        self.max_probes = int(max_probes)
        self.max_fill = float(max_fill)
        self._allocate()
        self._reset_counters()

    def _allocate(self) -> None:
        c = self.capacity
        self.keys = np.zeros(c, np.uint64)
        self.sum = np.zeros((c, 3))
        self.sumsq = np.zeros((c, 3))
        self.wsum = np.zeros(c)
        self.w2sum = np.zeros(c)
        self.count = np.zeros(c, np.int64)
        self.stamp = np.zeros(c, np.int64)

    def _arrays(self):
        return self.sum, self.sumsq, self.wsum, self.w2sum, self.count, self.stamp

    def _reset_counters(self) -> None:
        self.inserted = self.dropped = self.rejected = self.evicted = 0
        self.hits = self.misses = self.fallbacks = 0

    # --- keys ---------------------------------------------------------------------------
    def keys_of(self, points, normals, footprints) -> np.ndarray:
        """(n,) uint64 cell keys of points (n, 3) with normals (n, 3) and footprints (n,); 0 where invalid."""
        pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        n = pts.shape[0]
        keys = np.empty(n, np.uint64)
        _sample_keys(pts, _rows(normals, n, 3, "normals"), _rows(footprints, n, None, "footprints"),
                     np.zeros((n, 3)), np.ones(n), self.origin, self.base_size, self.pixels_per_cell, keys)
        return keys

    def _batch(self, points, normals, footprints, values, weights):
        pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        n = pts.shape[0]
        w = np.ones(n) if weights is None else _rows(weights, n, None, "weights")
        batch = (pts, _rows(normals, n, 3, "normals"), _rows(footprints, n, None, "footprints"),
                 _rows(values, n, 3, "values"), w)
        keys = np.empty(n, np.uint64)
        _sample_keys(*batch, self.origin, self.base_size, self.pixels_per_cell, keys)
        return keys, batch[3], w

    # --- operations ---------------------------------------------------------------------
    def insert(self, points, normals, footprints, values, weights=None, frame: int = 0) -> InsertReport:
        """Add samples: points, normals (n, 3) float64, footprints (n,) pixel footprints there,
        values (n, 3) irradiance samples E, weights (n,) (default 1), all at ``frame``."""
        frame = int(frame)
        keys, values, w = self._batch(points, normals, footprints, values, weights)
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        first_valid = int(np.searchsorted(sorted_keys, np.uint64(1)))
        rejected = first_valid
        if first_valid == keys.size:
            self.rejected += rejected
            return InsertReport(0, 0, rejected, 0, 0)
        valid = sorted_keys[first_valid:]
        starts = np.concatenate(([0], np.flatnonzero(valid[1:] != valid[:-1]) + 1)) + first_valid
        ends = np.append(starts[1:], keys.size)
        claim_order = np.argsort(order[starts], kind="stable")  # cells in the order the batch first meets them
        slots_in_claim_order = np.empty(starts.size, np.int64)
        created = _claim_slots(self.keys, sorted_keys[starts[claim_order]], self.max_probes, slots_in_claim_order)
        run_slot = np.empty(starts.size, np.int64)
        run_slot[claim_order] = slots_in_claim_order
        _accumulate_runs(order, starts, ends, run_slot, values, w, frame, *self._arrays())
        dropped = int((ends - starts)[run_slot < 0].sum())
        inserted = keys.size - rejected - dropped
        self.inserted += inserted
        self.dropped += dropped
        self.rejected += rejected
        evicted = 0
        if self.cells > self.max_fill * self.capacity:
            evicted = self.evict_to(0.5 * self.max_fill, keep_frame=frame)
        return InsertReport(inserted, dropped, rejected, int(created), evicted)

    def insert_serial(self, points, normals, footprints, values, weights=None, frame: int = 0) -> int:
        """The same insert one sample after another (the reference of the parallel one, for tests);
        no eviction.  Returns the number of samples dropped."""
        keys, values, w = self._batch(points, normals, footprints, values, weights)
        return int(_insert_serial(keys, values, w, int(frame), self.keys, self.max_probes, *self._arrays()))

    def lookup(self, points, normals, footprints, jitter=None, *, coarser_levels: int = 0,
               frame: int | None = None) -> CacheLookup:
        """Read the cells of points, normals (n, 3) with footprints (n,).

        jitter : (n, 2) uniforms in [0, 1) (``lookup_jitter``) moving each point by up to half a
          cell each way in its tangent plane; None reads the point's own cell
        coarser_levels : on a miss, also read up to this many coarser levels
        frame : if given, the cells read are stamped as touched at this frame
        """
        pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        n = pts.shape[0]
        nrm = _rows(normals, n, 3, "normals")
        fp = _rows(footprints, n, None, "footprints")
        use_jitter = jitter is not None
        j = _rows(jitter, n, 2, "jitter") if use_jitter else np.zeros((1, 2))
        if use_jitter and not (np.all(j >= 0.0) and np.all(j <= 1.0)):
            raise ValueError("jitter must hold uniforms in [0, 1]")
        if not (isinstance(coarser_levels, (int, np.integer)) and coarser_levels >= 0):
            raise ValueError(f"coarser_levels must be an integer >= 0, got {coarser_levels!r}")
        out = CacheLookup(np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.int64), np.empty(n))
        slot = np.empty(n, np.int64)
        fell_back = np.empty(n, np.bool_)
        _lookup(pts, nrm, fp, j, use_jitter, int(coarser_levels), self.origin, self.base_size,
                self.pixels_per_cell, self.max_probes, self.keys, self.sum, self.sumsq, self.wsum, self.w2sum,
                self.count, *out, slot, fell_back)
        hit = slot >= 0
        if frame is not None:
            self.stamp[slot[hit]] = int(frame)
        self.hits = int(hit.sum())
        self.misses = n - self.hits
        self.fallbacks = int(fell_back.sum())
        return out

    def evict(self, older_than: int) -> int:
        """Free the cells last touched before frame ``older_than``; returns how many were freed."""
        return self._keep(self.stamp >= int(older_than))

    def evict_to(self, fill: float, keep_frame: int | None = None) -> int:
        """Free the cells of the oldest frames until at most ``fill`` of the slots are used (never
        those touched at ``keep_frame`` or later); returns how many were freed."""
        used = self.keys != 0
        stamps = np.sort(self.stamp[used])[::-1]  # newest first
        allowed = int(fill * self.capacity)
        if stamps.size <= allowed:
            return 0
        cutoff = int(stamps[allowed]) + 1  # keep stamps >= cutoff: at most ``allowed`` cells
        if keep_frame is not None:
            cutoff = min(cutoff, int(keep_frame))
        return self.evict(cutoff)

    def _keep(self, keep: np.ndarray) -> int:
        used = self.keys != 0
        freed = int((used & ~keep).sum())
        if freed == 0:
            return 0
        old = (self.keys, *self._arrays())
        self._allocate()
        lost = _rebuild(keep, *old, self.max_probes, self.keys, *self._arrays())
        self.evicted += freed + int(lost)
        return freed + int(lost)

    def clear(self) -> None:
        """Empty every cell and the statistics (a scene change)."""
        self._allocate()
        self._reset_counters()

    # --- statistics ---------------------------------------------------------------------
    @property
    def cells(self) -> int:
        return int(np.count_nonzero(self.keys))

    @property
    def memory_bytes(self) -> int:
        return int(self.keys.nbytes + sum(a.nbytes for a in self._arrays()))

    def statistics(self) -> dict:
        """Cells used, capacity, fill fraction, memory in bytes, the last lookup's hits, misses and
        jitter fallbacks, and the samples inserted, dropped, rejected and cells evicted so far."""
        cells = self.cells
        return {"cells": cells, "capacity": self.capacity, "fill": cells / self.capacity,
                "memory_bytes": self.memory_bytes, "hits": self.hits, "misses": self.misses,
                "fallbacks": self.fallbacks, "inserted": self.inserted, "dropped": self.dropped,
                "rejected": self.rejected, "evicted": self.evicted}

    def cell_moments(self, key: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(mean (3,), variance of the mean (3,), count) of the cell with ``key``; a KeyError if absent."""
        s = int(_find_slot(self.keys, np.uint64(key), self.max_probes))
        if s < 0:
            raise KeyError(f"no cell with key {key:#x}")
        w1, w2 = self.wsum[s], self.w2sum[s]
        m = self.sum[s] / w1
        den = w1 * w1 - w2
        var = np.maximum((self.sumsq[s] - w2 * m * m) / den, 0.0) if self.count[s] >= 2 and den > 1e-12 * w1 * w1 \
            else np.zeros(3)
        return m, var, int(self.count[s])


def lookup_jitter(seed: int, pixels: np.ndarray, sample: int) -> np.ndarray:
    """(n, 2) float64 uniforms for ``IrradianceCache.lookup``: a pure function of (seed, pixel,
    sample), from the project's counter-based RNG on its own stream."""
    pix = np.asarray(pixels, np.int64).reshape(-1)
    smp = np.full(pix.shape, int(sample), np.int64)
    return np.stack([uniform_array(seed, CACHE_JITTER_STREAM, pix, smp, d) for d in (0, 1)], axis=1)


def visible_points(camera: CameraBasis, gbuffer: GBuffer) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points (P, 3), normals (P, 3), footprints (P,), hit (P,) bool) of a G-buffer's visible
    points, the cache's queries (or insert positions) for a view; P = H * W, row-major."""
    points, _ = pixel_points(camera, gbuffer.depth)
    hit = (gbuffer.material_id.reshape(-1) >= 0) & np.isfinite(gbuffer.depth.reshape(-1))
    depth = np.where(hit, gbuffer.depth.reshape(-1), 0.0)
    return points, np.ascontiguousarray(gbuffer.normal.reshape(-1, 3), np.float64), pixel_footprint(camera, depth), hit
