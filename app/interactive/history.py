"""What a session keeps of its films when the camera moves: the previous view's samples carried
into the new view through the G-buffers (``tracer.reproject``), with a history that is
shortened where a component depends on the direction it is seen from.

**Which components depend on the view.**  A component's value at a visible point changes
with the direction from the eye only through the lobes of the visible material that reflect
it towards the eye: ID leaves the point by the Lambertian lobe and does not change; IG by the
glossy lobes, IS by the mirror or glass, D and H by any of the point's lobes.  A pixel whose
material is diffuse only keeps every component's history whole.

**How much.**  Where the point is seen under a direction that turned by an angle a since the
previous view, the history of a view-dependent component counts as a fraction

    h(a) = exp(-(a / a0)^2)

of itself (``tracer.reproject.carry_film``: the mean kept, the weight scaled by h, the
variance of the mean read 1/h times larger), with a0 by lobe: ``ANGLE_MIRROR`` for a mirror
or glass (its reflection moves with any turn), ``ANGLE_HIGH_GLOSS`` and ``ANGLE_LOW_GLOSS``
for the narrow and the broad glossy lobes (``GBuffer.rho_hg`` / ``rho_lg``).  A component
takes the smallest factor of the lobes it leaves by.  The widths are fixed, not measured per
scene: a glossy lobe narrower than its class's width shows its old highlight for a little
longer; fresh samples replace it at the rate the allocation gives that component.

**Carried and fresh samples** are kept in two films of the new view: the carried one, fixed
after the move, and the fresh one the frames trace into.  What is displayed (and measured,
and carried on at the next move) is their blend: per slot and pixel the fresh
film plus the carried one scaled by

    lambda = max(0, 1 - Q1_fresh / Q1_carried)

(Q1 the sample-weight sums, ``tracer.film``).  The blend's weight stays at the carried one's,
Q1_fresh + lambda Q1_carried = Q1_carried, until the fresh samples weigh as much, and its
carried part, with whatever bias it has, falls linearly to nothing meanwhile: from then on the
pixel is its own fresh estimate, unbiased, and its noise never rose above the history's.
Pooling both instead would keep the carried samples' bias for ever, shrinking only as
1 / (fresh samples).

**How long.**  Each move resamples the history bilinearly, so a history carried through many
moves is blurred many times over (the blur of temporal antialiasing).  Its weight at a pixel
is therefore bounded by ``MAX_HISTORY_FRAMES`` times the mean weight per pixel that a view
typically traces itself (``frame_weight``: the view before's, or, if it traced less, the
earlier views' fading by 1/16 a view): while flying, a few frames' worth; after a stop, the
whole stop's samples, which a following move carries on.  The bound shortens a history,
it never drops one (``tracer.reproject.carry_film``).

**The irradiance cache** (``tracer.irradiance_cache``; ``Settings.cache``).  At each move the
fresh indirect diffuse samples of the view that ends are inserted into a world-space cache as
irradiance, E = ID / rho_d at the visible points (a pixel's mean with its weight; only fresh
samples, so that nothing is counted twice), and the cache is kept over every move of the scene.
A new pixel of a diffuse material that carried no ID history (out of frame, disoccluded)
takes rho_d times a jittered lookup as its ID history instead, weighing as many samples as the
cell holds, at most ``MAX_HISTORY_FRAMES`` frames' worth, with the cell's variance of its
mean; the blend fades it as any history.  While it is shown it has the cache's cell-size bias
(docs/design.md, section 2), second order in the cell size after the jitter, and none once the
fresh samples weigh as much.

**The bias while moving.**  Carried samples are of earlier views: a view-dependent component
shows, weighted by h, the reflection from slightly older directions, and the bilinear
resampling blurs a carried film by at most a pixel per move (``tracer.reproject``).  Nothing
is carried at a still camera, where the map is the identity and h = 1, so no bias is added
there, and the carried samples' share of each pixel's weight falls as fresh samples arrive:
the image converges to the full tracer's (tests/test_session_history.py).

The blend itself is ``tracer.reproject.blend_history`` (a kernel: it runs once a frame).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

ANGLE_MIRROR = math.radians(0.5)
ANGLE_HIGH_GLOSS = math.radians(2.0)
ANGLE_LOW_GLOSS = math.radians(8.0)
# A history carried through move after move is resampled (blurred) each time: its weight is
# bounded by this many frames' worth of the samples the view before traced itself.
MAX_HISTORY_FRAMES = 16.0
# arccos of a cosine rounded from 1 reads up to ~2e-8 rad: a turn below this is none, so that
# a still camera keeps every history whole (h = 1 exactly, tracer.reproject's identity).
ANGLE_SNAP = 1e-7


class Carried(NamedTuple):
    """What a move kept: per component the share of the previous view's sample weight carried
    (``weight_kept``), the new pixels that kept a history (``kept``, (H*W,) bool), the seconds
    the map and the carry took, the pixels whose ID history came from the irradiance cache and
    the cache's statistics after the move (None without a cache)."""

    weight_kept: dict
    kept: np.ndarray
    seconds: float
    cache_filled: int = 0
    cache: dict | None = None
    cache_seconds: float = 0.0  # of ``seconds``, the cache's update (insert) and fill (lookup)


