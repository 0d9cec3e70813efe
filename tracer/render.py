"""One-call rendering by components: ``render(scene, view, spp=64)``.

Each component gets its own estimator and sample budget (DESIGN.md section 3):
D from the direct estimator, ID / IG / IS from the dedicated lobe-restricted
estimators, H from the full path tracer that routes every contribution to its
class (its other classes are kept too, for the consistency tests).
gold = D + ID + IG + IS + H, silver = D + ID + IG + IS.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter

from . import lobes as L
from .camera import camera_basis
from .estimators import COMPONENTS, LOBE_OF_COMPONENT, make_estimator, scene_components
from .film import Film
from .gbuffer import GBuffer, render_gbuffer_with
from .integrator import Integrator, TraceStats
from .scene import Scene, View


@dataclass
class RenderResult:
    """Component films of one view, the G-buffer and per-estimator statistics."""

    width: int
    height: int
    components: tuple[str, ...]  # components the scene has
    films: dict[str, Film]  # estimator name -> film ("D", "ID", "IG", "IS", "full")
    gbuffer: GBuffer
    stats: dict[str, TraceStats] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    spp: dict[str, int] = field(default_factory=dict)

    def _source(self, name: str) -> tuple[Film, str] | None:
        if name == "H":
            f = self.films.get("full")
            return (f, "H") if f is not None and "H" in f.names else None
        f = self.films.get(name)
        return (f, name) if f is not None else None

    def image(self, name: str) -> np.ndarray:
        """(H, W, 3) mean linear radiance of D, ID, IG, IS, H, gold or silver (zeros if absent)."""
        if name == "gold":
            return sum(self.image(c) for c in COMPONENTS)
        if name == "silver":
            return sum(self.image(c) for c in COMPONENTS if c != "H")
        if name not in COMPONENTS:
            raise KeyError(name)
        src = self._source(name)
        if src is None:
            return np.zeros((self.height, self.width, 3))
        film, cls = src
        return film.mean(cls)

    def mean_variance(self, name: str) -> np.ndarray:
        """(H, W, 3) variance of the mean of a component (or gold/silver: sum of independent parts)."""
        if name in ("gold", "silver"):
            parts = COMPONENTS if name == "gold" else COMPONENTS[:-1]
            return sum(self.mean_variance(c) for c in parts)
        src = self._source(name)
        if src is None:
            return np.zeros((self.height, self.width, 3))
        film, cls = src
        return film.mean_variance(cls)

    def routed(self, name: str) -> np.ndarray:
        """(H, W, 3) the full tracer's routed class ``name`` (or its total with "gold")."""
        film = self.films["full"]
        if name == "gold":
            return sum(film.mean(c) for c in film.names)
        return film.mean(name) if name in film.names else np.zeros((self.height, self.width, 3))

    def routed_mean_variance(self, name: str) -> np.ndarray:
        """Variance of :meth:`routed`; for "gold" from per-sample totals is not kept, so the
        classes' variances are summed (they are correlated: use only as an estimate)."""
        film = self.films["full"]
        if name == "gold":
            return sum(film.mean_variance(c) for c in film.names)
        return film.mean_variance(name) if name in film.names else np.zeros((self.height, self.width, 3))

    @property
    def discarded(self) -> int:
        return sum(f.discarded for f in self.films.values())


def _as_view(scene: Scene, view: str | View | None, resolution) -> View:
    v = view if isinstance(view, View) else scene.view(view)
    if resolution is not None:
        v = v.with_resolution(*resolution)
    return v


def render_gbuffer(scene: Scene, view: str | View | None = None, *, resolution=None) -> GBuffer:
    """The G-buffer of a view (one ray per pixel centre)."""
    return render_gbuffer_with(scene, camera_basis(_as_view(scene, view, resolution)))


