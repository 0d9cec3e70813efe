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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange


@dataclass
class Film:
    """Accumulators for the classes one estimator records.

    names : component names, one per slot (e.g. ("D",) or ("D", "ID", "IG", "H"))
    sum, sumsq : (slots, H*W, 3) float64;  count : (slots, H*W) int64 samples per pixel
    wsum, w2sum : (slots, H*W) float64 sums of the sample weights and their squares
      (weighted films only; None otherwise, where every weight is 1)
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

    @classmethod
    def empty(cls, names, width: int, height: int, *, weighted: bool = False) -> "Film":
        s = len(names)
        p = width * height
        film = cls(tuple(names), width, height, np.zeros((s, p, 3)), np.zeros((s, p, 3)),
                   np.zeros((s, p), np.int64))
        if weighted:
            film.wsum = np.zeros((s, p))
            film.w2sum = np.zeros((s, p))
        return film

    @property
    def weighted(self) -> bool:
        return self.wsum is not None

    def slot(self, name: str) -> int:
        return self.names.index(name)

    def reset(self) -> None:
        self.sum[:] = 0.0
        self.sumsq[:] = 0.0
        self.count[:] = 0
        if self.weighted:
            self.wsum[:] = 0.0
            self.w2sum[:] = 0.0
        self.discarded = 0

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
        """(H, W, 3) variance of the per-pixel mean, (S2 - Q2 m^2) / (Q1^2 - Q2) (module docstring);
        0 with fewer than two samples."""
        s = self.slot(name)
        q1, q2 = (a[:, None] for a in self.weights(name))
        m = np.divide(self.sum[s], q1, out=np.zeros_like(self.sum[s]), where=q1 > 0)
        den = q1 * q1 - q2
        ok = (den > 1e-12 * q1 * q1) & (self.count[s][:, None] > 1)
        v = np.divide(self.sumsq[s] - q2 * m * m, den, out=np.zeros_like(self.sum[s]), where=ok)
        return np.maximum(v, 0.0).reshape(self.height, self.width, 3)

    def variance(self, name: str) -> np.ndarray:
        """(H, W, 3) per-sample variance: unbiased s^2 for an unweighted film; for a weighted one
        the variance of the mean times the effective sample count Q1^2 / Q2."""
        q1, q2 = self.weights(name)
        n_eff = np.divide(q1 * q1, q2, out=np.zeros_like(q1), where=q2 > 0).reshape(self.height, self.width)
        return self.mean_variance(name) * n_eff[..., None]

    def samples(self, name: str) -> np.ndarray:
        return self.count[self.slot(name)].reshape(self.height, self.width)


@njit(cache=True, parallel=True)
def _film_stats(fsum, fsumsq, count, q1, q2, mean_out, var_out):
    """Per-pixel mean and variance of the mean (float32 outputs) for every slot at once."""
    slots, pixels = count.shape
    for p in prange(pixels):
        for s in range(slots):
            w1 = q1[s, p]
            w2 = q2[s, p]
            den = w1 * w1 - w2
            ok = count[s, p] > 1 and den > 1e-12 * w1 * w1
            for c in range(3):
                if w1 > 0.0:
                    m = fsum[s, p, c] / w1
                    mean_out[s, p, c] = m
                    var_out[s, p, c] = max((fsumsq[s, p, c] - w2 * m * m) / den, 0.0) if ok else 0.0
                else:
                    mean_out[s, p, c] = 0.0
                    var_out[s, p, c] = 0.0


def film_stats(film: "Film") -> tuple[np.ndarray, np.ndarray]:
    """(slots, H, W, 3) float32 mean and variance of the mean of every slot of ``film`` in one
    parallel pass (what a progressive display needs each frame)."""
    s = len(film.names)
    mean = np.empty((s, film.width * film.height, 3), np.float32)
    var = np.empty_like(mean)
    if film.weighted:
        q1, q2 = film.wsum, film.w2sum
    else:
        q1 = q2 = film.count.astype(np.float64)
    _film_stats(film.sum, film.sumsq, film.count, q1, q2, mean, var)
    shape = (s, film.height, film.width, 3)
    return mean.reshape(shape), var.reshape(shape)


@njit(cache=True, parallel=True)
def _moments_at(fsum, fsumsq, count, q1, q2, pixels, mean_out, var_out, w_out):
    slots = count.shape[0]
    for i in prange(pixels.shape[0]):
        p = pixels[i]
        for s in range(slots):
            w1 = q1[s, p]
            w2 = q2[s, p]
            w_out[s, i] = w1
            den = w1 * w1 - w2
            ok = count[s, p] > 1 and den > 1e-12 * w1 * w1
            for c in range(3):
                if w1 > 0.0:
                    m = fsum[s, p, c] / w1
                    mean_out[s, i, c] = m
                    var_out[s, i, c] = max((fsumsq[s, p, c] - w2 * m * m) / den, 0.0) if ok else 0.0
                else:
                    mean_out[s, i, c] = 0.0
                    var_out[s, i, c] = 0.0


def film_moments_at(film: "Film", pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, variance of the mean ((slots, k, 3) float64) and the weight sum Q1 ((slots, k)) of
    every slot at the given pixel indices, in one pass (a progressive session's noise estimate)."""
    pixels = np.ascontiguousarray(pixels, np.int64)
    s = len(film.names)
    mean = np.empty((s, pixels.size, 3))
    var = np.empty_like(mean)
    w = np.empty((s, pixels.size))
    if film.weighted:
        q1, q2 = film.wsum, film.w2sum
    else:
        q1 = q2 = film.count.astype(np.float64)
    _moments_at(film.sum, film.sumsq, film.count, q1, q2, pixels, mean, var, w)
    return mean, var, w
