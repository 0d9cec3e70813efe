"""Textures: load sRGB images, decode to linear RGB, pack for the kernels.

Colour images are decoded once at load time with the exact sRGB EOTF (IEC 61966-2-1),
so kernels only ever see linear float64 texels (diffuse, glossy-reflectance and
emission textures alike; data textures such as glTF's metallic-roughness are read
without the transfer function).  All textures of a scene live in
one :class:`tracer.scene.Textures`; row 0 of each image is its top (v = 1).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import SceneError
from .scene import Textures


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """Exact sRGB EOTF: encoded values in [0, 1] to linear values in [0, 1] (float64)."""
    c = np.asarray(encoded, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def image_values(image: Image.Image) -> np.ndarray:
    """(h, w, 3) float64 stored values in [0, 1] of a Pillow image, no transfer function; alpha is
    ignored.  For data textures such as glTF's metallicRoughnessTexture, which are linear."""
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        # 16-bit greyscale PNGs: keep the precision instead of truncating to 8 bits.
        grey = np.asarray(image, dtype=np.float64) / 65535.0
        encoded = np.repeat(grey[..., None], 3, axis=2)
    else:
        encoded = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    return np.clip(encoded, 0.0, 1.0)


def image_to_linear(image: Image.Image) -> np.ndarray:
    """(h, w, 3) float64 linear RGB of an sRGB-encoded Pillow image; alpha is ignored."""
    return srgb_to_linear(image_values(image))


def resample(texels: np.ndarray, height: int, width: int) -> np.ndarray:
    """(height, width, 3) bilinear resampling of (h, w, 3) texels at the new texel centres, with
    the lookup kernel's conventions (texel centres at (i + 0.5) / w, wrap addressing).

    Same size: the texels themselves.  Used to bake textures of different sizes that one material
    reads at the same uv onto one grid.
    """
    texels = np.asarray(texels, dtype=np.float64)
    h, w = texels.shape[:2]
    if (h, w) == (height, width):
        return texels.copy()
    y = (np.arange(height) + 0.5) * h / height - 0.5  # rows from the top; the flip is symmetric
    x = (np.arange(width) + 0.5) * w / width - 0.5
    y0, x0 = np.floor(y).astype(np.int64), np.floor(x).astype(np.int64)
    fy, fx = (y - y0)[:, None, None], (x - x0)[None, :, None]
    r0, r1 = y0 % h, (y0 + 1) % h
    c0, c1 = x0 % w, (x0 + 1) % w
    top = texels[r0][:, c0] * (1 - fx) + texels[r0][:, c1] * fx
    bottom = texels[r1][:, c0] * (1 - fx) + texels[r1][:, c1] * fx
    return top * (1 - fy) + bottom * fy


def load_texture(path: Path, where: str) -> np.ndarray:
    """Read an sRGB PNG/JPEG as (h, w, 3) float64 linear RGB.

    ``where`` names the file and field that referenced the image, for errors.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{where}: file not found: {path}")
    try:
        with Image.open(path) as image:
            image.load()
            texels = image_to_linear(image)
    except (UnidentifiedImageError, OSError) as exc:
        raise SceneError(f"{where}: cannot read image {path}: {exc}") from None
    if texels.shape[0] == 0 or texels.shape[1] == 0:
        raise SceneError(f"{where}: image {path} is empty")
    return texels


def pack_textures(images: list[np.ndarray]) -> Textures:
    """Concatenate (h, w, 3) linear images into one :class:`Textures` (row 0 = top)."""
    if not images:
        return Textures()
    heights = np.array([im.shape[0] for im in images], dtype=np.int64)
    widths = np.array([im.shape[1] for im in images], dtype=np.int64)
    sizes = heights * widths
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    data = np.concatenate([np.ascontiguousarray(im, dtype=np.float64).reshape(-1, 3) for im in images])
    return Textures(data=np.ascontiguousarray(data), offset=offsets, width=widths, height=heights)


class TextureTable:
    """Collects textures while a scene loads; the same file is stored once."""

    def __init__(self) -> None:
        self._index: dict[object, int] = {}
        self._images: list[np.ndarray] = []

    def add_file(self, path: Path, where: str) -> int:
        key = Path(path).resolve()
        if key not in self._index:
            self._index[key] = len(self._images)
            self._images.append(load_texture(path, where))
        return self._index[key]

    def add_image(self, key: object, texels: np.ndarray) -> int:
        """Add already decoded linear texels (e.g. an image embedded in a glTF file)."""
        if key not in self._index:
            self._index[key] = len(self._images)
            self._images.append(np.asarray(texels, dtype=np.float64))
        return self._index[key]

    def image(self, index: int) -> np.ndarray:
        return self._images[index]

    def pack(self) -> Textures:
        return pack_textures(self._images)
