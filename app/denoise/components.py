"""Denoising by component: each component's image denoised by Open Image Denoise with the
guides that fit the light it holds, then composited.  The raw films are never changed: the
denoised images are a view of them.

**Guides** (all from G-buffers: one ray through each pixel centre, so they are noise-free and
OIDN is told so, ``cleanAux``; they are not antialiased, so at silhouettes they are a little
sharper than the colour):

- D and ID are *demodulated*: divided by the visible diffuse albedo rho_d (per channel, where
  it is not zero), denoised as irradiance, and multiplied back, so that texture detail never
  passes through the denoiser.  Their albedo guide is then white where a surface is hit (the
  colour holds no texture any more) and the normal guide the visible shading normal.
- IG likewise, demodulated by the visible glossy albedo rho_hg + rho_lg.
- IS (light seen through a mirror or glass) is guided by what the mirror shows: one ray per
  mirror pixel, reflected about the visible normal (glass: continued straight through, a
  thin-pane view of what lies behind), gives the albedo (times rho_s) and normal of the
  surface it meets.  No demodulation.
- H (hybrid paths) is denoised as a whole with the visible surface's albedo (every lobe's,
  clipped to 1) and normal.

Pixels where the camera ray leaves the scene keep their raw values (the environment seen
directly is not noisy), and so do emitters seen directly (their light in D is exact per camera
ray; the denoiser sees it clamped, so that it does not spread into the pixels around).
``denoise_gold`` is the baseline a user of another renderer gets: the composite denoised as
one image with the visible albedo and normal.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .oidn_filter import QUALITIES, shared

DEMODULATED = {"D": "rho_d", "ID": "rho_d", "IG": "glossy"}
ALBEDO_FLOOR = 1e-3  # below this a channel is not demodulated (its light is not a texture's)


@dataclass
class Guides:
    """What OIDN is given for one component: (H, W, 3) albedo and normal guides, and the
    albedo the colour is divided by before and multiplied by after (None: not demodulated)."""

    albedo: np.ndarray
    normal: np.ndarray
    demodulate: np.ndarray | None = None


@dataclass
class Denoised:
    """Denoised images per component and their composite ``gold`` ((H, W, 3) float32 each),
    with the seconds each took (guides included) and the quality used."""

    images: dict[str, np.ndarray]
    seconds: dict[str, float]
    quality: str
    guides: dict[str, str] = field(default_factory=dict)

    @property
    def total_seconds(self) -> float:
        return float(sum(self.seconds.values()))


def _hit(gbuffer) -> np.ndarray:
    return np.asarray(gbuffer.material_id) >= 0


def visible_albedo(gbuffer) -> np.ndarray:
    """(H, W, 3) every lobe's reflectance at the visible point, clipped to [0, 1]."""
    total = gbuffer.rho_d + gbuffer.rho_hg + gbuffer.rho_lg + gbuffer.rho_s
    return np.clip(total, 0.0, 1.0)


def mirror_guides(scene, camera, gbuffer) -> tuple[np.ndarray, np.ndarray]:
    """(albedo, normal) guides of what visible mirrors and glass show: at each pixel whose
    material has a specular lobe, the surface met by the camera ray reflected about the visible
    normal (glass: continued straight through), its albedo times rho_s and its normal;
    elsewhere the visible surface's own (module docstring)."""
    from tracer import lobes as L
    from tracer.gbuffer import gbuffer_of_rays
    from tracer.projection import pixel_points

    h, w = gbuffer.material_id.shape
    albedo = visible_albedo(gbuffer).reshape(-1, 3).copy()
    normal = np.asarray(gbuffer.normal, np.float64).reshape(-1, 3).copy()
    rho_s = np.asarray(gbuffer.rho_s, np.float64).reshape(-1, 3)
    mat = np.asarray(gbuffer.material_id).reshape(-1)
    mirror = (mat >= 0) & np.any(rho_s > 0.0, axis=1)
    if not mirror.any():
        return albedo.reshape(h, w, 3), normal.reshape(h, w, 3)
    points, dirs = pixel_points(camera, gbuffer.depth)
    p, d, n = points[mirror], dirs[mirror], normal[mirror]
    glass = np.asarray(scene.materials)[mat[mirror], L.SPECULAR_MODEL] == L.DIELECTRIC
    reflected = d - 2.0 * np.einsum("ij,ij->i", d, n)[:, None] * n
    out_dir = np.where(glass[:, None], d, reflected)
    out_dir /= np.maximum(np.linalg.norm(out_dir, axis=1), 1e-30)[:, None]
    side = np.where(glass, -1.0, 1.0)[:, None]  # n faces the camera: glass continues behind it
    origins = p + side * (4.0 * float(scene.epsilon)) * n
    seen = gbuffer_of_rays(scene, origins, out_dir)
    hit = seen.material_id.reshape(-1) >= 0
    seen_albedo = np.where(hit[:, None], visible_albedo(seen).reshape(-1, 3), 1.0)
    albedo[mirror] = np.clip(rho_s[mirror] * seen_albedo, 0.0, 1.0)
    normal[mirror] = np.where(hit[:, None], seen.normal.reshape(-1, 3), 0.0)
    return albedo.reshape(h, w, 3), normal.reshape(h, w, 3)


