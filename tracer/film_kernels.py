"""Film flushes: finished path samples added to their pixels' per-class sums (float64).

One partition loop for every film: the pixels are split into disjoint ranges flushed in
parallel, each range taking its samples in batch order, so the sums are a serial flush's.
"""
import math

import numpy as np
from numba import njit, prange

from .path_classes import N_CLASSES
from .work_split import spread_chunk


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
def flush_paths(pixel, acc, class_slot, class_weight, film_sum, film_sumsq, film_count, film_wsum, film_w2sum,
                weighted):
    """Stage: add each finished path sample to its pixel, per class (float64).

    class_slot : (5,) int32, film slot of each class or -1 when not recorded.
    class_weight : (5,) float64; class c's sample x counts as w x with weight w = class_weight[c]
      (``tracer.film``), all 1 for an unweighted film (1 x is x exactly).
    film_wsum, film_w2sum : the weight sums of a weighted film, written when ``weighted``.
    A sample with any non-finite value is discarded whole (counted as a zero sample, its
    weight added but no value, so the estimate stays consistent) and reported.  Returns the
    number discarded.  The ranges go to the threads interleaved (``spread_chunk``): a batch of
    half an image's pixels (512x512) still keeps both threads busy.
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
                w = class_weight[c]
                film_count[s, p] += 1
                if weighted:
                    film_wsum[s, p] += w
                    film_w2sum[s, p] += w * w
                if finite:
                    for ch in range(3):
                        x = w * acc[i, c, ch]
                        film_sum[s, p, ch] += x
                        film_sumsq[s, p, ch] += x * x
    return discarded.sum()


_UNWEIGHTED = np.ones(N_CLASSES)
_NO_WEIGHT_SUMS = np.zeros((1, 1))


def flush_film(film, pixel, acc, class_slot, class_weight=None) -> int:
    """:func:`flush_paths` into ``film`` (a ``tracer.film.Film``), weighted or not; returns the
    number of samples discarded.  ``class_weight`` (5,) is for weighted films (default all 1;
    an unweighted film always takes 1)."""
    if film.weighted:
        w = _UNWEIGHTED if class_weight is None else class_weight
        return flush_paths(pixel, acc, class_slot, w, film.sum, film.sumsq, film.count, film.wsum, film.w2sum, True)
    return flush_paths(pixel, acc, class_slot, _UNWEIGHTED, film.sum, film.sumsq, film.count, _NO_WEIGHT_SUMS,
                       _NO_WEIGHT_SUMS, False)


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
