"""Material indicators of a view (paper section 5.1, eqs 5 and 6) from a G-buffer.

Inputs are per-pixel lobe reflectances at the visible point: ``rho_d``,
``rho_hg``, ``rho_lg``, ``rho_s``, each (H, W, 3) float linear RGB (or (H, W)
when already scalar), where the glossy lobe's reflectance sits in ``rho_hg`` or
``rho_lg`` according to the paper's 5.4 split (:func:`is_high_gloss`).  The
``rho_g`` + boolean high-gloss-flag form is converted by :func:`split_gloss`.

Colour handling: every indicator works on the Rec. 709 luminance of the RGB
reflectance (``LUMINANCE_709``; pass ``colour_weights`` to use, say, the
channel mean instead).  Luminance is linear, so for eq 5 the pixel sums are taken
in RGB first and weighted afterwards: one matrix-vector product over the pixels per
frame (``pic metric --bench`` times it).

Pixels count with weight ``weights`` (default 1), times ``mask`` (default:
every pixel).  A G-buffer's ``material_id >= 0`` is the natural mask: rays that
hit nothing have no material.

Fallback: a view with no reflectance at all (every weighted rho is 0, or no
pixel is selected) has undefined ratios.  It gets ``x_d = 1`` (the others 0) and
``empty = True``; :func:`metric.model.evaluate` then gives every indirect
component zero importance, which is exact there: with no reflectance no
indirect light reaches the eye.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .colour import LUMINANCE_709
from .errors import MetricInputError

# Paper 5.4: high gloss = Ward alpha <= 0.05 or Phong exponent >= 320; GGX by analogy with Ward.
HIGH_GLOSS_MAX_ALPHA = 0.05
HIGH_GLOSS_MIN_PHONG_N = 320.0

INDICATOR_NAMES = ("x_d", "x_hg", "x_lg", "x_s")
METHODS = ("image", "pixel", "counts")

# Sum of the four indicators may differ from 1 by this much (rounding, values typed with
# six decimals); each value may lie this far outside [0, 1].  evaluate() uses the same bound.
SUM_TOLERANCE = 1e-6
_SUM_TOLERANCE = SUM_TOLERANCE


LOBE_NAMES = ("d", "hg", "lg", "s")


class Indicators(NamedTuple):
    """The four indicators of one view; ``x_d + x_hg + x_lg + x_s = 1``.

    ``empty`` marks the no-reflectance fallback (see the module docstring).
    ``lobes`` says which lobes (d, hg, lg, s) some visible pixel of the view has
    (a positive reflectance in any RGB channel); the G-buffer functions fill it.
    ``None`` (values typed in or read from a CSV) means "not measured": lobe k
    then counts as present exactly when ``x_k > 0``, which is the same thing for
    every indicator method as long as no colour weight is 0.  A component whose
    eye-side lobe no visible pixel has is exactly zero in the image, so
    :func:`metric.model.evaluate` gives it importance 0 (see :meth:`present`).
    """

    x_d: float
    x_hg: float
    x_lg: float
    x_s: float
    empty: bool = False
    lobes: tuple[bool, bool, bool, bool] | None = None

    def lobes_present(self) -> tuple[bool, bool, bool, bool]:
        """(d, hg, lg, s): which lobes the view has (measured, else ``x_k > 0``; none when empty)."""
        if self.empty:
            return (False, False, False, False)
        if self.lobes is not None:
            return tuple(bool(v) for v in self.lobes)
        return tuple(bool(v > 0.0) for v in (self.x_d, self.x_hg, self.x_lg, self.x_s))

    def present(self) -> tuple[bool, bool, bool]:
        """(ID, IG, IS): which indirect components the view can have at all.

        ID needs a diffuse lobe at the visible point, IG a glossy one (high or low
        gloss), IS a specular one (docs/design.md, section 1: a pixel whose visible
        material lacks the lobe contributes exactly zero to that component).
        """
        d, hg, lg, s = self.lobes_present()
        return (d, hg or lg, s)

    def as_array(self) -> np.ndarray:
        """(4,) float64: x_d, x_hg, x_lg, x_s."""
        return np.array([self.x_d, self.x_hg, self.x_lg, self.x_s], dtype=np.float64)

    def free(self) -> np.ndarray:
        """(3,) float64: x_d, x_hg, x_lg, the model's free variables (x_s = 1 - their sum)."""
        return np.array([self.x_d, self.x_hg, self.x_lg], dtype=np.float64)

    def as_dict(self) -> dict:
        return {"x_d": self.x_d, "x_hg": self.x_hg, "x_lg": self.x_lg, "x_s": self.x_s, "empty": self.empty,
                "lobes": dict(zip(LOBE_NAMES, self.lobes_present())),
                "lobes_measured": self.lobes is not None or self.empty}

    @classmethod
    def from_values(cls, x_d, x_hg, x_lg, x_s=None, *, where: str = "indicators") -> "Indicators":
        """Build from given values, checking they are finite, in [0, 1] and sum to 1
        (within ``SUM_TOLERANCE``).

        ``x_s`` defaults to ``1 - x_d - x_hg - x_lg``.  ``where`` names the
        source in error messages.  Lobe presence is not measured (``lobes=None``).
        """
        values = {"x_d": x_d, "x_hg": x_hg, "x_lg": x_lg}
        if x_s is not None:
            values["x_s"] = x_s
        for name, value in values.items():
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise MetricInputError(f"{where}: {name}: not a number: {value!r}") from None
            if not np.isfinite(value) or value < -_SUM_TOLERANCE or value > 1 + _SUM_TOLERANCE:
                raise MetricInputError(f"{where}: {name}: {value!r} is outside [0, 1]")
            values[name] = min(max(value, 0.0), 1.0)
        rest = 1.0 - values["x_d"] - values["x_hg"] - values["x_lg"]
        if "x_s" not in values:
            if rest < -_SUM_TOLERANCE:
                raise MetricInputError(f"{where}: x_d + x_hg + x_lg = {1 - rest:.9g} exceeds 1")
            values["x_s"] = max(rest, 0.0)
        elif abs(rest - values["x_s"]) > _SUM_TOLERANCE:
            total = 1.0 - rest + values["x_s"]
            raise MetricInputError(f"{where}: x_d + x_hg + x_lg + x_s = {total:.9g}, must be 1")
        return cls(values["x_d"], values["x_hg"], values["x_lg"], values["x_s"], False)


