"""Progressive per-component accumulation in float64: sum, sum of squares, sample count.

A *weighted* film (``Film.empty(..., weighted=True)``) also keeps the sums of the sample
weights w and w^2 per pixel and class, and accumulates w x and (w x)^2.  Its mean is the
weighted mean sum(w x) / sum(w), unbiased whenever each weight is fixed before its sample
is drawn (a progressive session sets one weight per class and frame: the class's survival
probability q, so that a frame whose samples carry 1/q, and hence variance ~ 1/q, counts
in proportion to q: the inverse-variance combination across frames).  With S1 = sum(w x),
S2 = sum((w x)^2), Q1 = sum(w), Q2 = sum(w^2), m = S1 / Q1, the variance of the mean is
estimated without bias by (S2 - Q2 m^2) / (Q1^2 - Q2); with every w = 1 these are the
usual sample mean and s^2 / n.

That estimate assumes independent samples.  A stratified (Sobol) pixel's samples are not:
their sample variance overstates the variance of their mean (docs/design.md, section 2, "The
variance of a stratified pixel").  A *replicated* film (``Film.empty(..., replicated=pixels)``)
therefore also keeps, at the given pixels, the sums of replicate 0 (R1 = sum of w x,
W0 = sum of w over the samples with even sample numbers; ``tracer.rng.replicate_samples``
gives the two replicates independent scrambles, the integrator applies it to these
pixels).  With the
replicate means m0 = R1 / W0 and m1 = (S1 - R1) / W1, W1 = Q1 - W0, each unbiased and the
two independent, the variance of the mean is estimated by (m0 - m1)^2 W0 W1 / Q1^2
(exact in expectation when each replicate's variance is inversely proportional to its
weight; (m0 - m1)^2 / 4 for equal halves).  One degree of freedom per pixel: meant for
averages over many pixels, as the session's noise measure takes them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass
class Film:
    """Accumulators for the classes one estimator records.

    names : component names, one per slot (e.g. ("D",) or ("D", "ID", "IG", "H"))
    sum, sumsq : (slots, H*W, 3) float64;  count : (slots, H*W) int64 samples per pixel
    wsum, w2sum : (slots, H*W) float64 sums of the sample weights and their squares
      (weighted films only; None otherwise, where every weight is 1)
    replica : (H*W,) bool, the replicated pixels (None: none); rsum (slots, H*W, 3) and
      rwsum (slots, H*W) float64, the sums of w x and of w of their replicate-0 samples
    """

    names: tuple[str, ...]
    width: int
    height: int
    sum: np.ndarray
    sumsq: np.ndarray
    count: np.ndarray
    discarded: int = 0  # samples dropped because a value was NaN or Inf
    wsum: np.ndarray | None = None
    w2sum: np.ndarray | None = None
    replica: np.ndarray | None = None
    rsum: np.ndarray | None = None
    rwsum: np.ndarray | None = None

    @classmethod
    def empty(cls, names, width: int, height: int, *, weighted: bool = False,
              replicated: np.ndarray | None = None) -> "Film":
        """An empty film; ``replicated``: indices (or a (H*W,) mask) of the pixels whose samples
        alternate between two independent replicates (module docstring)."""
        s = len(names)
        p = width * height
        film = cls(tuple(names), width, height, np.zeros((s, p, 3)), np.zeros((s, p, 3)),
                   np.zeros((s, p), np.int64))
        if weighted:
            film.wsum = np.zeros((s, p))
            film.w2sum = np.zeros((s, p))
        if replicated is not None:
            rep = np.asarray(replicated)
            mask = np.zeros(p, np.bool_)
            if rep.dtype == np.bool_:
                if rep.shape != (p,):
                    raise ValueError(f"replicated mask has shape {rep.shape}, expected ({p},)")
                mask[:] = rep
            else:
                if rep.size and (rep.min() < 0 or rep.max() >= p):
                    raise ValueError(f"replicated pixel indices must lie in [0, {p})")
                mask[rep.astype(np.int64)] = True
            film.replica = mask
            film.rsum = np.zeros((s, p, 3))
            film.rwsum = np.zeros((s, p))
        return film

    @property
    def weighted(self) -> bool:
        return self.wsum is not None

    @property
    def replicated(self) -> bool:
        return self.replica is not None

    def slot(self, name: str) -> int:
        return self.names.index(name)

    def reset(self) -> None:
        self.sum[:] = 0.0
        self.sumsq[:] = 0.0
        self.count[:] = 0
        if self.weighted:
            self.wsum[:] = 0.0
            self.w2sum[:] = 0.0
        if self.replicated:
            self.rsum[:] = 0.0
            self.rwsum[:] = 0.0
        self.discarded = 0

    def copy_from(self, other: "Film") -> None:
        """Make this film's sums equal ``other``'s (the same names, size, weighting and
        replicated pixels), in its own memory."""
        if other.names != self.names or other.sum.shape != self.sum.shape or other.weighted != self.weighted \
                or other.replicated != self.replicated or \
                (self.replicated and not np.array_equal(other.replica, self.replica)):
            raise ValueError("copy_from: a film of another layout")
        for name in ("sum", "sumsq", "count", "wsum", "w2sum", "rsum", "rwsum"):
            dst = getattr(self, name)
            if dst is not None:
                np.copyto(dst, getattr(other, name))
        self.discarded = other.discarded

    def weights(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(Q1, Q2): (H*W,) float64 sums of the sample weights and of their squares."""
        s = self.slot(name)
        if self.weighted:
            return self.wsum[s], self.w2sum[s]
        n = self.count[s].astype(np.float64)
        return n, n

    def mean(self, name: str) -> np.ndarray:
        """(H, W, 3) per-pixel (weighted) mean; exactly 0 where a pixel has no samples."""
        s = self.slot(name)
        q1 = self.weights(name)[0][:, None]
        m = np.divide(self.sum[s], q1, out=np.zeros_like(self.sum[s]), where=q1 > 0)
        return m.reshape(self.height, self.width, 3)

    def mean_variance(self, name: str) -> np.ndarray:
        """(H, W, 3) variance of the per-pixel mean, (S2 - Q2 m^2) / (Q1^2 - Q2), or at a
        replicated pixel from its replicates (module docstring); 0 with fewer than two samples."""
        one = slice(self.slot(name), self.slot(name) + 1)  # this slot alone, through the kernels' formula
        q1, q2, rep_on, replica, rsum, rwsum = _kernel_args(self)
        if rep_on:
            rsum, rwsum = rsum[one], rwsum[one]
        p = self.width * self.height
        mean, var, w = np.empty((1, p, 3)), np.empty((1, p, 3)), np.empty((1, p))
        _moments_at(self.sum[one], self.sumsq[one], self.count[one], q1[one], q2[one], rep_on, replica, rsum,
                    rwsum, np.arange(p), mean, var, w)
        return var[0].reshape(self.height, self.width, 3)

    def variance(self, name: str) -> np.ndarray:
        """(H, W, 3) per-sample variance: unbiased s^2 for an unweighted film; for a weighted one
        the variance of the mean times the effective sample count Q1^2 / Q2."""
        q1, q2 = self.weights(name)
        n_eff = np.divide(q1 * q1, q2, out=np.zeros_like(q1), where=q2 > 0).reshape(self.height, self.width)
        return self.mean_variance(name) * n_eff[..., None]

    def samples(self, name: str) -> np.ndarray:
        return self.count[self.slot(name)].reshape(self.height, self.width)


