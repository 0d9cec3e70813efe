"""Contrast and hue equalisation of experiment stimuli (paper Appendix A, eqs 15-16).

Composites that lack indirect light look more contrasty than gold.  Each
composite gets an "ambient" term ``s * albedo`` (the albedo image: the diffuse
reflectance of the visible surfaces), with ``s`` found by binary search so that
the composite's summary contrast matches gold's.  Before that, the albedo image
is hue shifted to the mean hue of the indirect components, so the ambient term
has the colour of the light it stands in for.

Contrast (Peli 1991): luminance ``L`` (Rec. 709) -> a mip-map pyramid (2x2 box
averages) -> at each level j, ``C_ij = (L'_ij - L_ij) / L'_ij`` (eq 15) with
``L'`` the next coarser level upsampled bilinearly -> ``C = sum_j W_j sum_i
|C_ij|`` with ``W_j = (B_w B_h) / (C_w C_h)`` (eq 16).  Two readings, documented
in metric/README.md: the magnitude |C_ij| is summed (the signed local contrasts
of a mip-map cancel by construction, since each coarse pixel is the mean of the
finer ones), and the sum is divided by the constant ``B_w B_h`` so values do
not grow with resolution (the minimiser is unchanged).  With ``W_j`` each level
contributes its mean |C|, so every spatial scale counts equally.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .colour import LUMINANCE_709
from .errors import MetricInputError

# Binary search: stop when the bracket is this small relative to its upper end.
SEARCH_RTOL = 1e-7
SEARCH_MAX_STEPS = 80
# Upper end of the search, in units of "albedo as bright as the composite".
SEARCH_MAX_RELATIVE_SCALE = 1e4


def luminance(rgb) -> np.ndarray:
    """Rec. 709 luminance of a linear RGB image (H, W, 3) -> (H, W); (H, W) passes through."""
    img = np.asarray(rgb, dtype=np.float64)
    if img.ndim == 2:
        return img
    if img.ndim != 3 or img.shape[2] != 3:
        raise MetricInputError(f"image: expected (H, W, 3) RGB or (H, W), got shape {img.shape}")
    return img @ LUMINANCE_709


def downsample(image: np.ndarray) -> np.ndarray:
    """One mip level: 2x2 box average; an odd edge is padded by repeating its last row/column."""
    h, w = image.shape
    if h > 1 and h % 2:
        image = np.vstack([image, image[-1:]])
    if w > 1 and w % 2:
        image = np.hstack([image, image[:, -1:]])
    if image.shape[0] > 1:
        image = 0.5 * (image[0::2] + image[1::2])
    if image.shape[1] > 1:
        image = 0.5 * (image[:, 0::2] + image[:, 1::2])
    return image


def _axis_weights(n_fine: int, n_coarse: int, factor: int):
    """Bilinear taps (index0, index1, weight1) with pixel centres aligned as in a mip-map."""
    if n_coarse == 1:
        zero = np.zeros(n_fine, dtype=np.int64)
        return zero, zero, np.zeros(n_fine)
    pos = (np.arange(n_fine) + 0.5) / factor - 0.5
    pos = np.clip(pos, 0.0, n_coarse - 1.0)
    i0 = np.minimum(np.floor(pos).astype(np.int64), n_coarse - 2)
    return i0, i0 + 1, pos - i0


def upsample_bilinear(coarse: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of a mip level back to the finer ``shape``."""
    fh = 2 if coarse.shape[0] < shape[0] else 1
    fw = 2 if coarse.shape[1] < shape[1] else 1
    r0, r1, tr = _axis_weights(shape[0], coarse.shape[0], fh)
    c0, c1, tc = _axis_weights(shape[1], coarse.shape[1], fw)
    rows = coarse[r0] * (1 - tr)[:, None] + coarse[r1] * tr[:, None]
    return rows[:, c0] * (1 - tc)[None, :] + rows[:, c1] * tc[None, :]


def contrast_pyramid(lum: np.ndarray) -> list[np.ndarray]:
    """Eq. 15: local contrast ``(L' - L) / L'`` at every level that has a coarser one.

    Where ``L' = 0`` (a black neighbourhood; then L = 0 too, since L' >= 9/16 of
    the pixel's own coarse block mean) the contrast is 0.
    """
    level = np.asarray(lum, dtype=np.float64)
    if level.ndim != 2:
        raise MetricInputError(f"luminance: expected (H, W), got shape {level.shape}")
    if level.size == 0:
        return []
    if not np.all(np.isfinite(level)) or np.any(level < 0):
        raise MetricInputError("luminance: values must be finite and non-negative")
    out = []
    while level.shape != (1, 1):
        coarse = downsample(level)
        up = upsample_bilinear(coarse, level.shape)
        out.append(np.divide(up - level, up, out=np.zeros_like(level), where=up > 0))
        level = coarse
    return out