EMPTY_VIEW = Indicators(1.0, 0.0, 0.0, 0.0, True, (False, False, False, False))


def is_high_gloss(*, ward_alpha=None, phong_n=None, ggx_alpha=None):
    """Paper 5.4 split: True where a glossy lobe counts as high gloss.

    Give one of the lobe parameters (scalars or arrays): Ward alpha <= 0.05,
    Phong exponent n >= 320, GGX alpha <= 0.05 (by analogy with Ward).
    """
    given = [p for p in (ward_alpha, phong_n, ggx_alpha) if p is not None]
    if len(given) != 1:
        raise MetricInputError("is_high_gloss: give exactly one of ward_alpha, phong_n, ggx_alpha")
    if phong_n is not None:
        return np.asarray(phong_n, dtype=np.float64) >= HIGH_GLOSS_MIN_PHONG_N
    return np.asarray(given[0], dtype=np.float64) <= HIGH_GLOSS_MAX_ALPHA


def luminance(rgb, colour_weights=LUMINANCE_709) -> np.ndarray:
    """Rec. 709 luminance of linear RGB: (..., 3) -> (...) float64."""
    rgb = np.asarray(rgb, dtype=np.float64)
    if rgb.shape[-1:] != (3,):
        raise MetricInputError(f"luminance: expected (..., 3) RGB, got shape {rgb.shape}")
    return rgb @ np.asarray(colour_weights, dtype=np.float64)


def split_gloss(rho_g, high_gloss) -> tuple[np.ndarray, np.ndarray]:
    """(rho_hg, rho_lg) from the glossy reflectance and a per-pixel high-gloss flag.

    rho_g : (H, W, 3) or (H, W); high_gloss : (H, W) bool.
    """
    rho_g = np.asarray(rho_g, dtype=np.float64)
    flag = np.asarray(high_gloss, dtype=bool)
    if flag.shape != rho_g.shape[:2]:
        raise MetricInputError(f"high_gloss: shape {flag.shape} does not match rho_g {rho_g.shape[:2]}")
    if rho_g.ndim == 3:
        flag = flag[..., None]
    return np.where(flag, rho_g, 0.0), np.where(flag, 0.0, rho_g)