def dedicated_pixels(gbuffer: GBuffer, material_lobes: np.ndarray, lobe: int) -> np.ndarray:
    """Pixels that get samples of the dedicated estimator for ``lobe``.

    A pixel qualifies when the visible material at its centre, or at a
    neighbour's centre, has the lobe (the 3x3 dilation catches silhouettes that
    jittered samples may straddle).  Other pixels are exactly 0 with no rays.
    """
    has = (gbuffer.lobe_mask(material_lobes) & lobe) != 0
    return np.flatnonzero(maximum_filter(has, size=3, mode="nearest"))


def sample_batches(pixels: np.ndarray, first_sample: int, n_spp: int, batch: int):
    """(pixel, sample) arrays covering samples first_sample .. first_sample + n_spp - 1 of ``pixels``.

    Several sample indices go into one trace call when few pixels qualify (a
    dedicated estimator on a small lobe), so batches stay full and the per-bounce
    fixed costs are shared.
    """
    per_call = max(1, batch // max(pixels.size, 1))
    for s0 in range(first_sample, first_sample + n_spp, per_call):
        s1 = min(first_sample + n_spp, s0 + per_call)
        yield np.tile(pixels, s1 - s0), np.repeat(np.arange(s0, s1, dtype=np.int64), pixels.size)


def render(scene: Scene, view: str | View | None = None, *, spp: int | dict = 16, components=None,
           seed: int = 0, classification: str = "pure", max_bounces: int = 4, resolution=None,
           progress: bool = False, integrator: Integrator | None = None,
           routed: bool = False) -> RenderResult:
    """Render a view by components.

    spp : samples per pixel, one number for every estimator or a dict per component
    components : subset of ("D", "ID", "IG", "IS", "H"); default: all the scene has.
      Components the scene lacks get no film, no rays and no samples.
    classification : "pure" (paper; H = mixed eye-side lobes) or "first-lobe" (H empty)
    routed : also run the full tracer when H is not wanted (its routed classes, for comparison);
      it runs anyway whenever H is rendered.
    """
    v = _as_view(scene, view, resolution)
    cam = camera_basis(v)
    have = scene_components(scene.lobes_present(), classification)
    wanted = tuple(c for c in (components or COMPONENTS) if c in have)
    unknown = [c for c in (components or ()) if c not in COMPONENTS]
    if unknown:
        raise ValueError(f"unknown component(s) {unknown}; choose from {COMPONENTS}")
    spp_of = spp if isinstance(spp, dict) else {c: int(spp) for c in COMPONENTS}
    if integrator is None:
        integrator = Integrator(scene, max_bounces=max_bounces, classification=classification)
    gb = render_gbuffer_with(scene, cam)
    mat_lobes = L.material_lobes(scene.materials)
    n_pix = v.width * v.height

    jobs = []  # (estimator name, pixels, spp)
    for c in wanted:
        if c == "H":
            continue
        pixels = np.arange(n_pix) if c == "D" else dedicated_pixels(gb, mat_lobes, LOBE_OF_COMPONENT[c])
        jobs.append((c, pixels, int(spp_of.get(c, 0))))
    if "H" in wanted or routed:
        jobs.append(("full", np.arange(n_pix), int(spp_of.get("H", max(spp_of.values())))))

    total = sum(p.size * s for _, p, s in jobs)
    bar = None
    if progress and total:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="path", unit_scale=True, desc=f"{scene.name}:{v.name}", mininterval=0.5)
    result = RenderResult(v.width, v.height, have, {}, gb)
    for name, pixels, n_spp in jobs:
        est = make_estimator(name, have)
        film = Film.empty(est.records, v.width, v.height)
        result.films[name] = film
        t0 = time.perf_counter()
        stats = TraceStats()
        for pix, sample in sample_batches(pixels, 0, n_spp, integrator.batch):
            stats.add(integrator.trace(est, cam, pix, sample, film, seed=seed,
                                       progress=bar.update if bar else None))
        result.seconds[name] = time.perf_counter() - t0
        result.stats[name] = stats
        result.spp[name] = n_spp
    if bar:
        bar.close()
    return result