def view_turn(prev_camera, camera, gbuffer) -> np.ndarray:
    """(H*W,) float64 angle in radians between the directions the previous and the new eye see
    each new pixel's first-hit point from (0 where nothing is hit: the background is seen by
    direction alone)."""
    from tracer.projection import pixel_points

    points, directions = pixel_points(camera, gbuffer.depth)
    old = points - np.asarray(prev_camera.eye, np.float64)
    norm = np.linalg.norm(old, axis=1)
    hit = np.isfinite(np.asarray(gbuffer.depth).reshape(-1)) & (norm > 0)
    cos = np.ones(points.shape[0])
    cos[hit] = np.einsum("ij,ij->i", old[hit], directions[hit]) / norm[hit]
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    angle[angle < ANGLE_SNAP] = 0.0
    return angle


def _turn_factor(angle: np.ndarray, width: float) -> np.ndarray:
    return np.exp(-(angle / width) ** 2)


# The lobes each component leaves the visible point by (tracer.reproject.turn_factors' bits:
# 1 mirror or glass, 2 high gloss, 4 low gloss).
LEAVES_BY = {"D": 7, "ID": 0, "IG": 6, "IS": 1, "H": 7}


def turn_history_factors(names, prev_camera, camera, gbuffer) -> np.ndarray:
    """``history_factors(names, gbuffer, view_turn(prev_camera, camera, gbuffer))`` in one kernel
    pass (a move at 256x256 would spend ~10 ms on the numpy version)."""
    from tracer.reproject import turn_factors

    return turn_factors(prev_camera.eye, camera, gbuffer, [LEAVES_BY[c] for c in names],
                        (ANGLE_MIRROR, ANGLE_HIGH_GLOSS, ANGLE_LOW_GLOSS), snap=ANGLE_SNAP)


def history_factors(names, gbuffer, angle: np.ndarray) -> np.ndarray:
    """(slots, H*W) history factors in [0, 1] for film slots ``names`` (module docstring)."""
    def has(rho):
        return np.any(np.asarray(rho).reshape(-1, 3) > 0.0, axis=1)

    ones = np.ones(angle.shape[0])
    mirror = np.where(has(gbuffer.rho_s), _turn_factor(angle, ANGLE_MIRROR), 1.0)
    high = np.where(has(gbuffer.rho_hg), _turn_factor(angle, ANGLE_HIGH_GLOSS), 1.0)
    low = np.where(has(gbuffer.rho_lg), _turn_factor(angle, ANGLE_LOW_GLOSS), 1.0)
    glossy = np.minimum(high, low)
    every = np.minimum(glossy, mirror)
    by_name = {"D": every, "ID": ones, "IG": glossy, "IS": mirror, "H": every}
    return np.stack([by_name[c] for c in names])