def _pixel_weights(shape, mask, weights) -> np.ndarray:
    """(H*W,) float64 weight of each pixel (mask times weights); both must be (H, W) exactly."""
    shape = tuple(shape)
    n = int(np.prod(shape))
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != shape:
            raise MetricInputError(f"mask: shape {m.shape} does not match the G-buffer {shape}")
        m = m.reshape(-1)
        if weights is None:
            return m.astype(np.float64)  # the per-frame path: one cheap conversion
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != shape:
        raise MetricInputError(f"weights: shape {w.shape} does not match the G-buffer {shape}")
    w = w.reshape(-1)
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise MetricInputError("weights: must be finite and non-negative")
    if mask is not None:
        w = w * m
    return w


def _as_lobe_arrays(rho_d, rho_hg, rho_lg, rho_s):
    arrays = []
    shape = None
    for name, rho in zip(("rho_d", "rho_hg", "rho_lg", "rho_s"), (rho_d, rho_hg, rho_lg, rho_s)):
        rho = np.asarray(rho, dtype=np.float64)
        if rho.ndim == 3 and rho.shape[2] == 3:
            pixel_shape = rho.shape[:2]
        elif rho.ndim == 2:
            pixel_shape = rho.shape
        else:
            raise MetricInputError(f"{name}: expected (H, W, 3) RGB or (H, W), got shape {rho.shape}")
        if shape is None:
            shape = pixel_shape
        elif pixel_shape != shape:
            raise MetricInputError(f"{name}: shape {rho.shape} does not match rho_d {shape}")
        arrays.append(rho)
    return arrays, shape


def _lobe_sums(arrays, w, colour_weights) -> tuple[np.ndarray, tuple[bool, bool, bool, bool]]:
    """(4,) weighted sums over pixels of each lobe's scalar reflectance, and which lobes some
    weighted pixel has (a positive weighted RGB sum: reflectances are non-negative)."""
    cw = np.asarray(colour_weights, dtype=np.float64)
    sums = np.empty(4)
    present = []
    for k, rho in enumerate(arrays):
        if rho.ndim == 3:
            # Luminance is linear: sum RGB over pixels first (one BLAS matrix-vector product).
            rgb = w @ rho.reshape(-1, 3)
            sums[k] = rgb @ cw
            present.append(bool(np.any(rgb > 0.0)))
        else:
            sums[k] = w @ rho.reshape(-1)
            present.append(bool(sums[k] > 0.0))
    return sums, tuple(present)


def _lobe_presence(arrays, w) -> tuple[bool, bool, bool, bool]:
    """Which lobes some pixel of positive weight has (any RGB channel positive)."""
    selected = w > 0.0
    out = []
    for rho in arrays:
        flat = rho.reshape(selected.shape[0], 3) if rho.ndim == 3 else rho.reshape(-1, 1)
        out.append(bool(np.any(flat[selected] > 0.0)))
    return tuple(out)


def _pixel_scalars(arrays, colour_weights) -> list[np.ndarray]:
    cw = np.asarray(colour_weights, dtype=np.float64)
    out = []
    for name, rho in zip(("rho_d", "rho_hg", "rho_lg", "rho_s"), arrays):
        scalar = (rho.reshape(-1, 3) @ cw) if rho.ndim == 3 else rho.reshape(-1)
        if not np.all(np.isfinite(scalar)) or np.any(scalar < 0):
            raise MetricInputError(f"{name}: reflectances must be finite and non-negative")
        out.append(scalar)
    return out


def _normalised(parts: np.ndarray, where: str, lobes: tuple[bool, bool, bool, bool]) -> Indicators:
    if not np.all(np.isfinite(parts)) or np.any(parts < 0):
        raise MetricInputError(f"{where}: reflectances must be finite and non-negative")
    total = float(parts.sum())
    if total <= 0.0:
        return EMPTY_VIEW
    x = parts / total
    return Indicators(float(x[0]), float(x[1]), float(x[2]), float(x[3]), False, lobes)


def image_reflectivities(rho_d, rho_hg, rho_lg, rho_s, *, mask=None, weights=None,
                         colour_weights=LUMINANCE_709) -> Indicators:
    """Eq. 5: share of the view's total reflectance held by each lobe (the default indicator).

    ``x_k = sum_i w_i rho_ik / sum_i w_i (rho_id + rho_ihg + rho_ilg + rho_is)``.
    Non-negativity and finiteness are checked on the pixel sums only (cheap);
    use :func:`pixel_reflectivities` to have every pixel checked.
    """
    arrays, shape = _as_lobe_arrays(rho_d, rho_hg, rho_lg, rho_s)
    w = _pixel_weights(shape, mask, weights)
    sums, lobes = _lobe_sums(arrays, w, colour_weights)
    return _normalised(sums, "image_reflectivities", lobes)


