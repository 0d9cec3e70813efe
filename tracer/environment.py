"""The environment: the radiance of rays that leave the scene (docs/design.md, section 2, "Lights").

Three kinds, one :class:`Environment`:

* a **constant** radiance (the scene file's ``environment = [r, g, b]``, ``--env R,G,B``);
* a **sky**: a smooth gradient in the world up (+y), L(d) = ground + (zenith - ground) (1 + d_y) / 2.
  The **default sky** (:func:`default_sky`) lights a scene that has no emitters and a black
  environment: zenith 1, ground 0.25 (grey, so the materials keep their colours);
* an **equirectangular map** (Radiance ``.hdr`` or OpenEXR ``.exr``, width = 2 x height), read by
  :func:`read_env_map`, times ``scale``, turned by ``rotate`` degrees about +y; Mitsuba 3's
  ``envmap`` convention (``tracer.env_kernels``).

Next-event estimation samples a constant or sky cosine-weighted about the shading normal and a map
by a piecewise-constant 2D distribution over its texels with weights luminance x sin(theta)
(the luminance of the 3 x 3 neighbourhood's brightest texel, so that every direction the bilinear
lookup gives light has a positive density).  Both are combined with BSDF sampling by the power
heuristic.  :func:`selection_probability` splits next-event estimation between the environment and
the emissive triangles by estimated power.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from metric.colour import LUMINANCE_709

from . import env_kernels as K
from .errors import SceneError
from .scene import MAX_RADIANCE

DEFAULT_ZENITH = 1.0
DEFAULT_GROUND = 0.25
# Bounds of the environment's share of next-event estimation when triangles emit too. The power
# estimate ignores occlusion, so a sky seen only through a room's window (the kitchen's) is
# overestimated: the triangles, which the scene's author placed, keep most of it (at least
# 1 - MAX_SELECT), and BSDF sampling (MIS) finds a broad sky well on its own.
MIN_SELECT, MAX_SELECT = 0.02, 0.1
ENV_MAP_SUFFIXES = (".hdr", ".pic", ".exr")


@dataclass
class Environment:
    """kind: "constant", "sky" or "map" (a black constant is no light at all)."""

    kind: str = "constant"
    radiance: np.ndarray = field(default_factory=lambda: np.zeros(3))  # constant
    zenith: np.ndarray = field(default_factory=lambda: np.zeros(3))  # sky
    ground: np.ndarray = field(default_factory=lambda: np.zeros(3))  # sky
    texels: np.ndarray | None = None  # map: (h, 2h, 3) float64 linear radiance, scale applied, row 0 = up
    scale: float = 1.0
    rotate_deg: float = 0.0
    source: str | None = None  # map: the file, as shown in messages
    default: bool = False  # the default sky given to a scene without lights

    # ---------------------------------------------------------------- constructors
    @classmethod
    def constant(cls, rgb) -> "Environment":
        return cls("constant", radiance=np.asarray(rgb, np.float64).reshape(3).copy())

    @classmethod
    def sky(cls, zenith, ground) -> "Environment":
        return cls("sky", zenith=np.broadcast_to(np.asarray(zenith, np.float64), 3).copy(),
                   ground=np.broadcast_to(np.asarray(ground, np.float64), 3).copy())

    @classmethod
    def from_map(cls, path, *, scale: float = 1.0, rotate_deg: float = 0.0, where: str | None = None,
                 shown: str | None = None) -> "Environment":
        """Read an equirectangular map; every problem is a one-line :class:`SceneError` naming the file."""
        shown = shown or str(path)
        prefix = f"{where}: " if where else ""
        if not (math.isfinite(scale) and scale >= 0):
            raise SceneError(f"{prefix}{shown}: environment map scale must be a finite number >= 0, got {scale}")
        if not math.isfinite(rotate_deg):
            raise SceneError(f"{prefix}{shown}: environment map rotation must be finite, got {rotate_deg}")
        texels = read_env_map(path, f"{prefix}{shown}")
        peak = float(texels.max()) * float(scale) if texels.size else 0.0
        if not peak <= MAX_RADIANCE:  # before the product, which can overflow
            raise SceneError(f"{prefix}{shown}: environment map: its brightest texel times the scale {scale:g} "
                             f"is {peak:.4g}, beyond the supported range (at most {MAX_RADIANCE:g} per channel)")
        return cls("map", texels=texels * float(scale), scale=float(scale), rotate_deg=float(rotate_deg),
                   source=shown)

    # ---------------------------------------------------------------- queries
    def peak_radiance(self) -> float:
        """The largest radiance of any channel in any direction (inf or NaN when it overflowed)."""
        if self.kind == "constant":
            return float(np.max(self.radiance))
        if self.kind == "sky":
            return float(max(np.max(self.zenith), np.max(self.ground)))
        return float(np.max(self.texels)) if self.texels is not None and self.texels.size else 0.0

    @property
    def is_black(self) -> bool:
        if self.kind == "constant":
            return not np.any(self.radiance > 0)
        if self.kind == "sky":
            return not (np.any(self.zenith > 0) or np.any(self.ground > 0))
        return self.texels is None or not np.any(self.texels > 0)

    def describe(self) -> str:
        if self.kind == "constant":
            return f"constant {np.round(self.radiance, 6).tolist()}"
        if self.kind == "sky":
            return (f"sky: zenith {np.round(self.zenith, 6).tolist()}, ground {np.round(self.ground, 6).tolist()}, "
                    "a gradient in +y")
        h, w = self.texels.shape[:2]
        return f"map {self.source} ({w}x{h}, scale {self.scale:g}, rotated {self.rotate_deg:g} degrees about +y)"

    def summary(self) -> dict:
        """A JSON-ready description (summary files)."""
        out: dict = {"kind": self.kind, "default": self.default}
        if self.kind == "constant":
            out["radiance"] = self.radiance.tolist()
        elif self.kind == "sky":
            out.update(zenith=self.zenith.tolist(), ground=self.ground.tolist(), up=[0.0, 1.0, 0.0])
        else:
            out.update(file=self.source, scale=self.scale, rotate_deg=self.rotate_deg,
                       size=[int(self.texels.shape[1]), int(self.texels.shape[0])])
        return out

    def integral_luminance(self) -> float:
        """Integral of the luminance over the sphere of directions (sr)."""
        if self.kind == "constant":
            return 4.0 * math.pi * float(self.radiance @ LUMINANCE_709)
        if self.kind == "sky":
            return 2.0 * math.pi * float((self.zenith + self.ground) @ LUMINANCE_709)
        h, w = self.texels.shape[:2]
        theta = (np.arange(h) + 0.5) / h * math.pi
        lum = np.clip(self.texels @ LUMINANCE_709, 0.0, None)
        return float((lum.sum(axis=1) * np.sin(theta)).sum() * (2.0 * math.pi / w) * (math.pi / h))

    def radiance_of(self, directions: np.ndarray) -> np.ndarray:
        """(n, 3) radiance along unit ``directions`` (n, 3) (the kernel's lookup, for tests)."""
        params, texels, _, _ = self.kernel_arrays(0.0)
        d = np.ascontiguousarray(np.asarray(directions, np.float64).reshape(-1, 3))
        out = np.zeros_like(d)
        K.env_radiance_batch(params, texels, d, out)
        return out

    def sample_map(self, u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(directions (n, 3), solid-angle pdfs (n,)) the map's next-event sampler gives for uniforms
        u1, u2 (the kernel's own code; pdf 0 marks a rejected sample)."""
        params, _, row_cdf, col_cdf = self.kernel_arrays(1.0)
        u1 = np.ascontiguousarray(u1, np.float64)
        dirs = np.zeros((u1.shape[0], 3))
        pdf = np.zeros(u1.shape[0])
        K.map_sample_batch(params, row_cdf, col_cdf, u1, np.ascontiguousarray(u2, np.float64), dirs, pdf)
        return dirs, pdf

    def map_pdf(self, directions: np.ndarray) -> np.ndarray:
        """(n,) solid-angle density of :meth:`sample_map` at unit ``directions``."""
        params, _, row_cdf, col_cdf = self.kernel_arrays(1.0)
        d = np.ascontiguousarray(np.asarray(directions, np.float64).reshape(-1, 3))
        out = np.zeros(d.shape[0])
        K.map_pdf_batch(params, row_cdf, col_cdf, d, out)
        return out

    # ---------------------------------------------------------------- kernels
    def sampling_weights(self) -> np.ndarray:
        """(h, w) weights of the map's piecewise-constant sampling distribution."""
        lum = np.clip(self.texels @ LUMINANCE_709, 0.0, None)
        h, w = lum.shape
        # Brightest of the 3 x 3 neighbourhood (wrapping in u, clamped in v): the bilinear lookup
        # spreads a texel's light half a texel into its neighbours, which must have density too.
        padded = np.concatenate([lum[:1], lum, lum[-1:]], axis=0)
        padded = np.concatenate([padded[:, -1:], padded, padded[:, :1]], axis=1)
        dilated = np.max([padded[a:a + h, b:b + w] for a in range(3) for b in range(3)], axis=0)
        theta = (np.arange(h) + 0.5) / h * math.pi
        return dilated * np.sin(theta)[:, None]

    def kernel_arrays(self, select: float):
        """(params, texels (n, 3), row_cdf (h,), col_cdf (h * w,)) for ``tracer.env_kernels``;
        ``select`` is the probability that next-event estimation picks the environment."""
        params = np.zeros(K.ENV_N)
        params[K.ENV_SELECT] = select
        params[K.ENV_COS] = 1.0
        params[K.ENV_UP + 1] = 1.0
        texels = np.zeros((1, 3))
        row_cdf = np.ones(1)
        col_cdf = np.ones(1)
        if self.is_black:
            params[K.ENV_KIND] = K.ENV_NONE
            params[K.ENV_SELECT] = 0.0
        elif self.kind in ("constant", "sky"):
            params[K.ENV_KIND] = K.ENV_SKY
            zenith, ground = (self.radiance, self.radiance) if self.kind == "constant" else (self.zenith, self.ground)
            params[K.ENV_ZENITH:K.ENV_ZENITH + 3] = zenith
            params[K.ENV_GROUND:K.ENV_GROUND + 3] = ground
        else:
            h, w = self.texels.shape[:2]
            params[K.ENV_KIND] = K.ENV_MAP
            params[K.ENV_WIDTH] = w
            params[K.ENV_HEIGHT] = h
            a = math.radians(self.rotate_deg)
            params[K.ENV_COS] = math.cos(a)
            params[K.ENV_SIN] = math.sin(a)
            texels = np.ascontiguousarray(self.texels.reshape(-1, 3), np.float64)
            row_cdf, col_cdf = _distribution(self.sampling_weights())
        return params, texels, row_cdf, col_cdf


def _distribution(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marginal CDF over rows and conditional CDFs over each row's columns (a row of zeros gets a
    uniform conditional; it is never picked)."""
    h, w = weights.shape
    rows = weights.sum(axis=1)
    total = rows.sum()
    row_cdf = np.cumsum(rows / total) if total > 0 else (np.arange(1, h + 1) / h)
    row_cdf[-1] = 1.0
    col = np.where(rows[:, None] > 0, weights / np.where(rows > 0, rows, 1.0)[:, None], 1.0 / w)
    col_cdf = np.cumsum(col, axis=1)
    col_cdf[:, -1] = 1.0
    return np.ascontiguousarray(row_cdf), np.ascontiguousarray(col_cdf.reshape(-1))


def default_sky() -> Environment:
    env = Environment.sky(DEFAULT_ZENITH, DEFAULT_GROUND)
    env.default = True
    return env


def selection_probability(env: Environment, triangle_power: float, radius: float) -> float:
    """Probability that next-event estimation samples the environment rather than a triangle.

    By estimated power: a triangle emits pi L A (one side), the environment pi r^2 times the
    integral of its luminance over the sphere (the flux through the scene's bounding sphere of
    radius r); clamped to [MIN_SELECT, MAX_SELECT] when both kinds of light exist, because the
    estimate ignores occlusion (see there).  Any positive split is unbiased; MIS uses the same
    one.
    """
    if env.is_black:
        return 0.0
    if triangle_power <= 0.0:
        return 1.0
    phi_env = math.pi * radius * radius * env.integral_luminance()
    phi_tri = math.pi * triangle_power
    if not (phi_env > 0 and math.isfinite(phi_env)):
        return MIN_SELECT
    return float(min(MAX_SELECT, max(MIN_SELECT, phi_env / (phi_env + phi_tri))))


# ---------------------------------------------------------------------- reading maps
def read_env_map(path, where: str) -> np.ndarray:
    """(h, w, 3) float64 linear RGB of an equirectangular ``.hdr`` (Radiance RGBE) or ``.exr`` file.

    ``where`` starts every error message.  Refused: a missing or unreadable file, an aspect other
    than 2:1, non-finite or negative texels.
    """
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{where}: environment map not found")
    suffix = path.suffix.lower()
    if suffix == ".exr":
        texels = _read_exr(path, where)
    elif suffix in (".hdr", ".pic"):
        texels = read_rgbe(path, where)
    else:
        raise SceneError(f"{where}: unsupported environment map format {path.suffix!r} "
                         "(expected .hdr or .exr)")
    h, w = texels.shape[:2]
    if h == 0 or w != 2 * h:
        raise SceneError(f"{where}: environment map is {w}x{h}; an equirectangular map must be twice as wide "
                         "as it is tall")
    if not np.all(np.isfinite(texels)):
        raise SceneError(f"{where}: environment map has non-finite texels")
    if np.any(texels < 0):
        raise SceneError(f"{where}: environment map has negative texels (min {texels.min():g})")
    return texels


def _read_exr(path: Path, where: str) -> np.ndarray:
    import OpenEXR

    try:
        f = OpenEXR.File(str(path))
        channels = f.channels()
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises plain RuntimeErrors for broken files
        raise SceneError(f"{where}: cannot read OpenEXR: {str(exc).splitlines()[0] if str(exc) else exc}") from None
    if "RGB" in channels:
        data = np.asarray(channels["RGB"].pixels, np.float64)
    elif "RGBA" in channels:
        data = np.asarray(channels["RGBA"].pixels, np.float64)[..., :3]
    elif all(c in channels for c in "RGB"):
        data = np.stack([np.asarray(channels[c].pixels, np.float64) for c in "RGB"], axis=-1)
    elif "Y" in channels:
        y = np.asarray(channels["Y"].pixels, np.float64)
        data = np.repeat(y[..., None], 3, axis=-1)
    else:
        raise SceneError(f"{where}: OpenEXR file has no R, G, B (or Y) channels (has {', '.join(channels)})")
    if data.ndim != 3 or data.shape[2] != 3:
        raise SceneError(f"{where}: OpenEXR file has an unexpected layout {data.shape}")
    return np.ascontiguousarray(data)


def read_rgbe(path: Path, where: str) -> np.ndarray:
    """A Radiance RGBE (``.hdr``) file as (h, w, 3) float64: header, ``-Y h +X w`` resolution line,
    flat or run-length-encoded scanlines (the adaptive RLE of Radiance and most writers).

    Only the standard orientation is read; ``EXPOSURE`` lines divide the values as Radiance's
    own tools do; the XYZE format is refused.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SceneError(f"{where}: cannot read: {exc.strerror}") from None
    if not (data.startswith(b"#?") or data.startswith(b"#?RADIANCE") or data.startswith(b"#?RGBE")):
        raise SceneError(f"{where}: not a Radiance HDR file (no #? header)")
    pos = 0
    exposure = 1.0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise SceneError(f"{where}: Radiance HDR header does not end")
        line = data[pos:end].strip()
        pos = end + 1
        if not line:
            break
        if line.startswith(b"FORMAT=") and line[7:].strip() != b"32-bit_rle_rgbe":
            raise SceneError(f"{where}: Radiance HDR format {line[7:].decode(errors='replace')} is not supported "
                             "(only 32-bit_rle_rgbe)")
        if line.startswith(b"EXPOSURE="):
            try:
                exposure *= float(line[9:])
            except ValueError:
                raise SceneError(f"{where}: bad EXPOSURE line in the Radiance HDR header") from None
    end = data.find(b"\n", pos)
    parts = data[pos:end if end >= 0 else len(data)].split()
    if len(parts) != 4 or parts[0] != b"-Y" or parts[2] != b"+X":
        shown = data[pos:end].decode(errors="replace")
        raise SceneError(f"{where}: Radiance HDR resolution line {shown!r} is not supported (expected -Y H +X W)")
    try:
        h, w = int(parts[1]), int(parts[3])
    except ValueError:
        raise SceneError(f"{where}: bad Radiance HDR resolution line") from None
    if h <= 0 or w <= 0 or h * w > (1 << 28):
        raise SceneError(f"{where}: Radiance HDR size {w}x{h} is out of range")
    body = np.frombuffer(data, np.uint8, offset=end + 1)
    rgbe = np.zeros((h, w, 4), np.uint8)
    status = _decode_rgbe(body, rgbe)
    if status != 0:
        raise SceneError(f"{where}: Radiance HDR data is truncated or corrupt (scanline {status - 1})")
    e = rgbe[..., 3].astype(np.int32)
    # m / 256 * 2^(e - 128), the decoding of Ward's rgbe.c (and stb_image, Mitsuba): 1.0 reads back as 1.0.
    f = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    out = rgbe[..., :3].astype(np.float64) * f[..., None]
    out[e == 0] = 0.0
    if exposure > 0 and exposure != 1.0:
        out /= exposure
    return out


@njit(cache=True)
def _decode_rgbe(body, out):
    """Decode scanlines into out (h, w, 4); 0 on success, 1 + the failing scanline otherwise."""
    h, w = out.shape[0], out.shape[1]
    n = body.shape[0]
    p = 0
    for y in range(h):
        if p + 4 > n:
            return 1 + y
        if 8 <= w < 32768 and body[p] == 2 and body[p + 1] == 2 and (body[p + 2] & 0x80) == 0:
            if (np.int64(body[p + 2]) << 8 | np.int64(body[p + 3])) != w:
                return 1 + y
            p += 4
            for c in range(4):
                x = 0
                while x < w:
                    if p >= n:
                        return 1 + y
                    count = np.int64(body[p])
                    p += 1
                    if count > 128:
                        count -= 128
                        if count > w - x or p >= n:
                            return 1 + y
                        value = body[p]
                        p += 1
                        for k in range(count):
                            out[y, x + k, c] = value
                    else:
                        if count == 0 or count > w - x or p + count > n:
                            return 1 + y
                        for k in range(count):
                            out[y, x + k, c] = body[p + k]
                        p += count
                    x += count
        else:  # flat (or old-style RLE, not supported beyond flat pixels)
            if p + 4 * w > n:
                return 1 + y
            for x in range(w):
                for c in range(4):
                    out[y, x, c] = body[p + 4 * x + c]
            p += 4 * w
    return 0