def frame_weight(previous) -> np.ndarray:
    """(slots,) the weight per pixel one view's frames typically add, measured where ``previous``
    (the view that ends) traced: its own fresh weight, or, where it traced less (a frame the
    move itself took, a stall), the earlier views' typical weight, fading by 1/16 a view.
    The bound of "How long" is this many frames of it: one view that traced nothing does not
    cut every history to nothing."""
    own = previous.full.wsum.mean(axis=1)
    before = getattr(previous, "frame_weight", None)
    if before is None or np.shape(before) != own.shape:
        return own
    return np.maximum(own, (1.0 - 1.0 / MAX_HISTORY_FRAMES) * before)


def carry(previous, films, max_history_frames: float | None = MAX_HISTORY_FRAMES, cache=None,
          frame: int = 0) -> Carried:
    """Carry ``previous``'s shared film (a ``ViewFilms`` of the view before) into ``films``' own
    (its new, empty view of the same scene), as its history (``films.history``): its spp and
    seconds per component are the carried weight's; the pixels that kept nothing are moved to
    the front of ``films``' pixel order, so that the next frame's samples go there first.  Both
    must be shared (weighted) films with the same components.  ``max_history_frames``: the
    carried weight of a pixel is at most that many times the mean weight per pixel that
    ``previous`` traced itself (module docstring, "How long"); None: no bound.  ``cache``: an
    ``IrradianceCache`` fed with ``previous``'s fresh ID samples and read for the new pixels
    without ID history (module docstring), ``frame`` the move's number (its cells' stamp)."""
    import time

    from tracer.film import Film
    from tracer.reproject import KEPT, carry_film, reproject

    t0 = time.perf_counter()
    old, new = previous.displayed_film(), films.full
    if old.names != new.names or not (old.weighted and new.weighted):
        raise ValueError(f"cannot carry films of {old.names} into {new.names} (both must be shared films)")
    rep = reproject(previous.camera, previous.gbuffer, films.camera, films.gbuffer)
    h = turn_history_factors(new.names, previous.camera, films.camera, films.gbuffer)
    # the old history's memory (nothing reads it after this), unless it is what is carried (no
    # sample traced since the view began) or of another view's size
    reuse = previous.history if previous.history is not old else previous._spare
    if reuse is None or reuse.sum.shape != new.sum.shape or reuse.replicated != new.replicated or \
            (reuse.replicated and not np.array_equal(reuse.replica, new.replica)):
        reuse = Film.empty(new.names, new.width, new.height, weighted=True, replicated=new.replica)
    bound = None
    films.frame_weight = frame_weight(previous)
    if max_history_frames is not None:
        bound = np.where(films.frame_weight > 0, max_history_frames * films.frame_weight, np.inf)
    carried = carry_film(old, rep, h, out=reuse, max_weight=bound).film
    filled = 0
    cache_seconds = 0.0
    if cache is not None and "ID" in carried.names:
        t_cache = time.perf_counter()
        feed_cache(cache, previous, frame)
        own = float(films.frame_weight[carried.names.index("ID")])
        bound = own * (max_history_frames if max_history_frames is not None else MAX_HISTORY_FRAMES)
        filled = fill_from_cache(cache, films, carried, bound, own, frame)
        cache_seconds = time.perf_counter() - t_cache
    films.history = carried
    weight_kept = {}
    for i, c in enumerate(carried.names):
        before = float(old.wsum[i].sum())
        weight_kept[c] = min(1.0, float(carried.wsum[i].sum()) / before) if before > 0 else 0.0
    per_pixel = previous.n_pix / films.n_pix  # spp are per pixel of each view
    for i, c in enumerate(carried.names):
        # ``previous.samples`` counts its history and its fresh samples; the displayed blend
        # weighs less (``blend``): only that share was carried on
        pooled = float(previous.full.wsum[i].sum())
        if previous.history is not None:
            pooled += float(previous.history.wsum[i].sum())
        shown = float(old.wsum[i].sum()) / pooled if pooled > 0 else 0.0
        films.samples[c] = previous.samples.get(c, 0.0) * shown * weight_kept[c] * per_pixel
        films.seconds[c] = previous.seconds.get(c, 0.0) * weight_kept[c]
    kept = rep.status == KEPT
    films.fresh_first(~kept)
    return Carried(weight_kept, kept, time.perf_counter() - t0, filled,
                   cache.statistics() if cache is not None else None, cache_seconds)


