"""Experiment stimuli (paper section 4.1): per view, the eight composites and gold, equalised.

Array level only: :func:`build_stimuli` takes linear component images and the
albedo image and returns the equalised linear images and a manifest;
``pic stimuli`` renders the components and writes PNGs.  Names follow
``metric.model.COMPOSITES`` ("D", "D+ID", ..., "D+ID+IG+IS", "gold"), the
names ``pic scale``/``pic calibrate`` read back from a ranking CSV.
"""
from __future__ import annotations

import numpy as np

from .equalize import equalise, hue_shift, luminance, summary_contrast
from .errors import MetricInputError
from .model import COMPOSITES, INDIRECT_COMPONENTS

# Display: one exposure per set (so the images differ only by their components),
# placing gold's 99th-percentile luminance at this display value before the sRGB curve.
WHITE_PERCENTILE = 99.0
WHITE_LEVEL = 0.9


def compose(components: dict) -> dict[str, np.ndarray]:
    """The eight composites D + subset of (ID, IG, IS), and gold.

    components : D, ID, IG, IS (H, W, 3) linear radiance, and either gold or H
    (gold = D + ID + IG + IS + H).  A component the scene lacks may be zeros.
    """
    for name in ("D",) + INDIRECT_COMPONENTS:
        if name not in components:
            raise MetricInputError(f"stimuli: missing component image {name}")
    d = np.asarray(components["D"], dtype=np.float64)
    parts = {c: np.asarray(components[c], dtype=np.float64) for c in INDIRECT_COMPONENTS}
    for name, img in [("D", d), *parts.items()]:
        if img.shape != d.shape or img.ndim != 3 or img.shape[2] != 3:
            raise MetricInputError(f"stimuli: component {name} has shape {img.shape}, expected {d.shape} (H, W, 3)")
        if not np.all(np.isfinite(img)):
            raise MetricInputError(f"stimuli: component {name} has non-finite pixels")
    out = {}
    for name, inclusion in COMPOSITES.items():
        if name == "gold":
            continue
        img = d.copy()
        for comp, on in zip(INDIRECT_COMPONENTS, inclusion):
            if on:
                img = img + parts[comp]
        out[name] = img
    if "gold" in components:
        out["gold"] = np.asarray(components["gold"], dtype=np.float64)
    else:
        out["gold"] = out["D+ID+IG+IS"] + np.asarray(components.get("H", 0.0), dtype=np.float64)
    return out


def build_stimuli(components: dict, albedo, *, equalise_contrast: bool = True,
                  shift_hue: bool = True) -> tuple[dict[str, np.ndarray], dict]:
    """Equalised linear stimuli and a manifest (per image: inclusion, albedo scale, contrasts).

    Gold (the lowest-contrast image of a set, Appendix A) is the target and is
    left as it is; every composite gets ``s * albedo'`` with ``albedo'`` the
    albedo hue shifted to the mean hue of ID + IG + IS.
    """
    images = compose(components)
    albedo = np.asarray(albedo, dtype=np.float64)
    if albedo.shape != images["gold"].shape:
        raise MetricInputError(f"stimuli: albedo has shape {albedo.shape}, expected {images['gold'].shape}")
    indirect = sum(np.asarray(components[c], dtype=np.float64) for c in INDIRECT_COMPONENTS)
    ambient = hue_shift(albedo, indirect) if shift_hue else albedo
    target = summary_contrast(images["gold"])
    result, entries = {}, {}
    for name, img in images.items():
        entry = {"inclusion": dict(zip(INDIRECT_COMPONENTS, COMPOSITES[name])),
                 "contrast_before": summary_contrast(img)}
        if name == "gold" or not equalise_contrast:
            result[name] = img
            entry.update(albedo_scale=0.0, contrast_after=entry["contrast_before"], reached=True)
        else:
            eq = equalise(img, ambient, target)
            result[name] = eq.image
            entry.update(albedo_scale=eq.scale, contrast_after=eq.contrast_after, reached=eq.reached)
        entries[name] = entry
    manifest = {"target_contrast": target, "hue_shifted": bool(shift_hue),
                "equalised": bool(equalise_contrast), "images": entries}
    return result, manifest


def display_exposure(gold) -> float:
    """The one exposure of a set: gold's 99th-percentile luminance maps to ``WHITE_LEVEL``."""
    lum = luminance(gold)
    top = float(np.percentile(lum, WHITE_PERCENTILE)) if lum.size else 0.0
    return WHITE_LEVEL / top if top > 0 else 1.0


def to_srgb8(image, exposure: float) -> np.ndarray:
    """Linear RGB -> (H, W, 3) uint8 sRGB (IEC 61966-2-1 curve, clipped to [0, 1])."""
    x = np.clip(np.asarray(image, dtype=np.float64) * exposure, 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)
