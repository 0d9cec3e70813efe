"""Intel Open Image Denoise through ``pyoidn``: one device for the process and one committed
filter per image layout, reused from call to call.

OIDN's filter ``commit`` (which plans the network for an image size and set of guides) costs
as much as a denoise at small sizes, so a filter is kept per (width, height, guides, quality,
clean_aux) with its own float32 input and output arrays bound once; a call copies the
images in and executes.  Calls are serialised by a lock (a filter is not reentrant); the
device's threads are set once, before its commit (``set_threads``).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

QUALITIES = ("fast", "balanced", "high")


class DenoiserUnavailable(RuntimeError):
    """pyoidn (Open Image Denoise) cannot be loaded on this machine."""


def _pyoidn():
    try:
        import pyoidn
    except Exception as exc:  # ImportError, or the shared library failing to load
        raise DenoiserUnavailable(f"Open Image Denoise is not available (pyoidn: {exc}); "
                                  "reinstall pic with `make install` or `pip install pyoidn`") from None
    return pyoidn


@dataclass
class _Bound:
    flt: object
    color: np.ndarray
    albedo: np.ndarray | None
    normal: np.ndarray | None
    output: np.ndarray


class OIDN:
    """The process's denoiser: ``run(color, albedo, normal)`` returns the denoised color."""

    def __init__(self):
        self._lock = threading.Lock()
        self._device = None
        self._threads = 0  # 0: OIDN's default (every core)
        self._filters: dict[tuple, _Bound] = {}

    def set_threads(self, n: int) -> None:
        """Threads the device uses (0: every core); only before the first call."""
        with self._lock:
            if self._device is not None and n != self._threads:
                raise RuntimeError("OIDN threads are fixed once the device exists")
            self._threads = int(n)

    def _get_device(self):
        if self._device is None:
            pyoidn = _pyoidn()
            device = pyoidn.Device()
            if self._threads > 0:
                device.set_int("numThreads", self._threads)
            device.commit()
            err = device.get_error()
            if err:
                raise DenoiserUnavailable(f"Open Image Denoise: the CPU device failed: {err}")
            self._device = device
        return self._device

    def _bound(self, shape, has_albedo: bool, has_normal: bool, quality: str, clean_aux: bool) -> _Bound:
        key = (shape, has_albedo, has_normal, quality, clean_aux)
        b = self._filters.get(key)
        if b is not None:
            return b
        pyoidn = _pyoidn()
        device = self._get_device()
        flt = pyoidn.Filter(device, pyoidn.OIDN_FILTER_TYPE_RT)
        color = np.zeros(shape, np.float32)
        output = np.zeros(shape, np.float32)
        albedo = np.zeros(shape, np.float32) if has_albedo else None
        normal = np.zeros(shape, np.float32) if has_normal else None
        f3 = pyoidn.OIDN_FORMAT_FLOAT3
        flt.set_image(pyoidn.OIDN_IMAGE_COLOR, color, f3)
        if albedo is not None:
            flt.set_image(pyoidn.OIDN_IMAGE_ALBEDO, albedo, f3)
        if normal is not None:
            flt.set_image(pyoidn.OIDN_IMAGE_NORMAL, normal, f3)
        flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, output, f3)
        flt.set_bool("hdr", True)
        flt.set_bool("cleanAux", bool(clean_aux))
        flt.set_quality({"fast": pyoidn.OIDN_QUALITY_FAST, "balanced": pyoidn.OIDN_QUALITY_BALANCED,
                         "high": pyoidn.OIDN_QUALITY_HIGH}[quality])
        flt.commit()
        err = device.get_error()
        if err:
            raise RuntimeError(f"Open Image Denoise: filter set-up failed: {err}")
        b = _Bound(flt, color, albedo, normal, output)
        self._filters[key] = b
        return b

    def run(self, color: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None, *,
            quality: str = "fast", clean_aux: bool = True) -> np.ndarray:
        """Denoise ``color`` ((H, W, 3) linear HDR radiance, finite, >= 0) with optional guides:
        ``albedo`` in [0, 1] and ``normal`` in [-1, 1] (OIDN takes a normal only with an
        albedo).  ``clean_aux``: the guides are noise-free (OIDN then does not prefilter
        them).  Returns a new (H, W, 3) float32 array."""
        if quality not in QUALITIES:
            raise ValueError(f"denoise quality {quality!r}: choose from {', '.join(QUALITIES)}")
        color = np.asarray(color)
        if color.ndim != 3 or color.shape[2] != 3 or min(color.shape[:2]) == 0:
            raise ValueError(f"denoise: color must be (H, W, 3), got {color.shape}")
        if normal is not None and albedo is None:
            raise ValueError("denoise: a normal guide needs an albedo guide (OIDN)")
        for name, g in (("albedo", albedo), ("normal", normal)):
            if g is not None and np.shape(g) != color.shape:
                raise ValueError(f"denoise: {name} has shape {np.shape(g)}, color {color.shape}")
        with self._lock:
            b = self._bound(color.shape, albedo is not None, normal is not None, quality, clean_aux)
            np.copyto(b.color, np.nan_to_num(color, nan=0.0, posinf=0.0, neginf=0.0), casting="unsafe")
            np.maximum(b.color, 0.0, out=b.color)
            if albedo is not None:
                np.copyto(b.albedo, np.clip(albedo, 0.0, 1.0), casting="unsafe")
            if normal is not None:
                np.copyto(b.normal, np.clip(normal, -1.0, 1.0), casting="unsafe")
            b.flt.execute()
            err = self._device.get_error()
            if err:
                raise RuntimeError(f"Open Image Denoise: {err}")
            return b.output.copy()


_SHARED = OIDN()


def shared() -> OIDN:
    """The process's one OIDN device and filters."""
    return _SHARED
