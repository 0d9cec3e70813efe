"""Progressive per-component accumulation in float64: sum, sum of squares, sample count."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange


@dataclass
class Film:
    """Accumulators for the classes one estimator records.

    names : component names, one per slot (e.g. ("D",) or ("D", "ID", "IG", "H"))
    sum, sumsq : (slots, H*W, 3) float64;  count : (slots, H*W) int64 samples per pixel
    """

    names: tuple[str, ...]
    width: int
    height: int
    sum: np.ndarray
    sumsq: np.ndarray
    count: np.ndarray
    discarded: int = 0  # samples dropped because a value was NaN or Inf

    @classmethod
    def empty(cls, names, width: int, height: int) -> "Film":
        s = len(names)
        p = width * height
        return cls(tuple(names), width, height, np.zeros((s, p, 3)), np.zeros((s, p, 3)),
                   np.zeros((s, p), np.int64))

    def slot(self, name: str) -> int:
        return self.names.index(name)

    def reset(self) -> None:
        self.sum[:] = 0.0
        self.sumsq[:] = 0.0
        self.count[:] = 0
        self.discarded = 0

    def mean(self, name: str) -> np.ndarray:
        """(H, W, 3) per-pixel mean; exactly 0 where a pixel has no samples."""
        s = self.slot(name)
        n = self.count[s][:, None]
        m = np.divide(self.sum[s], n, out=np.zeros_like(self.sum[s]), where=n > 0)
        return m.reshape(self.height, self.width, 3)

    def variance(self, name: str) -> np.ndarray:
        """(H, W, 3) unbiased per-sample variance (0 with fewer than 2 samples)."""
        s = self.slot(name)
        n = self.count[s][:, None].astype(np.float64)
        mean = np.divide(self.sum[s], n, out=np.zeros_like(self.sum[s]), where=n > 0)
        var = np.divide(self.sumsq[s] - n * mean * mean, n - 1.0,
                        out=np.zeros_like(self.sum[s]), where=n > 1)
        return np.maximum(var, 0.0).reshape(self.height, self.width, 3)

    def mean_variance(self, name: str) -> np.ndarray:
        """(H, W, 3) variance of the per-pixel mean (variance / samples)."""
        s = self.slot(name)
        n = self.count[s].reshape(self.height, self.width)[..., None].astype(np.float64)
        return np.divide(self.variance(name), n, out=np.zeros((self.height, self.width, 3)), where=n > 0)

    def samples(self, name: str) -> np.ndarray:
        return self.count[self.slot(name)].reshape(self.height, self.width)


@njit(cache=True, parallel=True)
def _film_stats(fsum, fsumsq, count, mean_out, var_out):
    """Per-pixel mean and variance of the mean (float32 outputs) for every slot at once."""
    slots, pixels = count.shape
    for p in prange(pixels):
        for s in range(slots):
            n = count[s, p]
            for c in range(3):
                if n > 0:
                    m = fsum[s, p, c] / n
                    mean_out[s, p, c] = m
                    if n > 1:
                        v = (fsumsq[s, p, c] - n * m * m) / (n - 1.0)
                        var_out[s, p, c] = max(v, 0.0) / n
                    else:
                        var_out[s, p, c] = 0.0
                else:
                    mean_out[s, p, c] = 0.0
                    var_out[s, p, c] = 0.0


def film_stats(film: "Film") -> tuple[np.ndarray, np.ndarray]:
    """(slots, H, W, 3) float32 mean and variance of the mean of every slot of ``film`` in one
    parallel pass (what a progressive display needs each frame)."""
    s = len(film.names)
    mean = np.empty((s, film.width * film.height, 3), np.float32)
    var = np.empty_like(mean)
    _film_stats(film.sum, film.sumsq, film.count, mean, var)
    shape = (s, film.height, film.width, 3)
    return mean.reshape(shape), var.reshape(shape)
