"""Writing images: linear EXR (float32) and tone-mapped sRGB PNG."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image

from metric.colour import LUMINANCE_709

# Display exposures in stops: 2^64 (1.8e19) is far beyond any scene's range, and 2^x stays finite.
MAX_EXPOSURE_STOPS = 64.0


def write_exr(path: Path, image: np.ndarray) -> None:
    """image : (H, W, 3) or (H, W) linear values; stored as float32 RGB (or Y)."""
    a = np.ascontiguousarray(np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0), dtype=np.float32)
    channels = {"RGB": a} if a.ndim == 3 else {"Y": a}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, channels).write(str(path))


def read_exr(path: Path) -> np.ndarray:
    f = OpenEXR.File(str(path))
    ch = f.channels()
    key = "RGB" if "RGB" in ch else next(iter(ch))
    return np.array(ch[key].pixels, dtype=np.float64)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB OETF on [0, 1] values."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def auto_exposure(image: np.ndarray, percentile: float = 97.0, target: float = 0.85) -> float:
    """Scale that maps the ``percentile`` luminance of ``image`` to ``target`` (1 for a black image)."""
    lum = np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0) @ LUMINANCE_709
    ref = float(np.percentile(lum, percentile)) if lum.size else 0.0
    return target / ref if ref > 0.0 else 1.0


def preview_exposure(image: np.ndarray, percentile: float = 97.0, target: float = 0.85) -> float | None:
    """Scale that shows ``image`` on its own: the ``percentile`` luminance of its lit pixels
    (luminance > 0) maps to ``target``.  Taken over the lit pixels only, a component that
    lights a few pixels (a small mirror, a caustic) is exposed for them, not left black by a
    percentile that falls on the unlit rest; the percentile, not the maximum, keeps a few
    fireflies from darkening the rest.  None when no pixel is lit (an all-zero image)."""
    lum = np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=0.0, neginf=0.0) @ LUMINANCE_709
    lit = lum[lum > 0.0]
    if lit.size == 0:
        return None
    ref = float(np.percentile(lit, percentile))
    return target / ref if ref > 0.0 and np.isfinite(target / ref) else None


def tonemap(image: np.ndarray, scale: float) -> np.ndarray:
    """(H, W, 3) linear radiance -> (H, W, 3) uint8 sRGB after multiplying by ``scale``."""
    x = np.nan_to_num(np.asarray(image, np.float64) * scale, nan=0.0, posinf=1.0, neginf=0.0)
    return np.round(srgb_encode(x) * 255.0).astype(np.uint8)


def write_png(path: Path, image: np.ndarray, scale: float = 1.0) -> None:
    """Tone-mapped PNG of a linear (H, W, 3) image, or an 8-bit array written as is."""
    arr = image if image.dtype == np.uint8 else tonemap(image, scale)
    Image.fromarray(arr).save(str(path))