def component_guides(component: str, scene, camera, gbuffer, _mirror=None) -> Guides:
    """The guides of one component (module docstring)."""
    hit = _hit(gbuffer)[..., None]
    normal = np.asarray(gbuffer.normal, np.float64)
    if component in DEMODULATED:
        rho = gbuffer.rho_d if DEMODULATED[component] == "rho_d" else gbuffer.rho_hg + gbuffer.rho_lg
        demod = np.where(np.asarray(rho) > ALBEDO_FLOOR, rho, 1.0)
        white = np.where(hit, 1.0, 0.0) * np.ones(normal.shape)
        return Guides(white, normal, demod)
    if component == "IS":
        albedo, n = mirror_guides(scene, camera, gbuffer) if _mirror is None else _mirror
        return Guides(albedo, n)
    return Guides(visible_albedo(gbuffer), normal)


GUIDE_NAMES = {"D": "demodulated by rho_d; white albedo, visible normal",
               "ID": "demodulated by rho_d; white albedo, visible normal",
               "IG": "demodulated by rho_hg + rho_lg; white albedo, visible normal",
               "IS": "albedo x rho_s and normal of what the mirror or glass shows",
               "H": "visible albedo and normal"}


def emitter_pixels(scene, gbuffer) -> np.ndarray:
    """(H, W) bool: the visible material emits (its light seen directly is in D, exact per
    camera ray, and far brighter than anything it lights)."""
    from tracer import lobes as L

    mat = np.asarray(gbuffer.material_id)
    emits = np.any(np.asarray(scene.materials)[:, L.EMIT:L.EMIT + 3] > 0.0, axis=1)
    return (mat >= 0) & emits[np.maximum(mat, 0)]


def denoise_image(image: np.ndarray, guides: Guides, gbuffer, quality: str, oidn=None,
                  keep: np.ndarray | None = None) -> np.ndarray:
    """One component's (H, W, 3) image denoised with its guides; raw where nothing is hit and
    at the ``keep`` pixels ((H, W) bool: emitters seen directly, ``emitter_pixels``), whose
    values the denoiser sees clamped to the 99.9th percentile of the rest so that their light
    does not spread into their neighbours."""
    oidn = shared() if oidn is None else oidn
    x = np.asarray(image, np.float64)
    if not np.any(x > 0.0):
        return np.zeros(x.shape, np.float32)
    src = x / guides.demodulate if guides.demodulate is not None else x.copy()
    raw = ~_hit(gbuffer)
    if keep is not None and keep.any():
        raw = raw | keep
        rest = src[~raw]
        if rest.size:
            src[keep] = np.minimum(src[keep], np.percentile(rest, 99.9, axis=0))
    y = oidn.run(src, guides.albedo, guides.normal, quality=quality, clean_aux=True).astype(np.float64)
    if guides.demodulate is not None:
        y *= guides.demodulate
    y[raw] = x[raw]
    return y.astype(np.float32)


def denoise_components(means: dict, scene, camera, gbuffer, quality: str = "fast", oidn=None) -> Denoised:
    """Every component of ``means`` ((H, W, 3) each) denoised with its own guides, and their
    sum as ``gold``."""
    if quality not in QUALITIES:
        raise ValueError(f"denoise quality {quality!r}: choose from {', '.join(QUALITIES)}")
    images, seconds, names = {}, {}, {}
    mirror = None
    keep = emitter_pixels(scene, gbuffer)
    for c, img in means.items():
        t0 = time.perf_counter()
        if c == "IS" and mirror is None:
            mirror = mirror_guides(scene, camera, gbuffer)
        g = component_guides(c, scene, camera, gbuffer, _mirror=mirror)
        images[c] = denoise_image(img, g, gbuffer, quality, oidn, keep=keep)
        seconds[c] = time.perf_counter() - t0
        names[c] = GUIDE_NAMES.get(c, "visible albedo and normal")
    gold = np.zeros(next(iter(means.values())).shape, np.float64)
    for img in images.values():
        gold += img
    images["gold"] = gold.astype(np.float32)
    return Denoised(images, seconds, quality, names)


def denoise_gold(gold: np.ndarray, gbuffer, quality: str = "fast", oidn=None, scene=None) -> np.ndarray:
    """The composite denoised as one image with the visible albedo and normal (what a user of
    a renderer without components gets); raw where nothing is hit (and, given ``scene``, at
    emitters seen directly, as ``denoise_components``)."""
    g = Guides(visible_albedo(gbuffer), np.asarray(gbuffer.normal, np.float64))
    keep = emitter_pixels(scene, gbuffer) if scene is not None else None
    return denoise_image(gold, g, gbuffer, quality, oidn, keep=keep)