CACHE_CAPACITY = 1 << 18


def new_cache(scene):
    """An empty irradiance cache for ``scene``: its grid anchored at the scene's lower corner,
    level 0 a thousandth of its extent (cells follow the pixel footprint from there)."""
    from tracer.irradiance_cache import IrradianceCache

    lo = np.min(np.asarray(scene.tri_vertices, np.float64).reshape(-1, 3), axis=0)
    return IrradianceCache(CACHE_CAPACITY, base_size=1e-3 * float(scene.extent), origin=lo)


def _diffuse_points(films):
    """(points, normals, footprints, rho_d (P, 3), ok (P,)) of a view's visible points whose
    material reflects diffusely in every channel (E = ID / rho_d is defined there)."""
    from tracer.irradiance_cache import visible_points

    points, normals, footprints, hit = visible_points(films.camera, films.gbuffer)
    rho = np.ascontiguousarray(films.gbuffer.rho_d, np.float64).reshape(-1, 3)
    return points, normals, footprints, rho, hit & np.all(rho > 1e-6, axis=1)


def feed_cache(cache, films, frame: int) -> int:
    """Insert ``films``' fresh ID samples (its own, since its view began) into ``cache`` as
    irradiance per pixel: E = mean ID / rho_d, weighted by the pixel's ID weight.  Returns the
    pixels inserted."""
    i = films.full.names.index("ID")
    w = films.full.wsum[i]
    points, normals, footprints, rho, ok = _diffuse_points(films)
    ok &= w > 0
    if not ok.any():
        return 0
    e = films.full.sum[i][ok] / w[ok, None] / rho[ok]
    report = cache.insert(points[ok], normals[ok], footprints[ok], e, w[ok], frame=frame)
    return report.inserted


def fill_from_cache(cache, films, carried, max_weight: float, unit: float, frame: int) -> int:
    """The ID history of ``films``' new pixels that carried none: rho_d times a jittered cache
    lookup, as a film history of the cell's weight (its insertions times ``unit``, the weight
    of one view's pixel; at most ``max_weight``) and variance of the mean (replicated pixels
    get two made-up replicates that read it, as tracer.reproject does).  Returns the pixels
    filled."""
    from tracer.irradiance_cache import lookup_jitter

    i = carried.names.index("ID")
    points, normals, footprints, rho, ok = _diffuse_points(films)
    need = np.flatnonzero(ok & (carried.wsum[i] <= 0.0))
    if need.size == 0 or not (max_weight > 0.0 and unit > 0.0):
        return 0
    look = cache.lookup(points[need], normals[need], footprints[need],
                        jitter=lookup_jitter(films.seed, need, frame), frame=frame)
    hit = look.count > 0
    p = need[hit]
    if p.size == 0:
        return 0
    x = rho[p] * look.mean[hit]
    var = rho[p] ** 2 * look.variance[hit]
    k = np.maximum(np.minimum(look.n_eff[hit], look.count[hit].astype(np.float64)), 2.0)
    w = np.minimum(max_weight, k * unit)  # the cell's insertions, each a pixel's weight, up to the bound
    q2 = w * w / k  # as k equal weights summing to w
    carried.sum[i, p] = w[:, None] * x
    carried.sumsq[i, p] = q2[:, None] * x * x + var * (w * w - q2)[:, None]  # reads ``var`` back
    carried.wsum[i, p] = w
    carried.w2sum[i, p] = q2
    carried.count[i, p] = np.ceil(k).astype(np.int64)
    if carried.replicated:
        rep = carried.replica[p]
        carried.rwsum[i, p[rep]] = 0.5 * w[rep]
        carried.rsum[i, p[rep]] = (0.5 * w[rep])[:, None] * (x[rep] + np.sqrt(var[rep]))
    return int(p.size)