def summary_contrast(image) -> float:
    """Eq. 16 (with |C|, divided by B_w B_h): ``sum_j mean_i |C_ij|`` of an RGB or luminance image."""
    lum = luminance(image)
    levels = contrast_pyramid(lum)
    base = lum.size
    return float(sum((base / c.size) * np.abs(c).sum() for c in levels) / base) if levels else 0.0


def hue_shift(albedo, indirect) -> np.ndarray:
    """Appendix A hue shift: per-channel gains giving ``albedo`` the mean hue of ``indirect``.

    Reading: "mean hue" is the chromaticity of the mean RGB, ``m / lum(m)``.  The
    gains ``g_c = chroma_indirect_c / chroma_albedo_c`` make the shifted albedo's
    mean colour proportional to the indirect mean, and keep its mean luminance.
    A black or hue-less input (zero channel mean) is returned unchanged.
    """
    a = np.asarray(albedo, dtype=np.float64)
    ind = np.asarray(indirect, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3 or ind.shape != a.shape:
        raise MetricInputError(f"hue_shift: albedo {a.shape} and indirect {ind.shape} must both be (H, W, 3)")
    mean_a = a.reshape(-1, 3).mean(axis=0)
    mean_i = ind.reshape(-1, 3).mean(axis=0)
    lum_a, lum_i = mean_a @ LUMINANCE_709, mean_i @ LUMINANCE_709
    if lum_a <= 0 or lum_i <= 0 or np.any(mean_a <= 0):
        return a.copy()
    gains = (mean_i / lum_i) / (mean_a / lum_a)
    return a * gains


@dataclass
class Equalised:
    image: np.ndarray  # composite + scale * albedo
    scale: float
    contrast_before: float
    contrast_after: float
    target: float
    reached: bool  # False when no scale in the search range brings the contrast down to the target


def albedo_scale(composite, albedo, target: float) -> tuple[float, float, bool]:
    """Binary search for ``s >= 0`` with ``contrast(composite + s * albedo) = target``.

    Adding a smooth ambient term lowers contrast monotonically from
    contrast(composite) towards contrast(albedo); the search assumes that
    monotonicity (bisection on the sign of the difference).  Returns
    ``(s, contrast, reached)``; when the composite is already at or below the
    target, s = 0; when even the largest s tried stays above it, that largest s
    (the closest the albedo can bring it) with ``reached = False``.
    """
    comp = np.asarray(composite, dtype=np.float64)
    alb = np.asarray(albedo, dtype=np.float64)
    if comp.shape != alb.shape:
        raise MetricInputError(f"equalise: composite {comp.shape} and albedo {alb.shape} differ in shape")

    def contrast(s):
        return summary_contrast(comp + s * alb)

    c0 = contrast(0.0)
    if c0 <= target:
        return 0.0, c0, True
    lum_c, lum_a = luminance(comp).mean(), luminance(alb).mean()
    if lum_a <= 0:
        return 0.0, c0, False
    hi = max(lum_c, np.finfo(float).tiny) / lum_a
    c_hi = contrast(hi)
    while c_hi > target and hi < SEARCH_MAX_RELATIVE_SCALE * max(lum_c, np.finfo(float).tiny) / lum_a:
        hi *= 4.0
        c_hi = contrast(hi)
    if c_hi > target:
        return hi, c_hi, False
    lo = 0.0
    for _ in range(SEARCH_MAX_STEPS):
        if hi - lo <= SEARCH_RTOL * hi:
            break
        mid = 0.5 * (lo + hi)
        if contrast(mid) > target:
            lo = mid
        else:
            hi = mid
    s = 0.5 * (lo + hi)
    return s, contrast(s), True


def equalise(composite, albedo, target: float) -> Equalised:
    """Add the ambient term that brings ``composite``'s contrast to ``target``."""
    comp = np.asarray(composite, dtype=np.float64)
    alb = np.asarray(albedo, dtype=np.float64)
    before = summary_contrast(comp)
    s, after, reached = albedo_scale(comp, alb, target)
    return Equalised(comp + s * alb, s, before, after, float(target), reached)
