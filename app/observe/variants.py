"""Seeded, physical material variants of a scene, for calibrating the metric across indicator space.

The metric predicts component importances from a view's reflectivity indicators
(x_d, x_hg, x_lg, x_s; ``metric.indicators``).  The shipped scenes sit in a small
corner of that space (mostly diffuse), so a calibration needs the same geometry and
lighting with other materials.  :func:`variant_scene` draws such a variant: it only
rewrites rows of the material table, so geometry, emitters, textures, views and the
environment stay, and the parent's BVH is shared (no rebuild).

Variant ``index`` draws its transformations from a numpy Generator seeded with
(seed, index, crc32 of the scene name): the same triple gives a byte-identical table in
any process, whatever was drawn before.  Index 0 is the shipped materials.  Each variant
favours one lobe, cycling with the index (1: high gloss, 2: low gloss, 3: specular,
4: diffuse, 5: high gloss, ...), so that a handful of variants spreads over the
indicators instead of clustering; within that, every amount is random.

Materials left alone: emissive ones (any emission or emission texture: the lights stay
exactly the lights) and smooth dielectrics (a window made opaque would change the
lighting, not the material mix).  Every row changed is rescaled so that
rho_d + rho_g + rho_s <= :data:`ENERGY_BOUND` per channel, textures counted as 1
(texels are <= 1, so the bound holds at every texel); rows not changed are as shipped.
"""
from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from tracer import lobes as L
from tracer.scene import Scene

from ..errors import UsageError

# Per-channel bound on rho_d + rho_g + rho_s of a changed material (1 is the physical
# limit; the margin keeps variants away from the furnace-test edge).
ENERGY_BOUND = 0.95

# The lobe each index favours, cycling from index 1.
EMPHASES = ("high gloss", "low gloss", "specular", "diffuse")

# Glossy parameters either side of the paper's 5.4 split (tracer.lobes).
# The high ranges stop short of the split values so that rounding never lands a lobe on the other side.
HIGH_ALPHA = (0.02, 0.045)  # Ward / GGX, log-uniform; high gloss is alpha <= 0.05
LOW_ALPHA = (0.06, 0.3)
HIGH_PHONG_N = (330.0, 2000.0)  # modified Phong exponent, log-uniform; high gloss is n >= 320
LOW_PHONG_N = (20.0, 250.0)
NEW_GLOSSY_MODELS = (L.WARD, L.PHONG, L.GGX)
MODEL_NAMES = {L.WARD: "ward", L.PHONG: "phong", L.GGX: "ggx"}


@dataclass(frozen=True)
class Variant:
    """What a variant is, for logs and result files: ``params`` says exactly what was drawn, so a
    result can be traced back to its materials without re-running the generator."""

    index: int  # 0 = the shipped materials, unchanged
    description: str  # one line, e.g. "albedo x0.6; 40% diffuse->glossy; gloss high; 2 mirrors"
    params: dict  # the drawn parameters, JSON-serialisable