def pixel_reflectivities(rho_d, rho_hg, rho_lg, rho_s, *, mask=None, weights=None,
                         colour_weights=LUMINANCE_709) -> Indicators:
    """Eq. 6: weighted mean over pixels of each lobe's share of that pixel's reflectance.

    A pixel with zero total reflectance has no shares; it is left out of the
    mean (including it with zeros would break ``sum x = 1``).
    """
    arrays, shape = _as_lobe_arrays(rho_d, rho_hg, rho_lg, rho_s)
    w = _pixel_weights(shape, mask, weights)
    scalars = _pixel_scalars(arrays, colour_weights)
    total = scalars[0] + scalars[1] + scalars[2] + scalars[3]
    lit = total > 0
    w_all = w
    w = np.where(lit, w, 0.0)
    inv_total = np.divide(1.0, total, out=np.zeros_like(total), where=lit)
    parts = np.array([w @ (s * inv_total) for s in scalars])
    return _normalised(parts, "pixel_reflectivities", _lobe_presence(arrays, w_all))


def lobe_counts(rho_d, rho_hg, rho_lg, rho_s, *, mask=None, weights=None,
                colour_weights=LUMINANCE_709) -> Indicators:
    """Section 5.1 lobe counts: share of (weighted) pixels having each lobe.

    A pixel "has" a lobe when that lobe's reflectance is positive.  The raw
    percentages of pixels with each lobe do not sum to 1 when materials have
    several lobes, so they are normalised by their sum: ``x_k = n_k / sum_l n_l``.
    """
    arrays, shape = _as_lobe_arrays(rho_d, rho_hg, rho_lg, rho_s)
    w = _pixel_weights(shape, mask, weights)
    scalars = _pixel_scalars(arrays, colour_weights)
    parts = np.array([w @ (s > 0).astype(np.float64) for s in scalars])
    return _normalised(parts, "lobe_counts", _lobe_presence(arrays, w))


_BY_METHOD = {"image": image_reflectivities, "pixel": pixel_reflectivities, "counts": lobe_counts}


def indicators(rho_d, rho_hg, rho_lg, rho_s, *, method: str = "image", mask=None, weights=None,
               colour_weights=LUMINANCE_709) -> Indicators:
    """Indicators by ``method``: "image" (eq 5, default), "pixel" (eq 6) or "counts"."""
    if method not in _BY_METHOD:
        raise MetricInputError(f"indicator method: {method!r} is not one of {', '.join(METHODS)}")
    return _BY_METHOD[method](rho_d, rho_hg, rho_lg, rho_s, mask=mask, weights=weights,
                              colour_weights=colour_weights)


def indicators_from_flag(rho_d, rho_g, high_gloss, rho_s, *, method: str = "image", mask=None,
                         weights=None, colour_weights=LUMINANCE_709) -> Indicators:
    """Indicators from the ``rho_g`` + per-pixel high-gloss-flag form of the G-buffer."""
    rho_hg, rho_lg = split_gloss(rho_g, high_gloss)
    return indicators(rho_d, rho_hg, rho_lg, rho_s, method=method, mask=mask, weights=weights,
                      colour_weights=colour_weights)


def gbuffer_indicators(gbuffer, *, method: str = "image", weights=None,
                       colour_weights=LUMINANCE_709) -> Indicators:
    """Indicators of a tracer G-buffer (any object or mapping with rho_d, rho_hg, rho_lg, rho_s
    and optionally material_id; pixels with ``material_id < 0`` see nothing and are left out)."""

    def field(name):
        if isinstance(gbuffer, dict):
            return gbuffer.get(name)
        return getattr(gbuffer, name, None)

    arrays = [field(n) for n in ("rho_d", "rho_hg", "rho_lg", "rho_s")]
    for name, arr in zip(("rho_d", "rho_hg", "rho_lg", "rho_s"), arrays):
        if arr is None:
            raise MetricInputError(f"G-buffer: missing field {name}")
    material_id = field("material_id")
    mask = None if material_id is None else np.asarray(material_id) >= 0
    return indicators(*arrays, method=method, mask=mask, weights=weights, colour_weights=colour_weights)