@njit(cache=True, inline="always")
def _mean_var(fsum, fsumsq, count, q1, q2, rep_on, replica, rsum, rwsum, s, p, c):
    """(mean, variance of the mean) of slot s, pixel p, channel c (module docstring)."""
    w1 = q1[s, p]
    if w1 <= 0.0:
        return 0.0, 0.0
    m = fsum[s, p, c] / w1
    if count[s, p] < 2:
        return m, 0.0
    if rep_on and replica[p]:
        a = rwsum[s, p]
        b = w1 - a
        if a > 0.0 and b > 1e-12 * w1:
            d = rsum[s, p, c] / a - (fsum[s, p, c] - rsum[s, p, c]) / b
            return m, d * d * a * b / (w1 * w1)
        return m, 0.0
    w2 = q2[s, p]
    den = w1 * w1 - w2
    if den > 1e-12 * w1 * w1:
        return m, max((fsumsq[s, p, c] - w2 * m * m) / den, 0.0)
    return m, 0.0


@njit(cache=True, parallel=True)
def _film_stats(fsum, fsumsq, count, q1, q2, rep_on, replica, rsum, rwsum, mean_out, var_out):
    """Per-pixel mean and variance of the mean (float32 outputs) for every slot at once."""
    slots, pixels = count.shape
    for p in prange(pixels):
        for s in range(slots):
            for c in range(3):
                m, v = _mean_var(fsum, fsumsq, count, q1, q2, rep_on, replica, rsum, rwsum, s, p, c)
                mean_out[s, p, c] = m
                # A variance beyond float32 reads as the largest float32 (very noisy), never inf.
                var_out[s, p, c] = min(v, FLOAT32_MAX)


_NO_REPLICA = (np.zeros(1, np.bool_), np.zeros((1, 1, 3)), np.zeros((1, 1)))


def _kernel_args(film: "Film") -> tuple:
    """(q1, q2, rep_on, replica, rsum, rwsum) of ``film`` as the statistics kernels take them."""
    if film.weighted:
        q1, q2 = film.wsum, film.w2sum
    else:
        q1 = q2 = film.count.astype(np.float64)
    if film.replicated:
        return q1, q2, True, film.replica, film.rsum, film.rwsum
    return (q1, q2, False, *_NO_REPLICA)


def film_stats(film: "Film") -> tuple[np.ndarray, np.ndarray]:
    """(slots, H, W, 3) float32 mean and variance of the mean of every slot of ``film`` in one
    parallel pass (what a progressive display needs each frame)."""
    s = len(film.names)
    mean = np.empty((s, film.width * film.height, 3), np.float32)
    var = np.empty_like(mean)
    _film_stats(film.sum, film.sumsq, film.count, *_kernel_args(film), mean, var)
    shape = (s, film.height, film.width, 3)
    return mean.reshape(shape), var.reshape(shape)


@njit(cache=True, parallel=True)
def _moments_at(fsum, fsumsq, count, q1, q2, rep_on, replica, rsum, rwsum, pixels, mean_out, var_out, w_out):
    slots = count.shape[0]
    for i in prange(pixels.shape[0]):
        p = pixels[i]
        for s in range(slots):
            w_out[s, i] = q1[s, p]
            for c in range(3):
                m, v = _mean_var(fsum, fsumsq, count, q1, q2, rep_on, replica, rsum, rwsum, s, p, c)
                mean_out[s, i, c] = m
                var_out[s, i, c] = v


def film_moments_at(film: "Film", pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, variance of the mean ((slots, k, 3) float64) and the weight sum Q1 ((slots, k)) of
    every slot at the given pixel indices, in one pass (a progressive session's noise estimate)."""
    pixels = np.ascontiguousarray(pixels, np.int64)
    s = len(film.names)
    mean = np.empty((s, pixels.size, 3))
    var = np.empty_like(mean)
    w = np.empty((s, pixels.size))
    _moments_at(film.sum, film.sumsq, film.count, *_kernel_args(film), pixels, mean, var, w)
    return mean, var, w