def _check_int(value, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise UsageError(f"variants: {what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def variant_rng(scene_name: str, index: int, seed: int) -> np.random.Generator:
    """The Generator of one variant: from (seed, index, crc32 of the name), never Python's hash()
    (salted per process), so a variant is the same in every process and independent of the others."""
    return np.random.default_rng([int(seed), int(index), zlib.crc32(scene_name.encode("utf-8"))])


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _material_areas(scene: Scene) -> np.ndarray:
    """(M,) total triangle area per material (mirror picks are weighted by it: a big wall
    turned mirror moves x_s, a screw does not)."""
    area = scene.tri_area
    if area is None:
        v = scene.tri_vertices
        area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    return np.bincount(scene.tri_material, weights=area, minlength=scene.materials.shape[0])


def editable_materials(materials: np.ndarray) -> np.ndarray:
    """(M,) bool: rows a variant may change (not emissive, not a smooth dielectric)."""
    m = materials
    emissive = np.any(m[:, L.EMIT:L.EMIT + 3] > 0, axis=1) | (m[:, L.TEX_E] > 0)
    dielectric = m[:, L.SPECULAR_MODEL] == L.DIELECTRIC
    return ~emissive & ~dielectric


def lobe_sum(materials: np.ndarray) -> np.ndarray:
    """(M, 3) rho_d + rho_g + rho_s per channel with every texture counted as 1 (its maximum)."""
    m = materials
    return (m[:, L.RHO_D:L.RHO_D + 3]
            + m[:, L.RHO_G:L.RHO_G + 3] * (m[:, L.GLOSSY_MODEL] > 0)[:, None]
            + m[:, L.RHO_S:L.RHO_S + 3] * (m[:, L.SPECULAR_MODEL] > 0)[:, None])


def _has_glossy(row) -> bool:
    return row[L.GLOSSY_MODEL] > 0 and np.any(row[L.RHO_G:L.RHO_G + 3] > 0)


def _has_mirror(row) -> bool:
    return row[L.SPECULAR_MODEL] == L.MIRROR and np.any(row[L.RHO_S:L.RHO_S + 3] > 0)


def _set_gloss(row, rng: np.random.Generator, high: bool) -> None:
    """Put the row's glossy lobe on one side of the high/low split (anisotropy ratio kept)."""
    model = int(row[L.GLOSSY_MODEL])
    if model == L.PHONG:
        row[L.PHONG_N] = _log_uniform(rng, HIGH_PHONG_N if high else LOW_PHONG_N)
    elif model in (L.WARD, L.GGX):
        alpha = _log_uniform(rng, HIGH_ALPHA if high else LOW_ALPHA)
        ratio = np.sqrt(row[L.ALPHA_X] / row[L.ALPHA_Y]) if row[L.ALPHA_X] > 0 and row[L.ALPHA_Y] > 0 else 1.0
        # glossy_is_high uses sqrt(alpha_x alpha_y): keep that equal to the drawn alpha.
        row[L.ALPHA_X] = alpha * ratio
        row[L.ALPHA_Y] = alpha / ratio


def _draw_plan(rng: np.random.Generator, index: int) -> dict:
    """The variant-level parameters (JSON-serialisable; None: that transformation is off).

    Every amount is drawn whether it is used or not, so each comes from the same position of
    the stream whatever the emphasis.
    """
    emphasis = EMPHASES[(index - 1) % len(EMPHASES)]
    u = rng.random(6)
    albedo_scale = float(rng.uniform(0.5, 1.25))
    to_glossy = float(rng.uniform(0.5, 1.0))
    glossy_share = float(rng.uniform(0.35, 0.85))
    from_glossy = float(rng.uniform(0.5, 1.0))
    mirror_area = float(rng.uniform(0.1, 0.5))
    mirror_rho = float(rng.uniform(0.35, 0.85))
    plan = {"emphasis": emphasis,
            # rho_d of every editable material times this
            "albedo_scale": albedo_scale if (u[0] < 0.5 or emphasis == "diffuse") else None,
            # probability that a diffuse-only material gets a glossy lobe, and the share of its
            # diffuse reflectance moved into that lobe
            "to_glossy_fraction": None, "glossy_share": None,
            # probability that a glossy material loses its lobe (the energy goes to diffuse)
            "from_glossy_fraction": None,
            # "high" / "low": every glossy lobe to that side of the 5.4 split; "mixed": each at random
            "gloss": None,
            # mirrors: at most this many materials, picked until they cover mirror_area of the
            # editable surface area; rho_s of each (grey)
            "max_mirrors": 0, "mirror_area": None, "mirror_rho": None,
            # shipped mirrors become diffuse
            "unmirror": False}
    if emphasis in ("high gloss", "low gloss"):
        plan["to_glossy_fraction"], plan["glossy_share"] = to_glossy, glossy_share
        plan["gloss"] = "high" if emphasis == "high gloss" else "low"
        plan["max_mirrors"] = 1 if u[1] < 0.25 else 0
    elif emphasis == "specular":
        plan["max_mirrors"] = 4
        if u[2] < 0.4:
            plan["to_glossy_fraction"], plan["glossy_share"] = to_glossy, glossy_share
        plan["gloss"] = "mixed" if u[3] < 0.5 else None
    else:  # diffuse
        plan["from_glossy_fraction"] = from_glossy
        plan["unmirror"] = bool(u[4] < 0.7)
    if plan["max_mirrors"]:
        plan["mirror_area"], plan["mirror_rho"] = mirror_area, mirror_rho
    return plan


def _apply(materials: np.ndarray, names: list[str], areas: np.ndarray, plan: dict,
           rng: np.random.Generator) -> dict:
    """Apply ``plan`` to ``materials`` in place; returns the materials each step touched (by name)."""
    m = materials
    editable = editable_materials(m)
    M = m.shape[0]
    # Per-material draws, all made up front in a fixed order (see _draw_plan).
    u_to_glossy, u_from_glossy, u_high = rng.random(M), rng.random(M), rng.random(M)
    new_model = rng.integers(0, len(NEW_GLOSSY_MODELS), M)
    keep_diffuse = rng.uniform(0.1, 0.6, M)  # share of rho_d a new mirror keeps under its coat
    mirror_pick = rng.random(M)  # keys of an area-weighted draw without replacement
    touched = {"to_glossy": [], "from_glossy": [], "mirrors": [], "unmirrored": []}
    new_glossy = np.zeros(M, bool)

    if plan["albedo_scale"] is not None:
        m[editable, L.RHO_D:L.RHO_D + 3] *= plan["albedo_scale"]
    for i in np.flatnonzero(editable):
        row = m[i]
        if (plan["from_glossy_fraction"] is not None and _has_glossy(row)
                and u_from_glossy[i] < plan["from_glossy_fraction"]):
            # The glossy energy goes to the diffuse lobe (a glossy texture, if any, is dropped with it).
            row[L.RHO_D:L.RHO_D + 3] += row[L.RHO_G:L.RHO_G + 3]
            row[L.RHO_G:L.RHO_G + 3] = 0.0
            row[L.GLOSSY_MODEL] = L.GlossyModel.NONE
            row[L.TEX_G] = 0.0
            touched["from_glossy"].append(names[i])
        if plan["unmirror"] and _has_mirror(row):
            row[L.RHO_D:L.RHO_D + 3] += row[L.RHO_S:L.RHO_S + 3]
            row[L.RHO_S:L.RHO_S + 3] = 0.0
            row[L.SPECULAR_MODEL] = L.SpecularModel.NONE
            touched["unmirrored"].append(names[i])
        if (plan["to_glossy_fraction"] is not None and not _has_glossy(row) and not _has_mirror(row)
                and np.any(row[L.RHO_D:L.RHO_D + 3] > 0) and u_to_glossy[i] < plan["to_glossy_fraction"]):
            # A grey (dielectric-coat) lobe with a share of the diffuse energy.
            share = plan["glossy_share"]
            rho_g = share * float(np.mean(row[L.RHO_D:L.RHO_D + 3]))
            row[L.RHO_D:L.RHO_D + 3] *= 1.0 - share
            row[L.RHO_G:L.RHO_G + 3] = rho_g
            row[L.TEX_G] = 0.0
            model = NEW_GLOSSY_MODELS[new_model[i]]
            row[L.GLOSSY_MODEL] = model
            row[L.ALPHA_X] = row[L.ALPHA_Y] = 0.1
            row[L.PHONG_N] = 100.0
            if plan["gloss"] is None:  # a new lobe still needs a width: either side of the split
                _set_gloss(row, rng, bool(u_high[i] < 0.5))
            touched["to_glossy"].append(f"{names[i]}:{MODEL_NAMES[model]}")
            new_glossy[i] = True
    if plan["gloss"] is not None:
        for i in np.flatnonzero(editable):
            if _has_glossy(m[i]):
                high = plan["gloss"] == "high" or (plan["gloss"] == "mixed" and u_high[i] < 0.5)
                _set_gloss(m[i], rng, high)

    # Mirrors: an area-weighted random order of the editable, visible materials not just given a
    # glossy lobe, taken until they cover mirror_area of the visible editable area (so one draw
    # may make a wall a mirror, another three books); never all of them, so some surface keeps a
    # diffuse or glossy lobe and direct light (D) never vanishes.
    visible = editable & (areas > 0) & np.any(lobe_sum(m) > 0, axis=1)
    candidates = np.flatnonzero(visible & ~new_glossy)
    n_max = min(plan["max_mirrors"], candidates.size, max(int(visible.sum()) - 1, 0))
    if n_max:
        # Efraimidis-Spirakis keys log(u) / w (the log of u^(1/w), which underflows for small w):
        # sorted decreasing they are an area-weighted order without replacement.
        with np.errstate(divide="ignore"):
            keys = np.log(mirror_pick[candidates]) / areas[candidates]
        order = candidates[np.argsort(-keys, kind="stable")[:n_max]]
        covered = np.cumsum(areas[order]) / areas[visible].sum()
        n_take = int(np.searchsorted(covered, plan["mirror_area"])) + 1  # the first reaching it
        for i in sorted(order[:n_take]):
            row = m[i]
            row[L.RHO_D:L.RHO_D + 3] *= keep_diffuse[i]
            row[L.RHO_G:L.RHO_G + 3] = 0.0
            row[L.GLOSSY_MODEL] = L.GlossyModel.NONE
            row[L.TEX_G] = 0.0
            row[L.RHO_S:L.RHO_S + 3] = plan["mirror_rho"]
            row[L.SPECULAR_MODEL] = L.SpecularModel.MIRROR
            touched["mirrors"].append(names[i])
    return touched


def _enforce_bound(materials: np.ndarray, shipped: np.ndarray) -> None:
    """Scale every changed row's lobes so that their per-channel sum is <= ENERGY_BOUND."""
    changed = np.any(materials != shipped, axis=1)
    peak = lobe_sum(materials).max(axis=1)
    over = changed & (peak > ENERGY_BOUND)
    scale = np.where(over, ENERGY_BOUND / np.where(over, peak, 1.0), 1.0)
    for first in (L.RHO_D, L.RHO_G, L.RHO_S):
        materials[:, first:first + 3] *= scale[:, None]


def _describe(plan: dict, touched: dict) -> str:
    parts = []
    if plan["albedo_scale"] is not None:
        parts.append(f"albedo x{plan['albedo_scale']:.2f}")
    if touched["from_glossy"]:
        parts.append(f"{len(touched['from_glossy'])} glossy->diffuse")
    if touched["unmirrored"]:
        parts.append(f"{len(touched['unmirrored'])} mirror->diffuse")
    if touched["to_glossy"]:
        parts.append(f"{len(touched['to_glossy'])} diffuse->glossy at {100 * plan['glossy_share']:.0f}%")
    if plan["gloss"] is not None:
        parts.append(f"gloss {plan['gloss']}")
    if touched["mirrors"]:
        n = len(touched["mirrors"])
        parts.append(f"{n} mirror{'s' if n > 1 else ''} ({', '.join(touched['mirrors'])})")
    return "; ".join(parts) or "materials unchanged (nothing to change)"


def variant_scene(scene: Scene, index: int, seed: int = 0) -> tuple[Scene, Variant]:
    """Variant ``index`` of ``scene``'s materials: (a new Scene, its Variant record).

    Index 0 is the scene itself with Variant(0, "shipped materials", {}).  Other indices
    share everything with ``scene`` except the material table (a new array), the views and
    notices dicts (shallow copies) and nothing is written to ``scene`` except its lazily
    built BVH, which is built here once so that every variant reuses it.
    """
    index = _check_int(index, "index", 0)
    seed = _check_int(seed, "seed", 0)
    if index == 0:
        return scene, Variant(0, "shipped materials", {})
    rng = variant_rng(scene.name, index, seed)
    shipped = np.ascontiguousarray(scene.materials, dtype=np.float64)
    materials = shipped.copy()
    plan = _draw_plan(rng, index)
    touched = _apply(materials, list(scene.material_names), _material_areas(scene), plan, rng)
    _enforce_bound(materials, shipped)
    # Neither finalize() nor the light setup reads reflectances (emitters come from EMIT columns,
    # which are never changed), so the derived arrays and the BVH of the parent hold for the variant.
    bvh = scene.bvh
    out = dataclasses.replace(scene, materials=materials, material_names=list(scene.material_names),
                              views=dict(scene.views), notices=dict(scene.notices), _bvh=bvh)
    out._check_materials(f"{out.path or out.name} (variant {index}, seed {seed})")
    params = {"seed": seed, **plan, "changed": touched}
    return out, Variant(index, _describe(plan, touched), params)


def variants(scene: Scene, n: int, seed: int = 0) -> list[tuple[Scene, Variant]]:
    """Variants 0 .. n-1 of ``scene`` (index 0: the shipped materials)."""
    n = _check_int(n, "n", 1)
    return [variant_scene(scene, i, seed) for i in range(n)]
