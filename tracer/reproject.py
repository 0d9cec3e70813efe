"""Per-pixel history carried from one view to the next through the G-buffers.

**The map** (:func:`reproject`).  Each new pixel's first-hit point (its pixel-centre ray and
G-buffer depth, ``tracer.projection.pixel_points``) is projected by the previous camera
(``tracer.projection``, the exact inverse of ``tracer.camera``).  The previous pixel that
contains the projection, the *source*, decides whether the point was seen there:

- ``OUT_OF_FRAME``: behind the previous camera or outside its frame;
- ``MATERIAL``: another material id there (a surface against the background included);
- ``HIDDEN``: the point lies off the source's surface by more than ``plane_tolerance`` times
  its distance from the previous eye, measured along the source's normal (the source's own
  point and normal define its plane).  A plain depth comparison would reject slanted surfaces,
  whose depths change by up to a footprint over the cosine from one pixel to the next; their
  plane still holds the point.  This is the disocclusion test;
- ``NORMAL``: the normals differ by more than ``normal_cos`` (cosine of the angle); the
  G-buffer's normals face their camera, so the other side of a thin surface is rejected too.

A pixel that sees the background (no hit) is mapped by its direction alone (a point at
infinity) and kept where the source sees the background as well.

Resampling is **bilinear** between the four previous pixel centres around the projection,
each of them held to the same tests as the source (a tap across a depth edge or on another
material is left out, SVGF's per-tap rule) and the weights of those kept renormalised.
Bilinear rather than nearest: under sub-pixel motion, the common case while flying slowly,
nearest snaps each point by up to half a pixel, duplicates some previous pixels and drops
others (stair steps along moving edges); bilinear moves the history by the true offset and
is still an exact weighted film (below).  Its cost is a blur of at most one pixel per move,
which fresh samples dilute once the camera stops; at a still camera the map is the identity
exactly (weights under ``WEIGHT_SNAP`` are left out, so a projection that round-off moves
by 1e-12 px still takes its own pixel alone).

**Carrying films** (:func:`carry_film`).  Through the map, every film sum of ``tracer.film``
(S1 = sum w x, S2 = sum (w x)^2, Q1 = sum w, Q2 = sum w^2, the count) of a new pixel is the
b-weighted sum of its taps' sums, S' = sum_k b_k S_k (the count rounded up to a whole
number): the expected film of taking one tap's samples, tap k with probability b_k (SVGF
resamples its moments the same way).  It reads as a film: its mean is the taps' mixture
sum b_k S1_k / sum b_k Q1_k, and its variance of the mean about one tap's, not the less that
averaging up to four pixels would give, plus the spread between the taps' means where their
pixels share one ratio Q2 / Q1 (as the session's do, whose weights are set per frame):
conservative.  Scaling the squares by b_k^2 instead, as for samples reweighted by b_k, reads
the averaging's smaller variance but turns negative (clamped to 0) where neighbouring taps'
means differ: a carried edge would read as noise-free.

A *history factor* h in [0, 1] per slot and pixel then shortens the history: the carried
samples count as a fraction h of themselves.  The mean is unchanged, the weights Q1, Q2 and
the count are scaled by h (the count rounded up), and S2 is set so that the variance of the
mean reads exactly 1/h times the unscaled one (h = 0.5 doubles it); at a replicated pixel
the two replicate means are moved apart from the mean by 1/sqrt(h) for the same reading.
A history that would be worth at most one sample (h Q1^2 / Q2 <= 1, where the film could not
estimate a variance and would read 0) is dropped, as is h = 0.

Replicated films: a new pixel that the destination replicates takes only taps that the
source replicated too (their replicate-0 sums are mixed like the others).  Where its source
pixel was not replicated it takes every tap, as any other pixel, and its two replicates are
made up: half the weight each, their means the carried mean plus and minus the carried
standard error, so that the replicated variance estimate reads the carried (sample-variance)
one.  Dropping such histories instead would leave the replicated pixels, which are a fixed
subset of pixel indices, to start afresh at every move: a quarter of the pixels at 256x256.

``_tap_status`` only reads its arrays, so it is inlined (as ``tracer.projection``'s functions).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .camera import CameraBasis
from .film import Film
from .gbuffer import GBuffer
from .projection import pixel_centre_direction, project_direction

KEPT = 0
OUT_OF_FRAME = 1
HIDDEN = 2
NORMAL = 3
MATERIAL = 4
STATUS_NAMES = ("kept", "out of frame", "hidden", "normal", "material")

WEIGHT_SNAP = 1e-3  # bilinear weights below this are left out (a still camera maps exactly)
TAPS = 4
MIN_CARRIED_SAMPLES = 1.0  # a scaled history must be worth more than this many samples


class Reprojection(NamedTuple):
    """Where each new pixel's history comes from (new view of W x H pixels, P = W * H).

    source : (P,) int64 the previous pixel containing the projection, -1 where rejected
    taps : (P, 4) int64 previous pixels of the bilinear taps (row-major), -1 for a tap left out
    weights : (P, 4) float64 their weights, summing to 1 where the pixel is kept (0 elsewhere)
    position : (P, 2) float64 the projection (fx, fy) in previous pixels, -1 where behind that camera
    status : (P,) int8 ``KEPT`` or the reason for the rejection (module docstring)
    width, height : the new view's size;  prev_width, prev_height : the previous view's
    """

    source: np.ndarray
    taps: np.ndarray
    weights: np.ndarray
    position: np.ndarray
    status: np.ndarray
    width: int
    height: int
    prev_width: int
    prev_height: int

    def kept(self) -> np.ndarray:
        """(H, W) bool: the new pixels that keep a history."""
        return (self.status == KEPT).reshape(self.height, self.width)


@njit(cache=True, _nrt=False, inline="always")
def _tap_status(q, x, y, z, background, dist, nx, ny, nz, material,
                eye, fwd, right, up, width, depth, normal, mat, plane_tolerance, normal_cos):
    """Whether previous pixel ``q`` saw the new pixel's point (x, y, z) (or background)."""
    if mat[q] != material:
        return MATERIAL
    if background:
        return KEPT
    dx, dy, dz = pixel_centre_direction(fwd, right, up, width, depth.shape[0] // width, q)
    t = depth[q]
    off = ((x - eye[0] - t * dx) * normal[q, 0] + (y - eye[1] - t * dy) * normal[q, 1]
           + (z - eye[2] - t * dz) * normal[q, 2])
    if not abs(off) <= plane_tolerance * dist:
        return HIDDEN
    if not nx * normal[q, 0] + ny * normal[q, 1] + nz * normal[q, 2] >= normal_cos:
        return NORMAL
    return KEPT


@njit(cache=True, parallel=True)
def _reproject(eye0, fwd0, right0, up0, width0, height0, depth0, normal0, mat0,
               eye1, fwd1, right1, up1, width1, depth1, normal1, mat1,
               plane_tolerance, normal_cos, source, taps, weights, position, status):
    """The map of :func:`reproject`; previous-view arrays end in 0, new-view arrays in 1
    (depth (P,), normal (P, 3), mat (P,) int32); outputs as ``Reprojection``."""
    for p in prange(depth1.shape[0]):
        source[p] = -1
        for k in range(TAPS):
            taps[p, k] = -1
            weights[p, k] = 0.0
        dx, dy, dz = pixel_centre_direction(fwd1, right1, up1, width1, depth1.shape[0] // width1, p)
        material = mat1[p]
        background = material < 0 or not math.isfinite(depth1[p])
        if background:
            material = -1
            x, y, z, dist = 0.0, 0.0, 0.0, 0.0
            fx, fy, front = project_direction(fwd0, right0, up0, width0, height0, dx, dy, dz)
        else:
            t = depth1[p]
            x = eye1[0] + t * dx
            y = eye1[1] + t * dy
            z = eye1[2] + t * dz
            ex = x - eye0[0]
            ey = y - eye0[1]
            ez = z - eye0[2]
            dist = math.sqrt(ex * ex + ey * ey + ez * ez)
            fx, fy, front = project_direction(fwd0, right0, up0, width0, height0, ex, ey, ez)
        position[p, 0] = fx
        position[p, 1] = fy
        if not (front and 0.0 <= fx < width0 and 0.0 <= fy < height0):
            status[p] = OUT_OF_FRAME
            continue
        nx, ny, nz = normal1[p, 0], normal1[p, 1], normal1[p, 2]
        c = int(fy) * width0 + int(fx)
        s = _tap_status(c, x, y, z, background, dist, nx, ny, nz, material,
                        eye0, fwd0, right0, up0, width0, depth0, normal0, mat0, plane_tolerance, normal_cos)
        status[p] = s
        if s != KEPT:
            continue
        source[p] = c
        gx = fx - 0.5
        gy = fy - 0.5
        x0 = int(math.floor(gx))
        y0 = int(math.floor(gy))
        tx = gx - x0
        ty = gy - y0
        total = 0.0
        for k in range(TAPS):
            qx = x0 + (k & 1)
            qy = y0 + (k >> 1)
            b = (tx if k & 1 else 1.0 - tx) * (ty if k >> 1 else 1.0 - ty)
            if b < WEIGHT_SNAP or qx < 0 or qx >= width0 or qy < 0 or qy >= height0:
                continue
            q = qy * width0 + qx
            if q != c and _tap_status(q, x, y, z, background, dist, nx, ny, nz, material, eye0, fwd0, right0,
                                      up0, width0, depth0, normal0, mat0, plane_tolerance,
                                      normal_cos) != KEPT:
                continue
            taps[p, k] = q
            weights[p, k] = b
            total += b
        for k in range(TAPS):
            if taps[p, k] >= 0:
                weights[p, k] = weights[p, k] / total


def _gbuffer_arrays(gbuffer: GBuffer, camera: CameraBasis, which: str):
    shape = (camera.height, camera.width)
    if gbuffer.depth.shape != shape or gbuffer.normal.shape != shape + (3,) or gbuffer.material_id.shape != shape:
        raise ValueError(f"{which} G-buffer is {gbuffer.depth.shape[::-1]}, its camera {camera.width}x{camera.height}")
    return (np.ascontiguousarray(gbuffer.depth, np.float64).reshape(-1),
            np.ascontiguousarray(gbuffer.normal, np.float64).reshape(-1, 3),
            np.ascontiguousarray(gbuffer.material_id, np.int32).reshape(-1))


def reproject(prev_camera: CameraBasis, prev_gbuffer: GBuffer, camera: CameraBasis, gbuffer: GBuffer, *,
              plane_tolerance: float = 0.01, normal_cos: float = 0.9) -> Reprojection:
    """The map from the new view (``camera``, ``gbuffer``) to the previous one (module docstring).

    plane_tolerance : how far off the previous pixel's surface a point may lie, relative to
      its distance from the previous eye (default 1 %)
    normal_cos : the least cosine between the new and the previous normal (default 0.9, 26 degrees)
    """
    if not (math.isfinite(plane_tolerance) and plane_tolerance >= 0.0):
        raise ValueError(f"plane_tolerance must be a finite number >= 0, got {plane_tolerance!r}")
    if not (math.isfinite(normal_cos) and -1.0 <= normal_cos <= 1.0):
        raise ValueError(f"normal_cos must lie in [-1, 1], got {normal_cos!r}")
    d0, n0, m0 = _gbuffer_arrays(prev_gbuffer, prev_camera, "previous")
    d1, n1, m1 = _gbuffer_arrays(gbuffer, camera, "new")
    p = d1.size
    out = Reprojection(np.empty(p, np.int64), np.empty((p, TAPS), np.int64), np.empty((p, TAPS)),
                       np.empty((p, 2)), np.empty(p, np.int8), camera.width, camera.height,
                       prev_camera.width, prev_camera.height)
    _reproject(prev_camera.eye, prev_camera.forward, prev_camera.right, prev_camera.up, prev_camera.width,
               prev_camera.height, d0, n0, m0, camera.eye, camera.forward, camera.right, camera.up,
               camera.width, d1, n1, m1, float(plane_tolerance), float(normal_cos),
               out.source, out.taps, out.weights, out.position, out.status)
    return out


@njit(cache=True)
def _variance_of_mean(s1, s2, q1, q2, n):
    """The film's variance of the mean from one pixel's sums (``tracer.film._mean_var``)."""
    if q1 <= 0.0 or n < 2:
        return 0.0
    m = s1 / q1
    den = q1 * q1 - q2
    if den > 1e-12 * q1 * q1:
        return max((s2 - q2 * m * m) / den, 0.0)
    return 0.0


@njit(cache=True)
def _whole_samples(x):
    """A carried sample count rounded up (within round-off of a whole number, that number)."""
    return int(math.ceil(x - 1e-9 * x))


@njit(cache=True, _nrt=False, inline="always")
def _clear_sums(out_sum, out_sumsq, out_rsum, need_rep, s, p):
    """Zero the value sums of slot s, pixel p (a history left out after its taps were summed)."""
    for c in range(3):
        out_sum[s, p, c] = 0.0
        out_sumsq[s, p, c] = 0.0
        if need_rep:
            out_rsum[s, p, c] = 0.0


@njit(cache=True, parallel=True)
def _carry(source, taps, weights, fsum, fsumsq, count, q1, q2, src_rep_on, src_replica, rsum, rwsum,
           history, max_weight, dst_rep_on, dst_replica, out_sum, out_sumsq, out_count, out_q1, out_q2, out_rsum,
           out_rwsum, carried):
    """Film sums (slots, P0, ...) of the previous view through the map into (slots, P1, ...) outputs
    (zeroed here); ``history`` (slots, P1) float64 in [0, 1]; ``carried`` (slots, P1) bool out."""
    slots = count.shape[0]
    for p in prange(source.shape[0]):
        for s in range(slots):
            carried[s, p] = False
            out_count[s, p] = 0
            out_q1[s, p] = 0.0
            out_q2[s, p] = 0.0
            if dst_rep_on:
                out_rwsum[s, p] = 0.0
            _clear_sums(out_sum, out_sumsq, out_rsum, dst_rep_on, s, p)
        src = source[p]
        if src < 0:
            continue
        need_rep = dst_rep_on and dst_replica[p]
        # A replicated pixel mixes only replicated taps; where its source was not replicated it
        # takes every tap and its two replicates are made up from the carried variance (synth).
        tap_rep = need_rep and src_rep_on and src_replica[src]
        synth = need_rep and not tap_rep
        # Taps that a replicated pixel cannot use leave the others' weights to renormalise.
        total = 0.0
        filtered = False
        for k in range(TAPS):
            q = taps[p, k]
            if q >= 0:
                if tap_rep and not src_replica[q]:
                    filtered = True
                else:
                    total += weights[p, k]
        for s in range(slots):
            h = history[s, p]
            if not h > 0.0:
                continue
            a1 = 0.0
            a2 = 0.0
            nf = 0.0
            ra = 0.0
            for k in range(TAPS):
                q = taps[p, k]
                if q < 0 or (tap_rep and not src_replica[q]):
                    continue
                b = weights[p, k] / total if filtered else weights[p, k]
                a1 += b * q1[s, q]
                a2 += b * q2[s, q]
                nf += b * count[s, q]
                if tap_rep:
                    ra += b * rwsum[s, q]
                for c in range(3):
                    out_sum[s, p, c] += b * fsum[s, q, c]
                    out_sumsq[s, p, c] += b * fsumsq[s, q, c]
                    if tap_rep:
                        out_rsum[s, p, c] += b * rsum[s, q, c]
            if not a1 > 0.0:
                _clear_sums(out_sum, out_sumsq, out_rsum, need_rep, s, p)
                continue
            if a1 * h > max_weight[s]:  # a history weighing more counts as this much (mean kept)
                # ... but never less than a history worth a little over MIN_CARRIED_SAMPLES: the
                # bound shortens a history, it must not drop one (the check below would)
                floor = 2.0 * MIN_CARRIED_SAMPLES * a2 / (a1 * a1)
                h = max(max_weight[s] / a1, min(floor, h))
            n = _whole_samples(nf)
            if synth:
                # two replicates of half the weight each, their means the carried mean plus and
                # minus its standard error: the replicate variance (m0 - m1)^2 / 4 reads the
                # carried variance of the mean (tracer.film, the replicated estimate)
                ra = 0.5 * a1
                for c in range(3):
                    m = out_sum[s, p, c] / a1
                    v = _variance_of_mean(out_sum[s, p, c], out_sumsq[s, p, c], a1, a2, n)
                    out_rsum[s, p, c] = ra * (m + math.sqrt(v))
            if h < 1.0:
                if not h * a1 * a1 > (MIN_CARRIED_SAMPLES + 1e-6) * a2:
                    _clear_sums(out_sum, out_sumsq, out_rsum, need_rep, s, p)
                    continue
                b1 = h * a1
                b2 = h * a2
                rb = h * ra
                split = need_rep and ra > 0.0 and ra < a1 * (1.0 - 1e-12)
                for c in range(3):
                    m = out_sum[s, p, c] / a1
                    v = _variance_of_mean(out_sum[s, p, c], out_sumsq[s, p, c], a1, a2, n)
                    out_sum[s, p, c] = h * out_sum[s, p, c]
                    out_sumsq[s, p, c] = b2 * m * m + (v / h) * (b1 * b1 - b2)
                    if need_rep:
                        if split:
                            m0 = out_rsum[s, p, c] / ra
                            out_rsum[s, p, c] = rb * (m + (m0 - m) / math.sqrt(h))
                        else:
                            out_rsum[s, p, c] = h * out_rsum[s, p, c]
                n = _whole_samples(h * nf)
                a1 = b1
                a2 = b2
                ra = rb
            out_q1[s, p] = a1
            out_q2[s, p] = a2
            out_count[s, p] = n
            if need_rep:
                out_rwsum[s, p] = ra
            carried[s, p] = True


class CarriedFilm(NamedTuple):
    """film : the carried ``tracer.film.Film`` (weighted) of the new view;  carried : (slots, H, W)
    bool, where each slot kept a history."""

    film: Film
    carried: np.ndarray


def _history_array(history, slots: int, pixels: int) -> np.ndarray:
    h = np.asarray(history, np.float64)
    try:
        h = np.broadcast_to(h, (slots, pixels)) if h.ndim != 1 else np.broadcast_to(h[None, :], (slots, pixels))
    except ValueError:
        raise ValueError(f"history has shape {np.shape(history)}; expected a number, ({pixels},) or "
                         f"({slots}, {pixels})") from None
    if not np.all(np.isfinite(h)) or h.min() < 0.0 or h.max() > 1.0:
        raise ValueError("history factors must be finite numbers in [0, 1]")
    return np.ascontiguousarray(h)


_NO_REPLICA = (np.zeros(1, np.bool_), np.zeros((1, 1, 3)), np.zeros((1, 1)))


def carry_film(film: Film, reprojection: Reprojection, history=1.0, *,
               replicated: np.ndarray | None = None, out: Film | None = None,
               max_weight=None) -> CarriedFilm:
    """``film`` of the previous view carried into the new view through ``reprojection``.

    history : factor in [0, 1]: a number, (H*W,) per new pixel or (slots, H*W) per slot and pixel
      (module docstring: the mean is kept, the weight scaled by h, the variance of the mean / h)
    replicated : the new film's replicated pixels (indices or a (H*W,) mask, as ``Film.empty``);
      None: none
    out : a weighted film of the new view with the same names to write into (every sum is
      overwritten; its own replicated pixels are the new film's), instead of a new one: a
      session that keeps two films and alternates them does not pay for fresh memory each move
    max_weight : None, or the most a carried pixel may weigh per slot ((slots,) or a number): a
      heavier history has its factor lowered to that weight (applied as h, after ``history``),
      though never below what 2 x MIN_CARRIED_SAMPLES samples weigh (its effective count
      Q1^2/Q2): a bound shortens a history, it does not drop it
    The carried film is weighted (its weights generally are not sample counts) and keeps the
    source's names and ``discarded`` count.  Returns the film and where each slot kept a history.
    """
    r = reprojection
    if (film.width, film.height) != (r.prev_width, r.prev_height):
        raise ValueError(f"film is {film.width}x{film.height}, the map's previous view "
                         f"{r.prev_width}x{r.prev_height}")
    slots = len(film.names)
    p1 = r.width * r.height
    h = _history_array(history, slots, p1)
    if out is None:
        out = Film.empty(film.names, r.width, r.height, weighted=True, replicated=replicated)
    else:
        if replicated is not None:
            raise ValueError("give either replicated or out (whose replicated pixels are the new film's)")
        if out is film or np.shares_memory(out.sum, film.sum):
            raise ValueError("out must not share memory with the film it carries")
        if out.names != film.names or (out.width, out.height) != (r.width, r.height) or not out.weighted:
            raise ValueError(f"out must be a weighted film {r.width}x{r.height} of {film.names}")
    out.discarded = film.discarded
    if film.weighted:
        q1, q2 = film.wsum, film.w2sum
    else:
        q1 = q2 = film.count.astype(np.float64)
    src_rep = (True, film.replica, film.rsum, film.rwsum) if film.replicated else (False, *_NO_REPLICA)
    dst_rep = (True, out.replica) if out.replicated else (False, _NO_REPLICA[0])
    out_r = (out.rsum, out.rwsum) if out.replicated else _NO_REPLICA[1:]
    if max_weight is None:
        bound = np.full(slots, np.inf)
    else:
        bound = np.ascontiguousarray(np.broadcast_to(np.asarray(max_weight, np.float64), (slots,)))
        if not np.all(bound > 0.0):
            raise ValueError("max_weight must be positive")
    carried = np.empty((slots, p1), np.bool_)
    _carry(r.source, r.taps, r.weights, film.sum, film.sumsq, film.count, q1, q2, *src_rep, h, bound, *dst_rep,
           out.sum, out.sumsq, out.count, out.wsum, out.w2sum, *out_r, carried)
    return CarriedFilm(out, carried.reshape(slots, r.height, r.width))


@njit(cache=True, parallel=True)
def _turn_factors(eye, fwd, right, up, width, depth, prev_eye, rho_s, rho_hg, rho_lg, slot_lobes, widths, snap,
                  out):
    for p in prange(depth.shape[0]):
        t = depth[p]
        a = 0.0
        if math.isfinite(t):
            dx, dy, dz = pixel_centre_direction(fwd, right, up, width, depth.shape[0] // width, p)
            ox = eye[0] + t * dx - prev_eye[0]
            oy = eye[1] + t * dy - prev_eye[1]
            oz = eye[2] + t * dz - prev_eye[2]
            norm = math.sqrt(ox * ox + oy * oy + oz * oz)
            if norm > 0.0:
                cos = min(1.0, max(-1.0, (ox * dx + oy * dy + oz * dz) / norm))
                a = math.acos(cos)
                if a < snap:
                    a = 0.0
        f0 = f1 = f2 = 1.0
        if a > 0.0:
            if rho_s[p, 0] > 0.0 or rho_s[p, 1] > 0.0 or rho_s[p, 2] > 0.0:
                f0 = math.exp(-(a / widths[0]) ** 2)
            if rho_hg[p, 0] > 0.0 or rho_hg[p, 1] > 0.0 or rho_hg[p, 2] > 0.0:
                f1 = math.exp(-(a / widths[1]) ** 2)
            if rho_lg[p, 0] > 0.0 or rho_lg[p, 1] > 0.0 or rho_lg[p, 2] > 0.0:
                f2 = math.exp(-(a / widths[2]) ** 2)
        for s in range(slot_lobes.shape[0]):
            m = slot_lobes[s]
            f = 1.0
            if m & 1:
                f = min(f, f0)
            if m & 2:
                f = min(f, f1)
            if m & 4:
                f = min(f, f2)
            out[s, p] = f


def turn_factors(prev_eye, camera: CameraBasis, gbuffer: GBuffer, slot_lobes, widths, snap: float = 0.0
                 ) -> np.ndarray:
    """(slots, H*W) float64 factors exp(-(a / width)^2) by which a view-dependent history is
    kept, in one pass: a is the angle between the directions from ``prev_eye`` and from
    ``camera``'s eye to each pixel's first-hit point (0 where nothing is hit, or below
    ``snap``); per slot the smallest factor of the lobes in its bit mask ``slot_lobes`` (1
    mirror or glass, 2 high gloss, 4 low gloss, as ``widths`` orders the widths in radians) that
    the visible material has (GBuffer.rho_s, rho_hg, rho_lg non-zero); 1 for a slot of no lobe."""
    lobes = np.ascontiguousarray(slot_lobes, np.int64).reshape(-1)
    w = np.ascontiguousarray(widths, np.float64).reshape(-1)
    if w.shape != (3,) or not np.all(w > 0.0):
        raise ValueError("turn_factors: three positive widths (mirror, high gloss, low gloss)")
    depth = np.ascontiguousarray(gbuffer.depth, np.float64).reshape(-1)
    if depth.size != camera.width * camera.height:
        raise ValueError(f"turn_factors: the G-buffer has {depth.size} pixels, the camera "
                         f"{camera.width}x{camera.height}")

    def rho(a):
        return np.ascontiguousarray(a, np.float64).reshape(-1, 3)

    out = np.empty((lobes.size, depth.size))
    _turn_factors(camera.eye, camera.forward, camera.right, camera.up, camera.width, depth,
                  np.ascontiguousarray(prev_eye, np.float64), rho(gbuffer.rho_s), rho(gbuffer.rho_hg),
                  rho(gbuffer.rho_lg), lobes, w, float(snap), out)
    return out


@njit(cache=True, parallel=True, _nrt=False)
def _blend(pixels, c_sum, c_sumsq, c_count, c_q1, c_q2, f_sum, f_sumsq, f_count, f_q1, f_q2, rep_on, c_rsum,
           c_rwsum, f_rsum, f_rwsum, o_sum, o_sumsq, o_count, o_q1, o_q2, o_rsum, o_rwsum, carried_left):
    slots = f_count.shape[0]
    for k in prange(pixels.shape[0]):
        p = pixels[k]
        left = 0
        for s in range(slots):
            lam = 0.0
            if c_q1[s, p] > 0.0:
                lam = 1.0 - f_q1[s, p] / c_q1[s, p]
                lam = min(1.0, max(0.0, lam))
            if lam > 0.0:
                left += 1
            o_q1[s, p] = f_q1[s, p] + lam * c_q1[s, p]
            o_q2[s, p] = f_q2[s, p] + lam * c_q2[s, p]
            o_count[s, p] = f_count[s, p] + (int(math.ceil(lam * c_count[s, p] - 1e-9)) if lam > 0.0 else 0)
            for c in range(3):
                o_sum[s, p, c] = f_sum[s, p, c] + lam * c_sum[s, p, c]
                o_sumsq[s, p, c] = f_sumsq[s, p, c] + lam * c_sumsq[s, p, c]
            if rep_on:
                o_rwsum[s, p] = f_rwsum[s, p] + lam * c_rwsum[s, p]
                for c in range(3):
                    o_rsum[s, p, c] = f_rsum[s, p, c] + lam * c_rsum[s, p, c]
        carried_left[p] = left


def blend_history(carried: Film, fresh: Film, out: Film | None = None, pixels: np.ndarray | None = None,
                  left: np.ndarray | None = None) -> tuple[Film, int]:
    """The displayed film of a view whose films a move carried in: ``fresh`` plus ``carried``
    scaled per slot and pixel by lambda = max(0, 1 - Q1_fresh / Q1_carried) (the carried part
    fades as the fresh samples come to weigh as much; app.interactive.history explains why).
    Both weighted films of one view with the same replicated pixels.  ``out``: a film of the
    same shape to write into (reused from frame to frame).  ``pixels``: only these pixels are
    blended (those traced since ``out`` was last blended; the others keep ``out``'s values),
    default all.  ``left``: (H*W,) int64, per pixel the slots that still show a carried part,
    updated at ``pixels`` (default: a new array).  Returns the film and the number of pixels
    where some carried part is still shown (0: the history can be dropped)."""
    if not (carried.weighted and fresh.weighted) or carried.names != fresh.names or \
            (carried.width, carried.height) != (fresh.width, fresh.height):
        raise ValueError("blend_history: two weighted films of one view with the same slots")
    if carried.replicated != fresh.replicated:
        raise ValueError("blend_history: both films must replicate the same pixels")
    n_pix = fresh.count.shape[1]
    if out is None:
        if pixels is not None:
            raise ValueError("blend_history: blending some pixels needs the film they go into (out)")
        out = Film.empty(fresh.names, fresh.width, fresh.height, weighted=True, replicated=fresh.replica)
    if pixels is None:
        pixels = np.arange(n_pix, dtype=np.int64)
    else:
        pixels = np.ascontiguousarray(pixels, np.int64)
        if pixels.size and (pixels.min() < 0 or pixels.max() >= n_pix):
            raise ValueError("blend_history: a pixel index outside the film")
    if left is None:
        left = np.zeros(n_pix, np.int64)
    elif left.shape != (n_pix,) or left.dtype != np.int64:
        raise ValueError(f"blend_history: left must be ({n_pix},) int64")
    out.discarded = fresh.discarded
    rep = fresh.replicated
    c_r = (carried.rsum, carried.rwsum) if rep else _NO_REPLICA[1:]
    f_r = (fresh.rsum, fresh.rwsum) if rep else _NO_REPLICA[1:]
    o_r = (out.rsum, out.rwsum) if rep else _NO_REPLICA[1:]
    _blend(pixels, carried.sum, carried.sumsq, carried.count, carried.wsum, carried.w2sum, fresh.sum, fresh.sumsq,
           fresh.count, fresh.wsum, fresh.w2sum, rep, *c_r, *f_r, out.sum, out.sumsq, out.count, out.wsum,
           out.w2sum, *o_r, left)
    return out, int(np.count_nonzero(left))
