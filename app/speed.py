"""`pic speed`: paths/s and rays/s per estimator against the raw embree ceiling.

Each estimator runs ``spp`` passes over its pixels, batched as ``render``
batches them (several sample indices per trace call when few pixels qualify);
medians of several repeats are reported.  The ceiling replays exactly the
rays of one such trace call (every closest-hit and shadow batch, recorded
once) through the same two-thread embree wrapper with no shading, so the
ratio is the fraction of pure intersection speed the whole tracer keeps.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import numpy as np

from tracer.integrator import STAGES


@dataclass
class SpeedRow:
    scene: str
    resolution: tuple[int, int]
    estimator: str
    spp: int
    paths_per_s: float
    rays_per_s: float  # closest-hit + shadow rays per second, whole tracer
    raw_rays_per_s: float  # the same rays through embree alone
    ratio: float
    rays_per_path: float
    stage_share: dict  # fraction of the timed wall time per stage of the wavefront loop (+ "other")

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def replay_rate(bvh, log) -> float:
    """Rays per second of embree alone on the recorded batches."""
    n = 0
    t0 = time.perf_counter()
    for kind, o, d, tmax in log:
        m = o.shape[0]
        n += m
        if kind == "hit":
            bvh.intersect(o, d, np.empty(m, np.float32), np.empty(m, np.int32), np.empty(m, np.float32),
                          np.empty(m, np.float32))
        else:
            bvh.occluded(o, d, tmax, np.empty(m, np.bool_))
    return n / (time.perf_counter() - t0)


def measure(scene, view, resolution, *, spp=4, repeats=3, estimators=None) -> list[SpeedRow]:
    from tracer.camera import camera_basis
    from tracer.estimators import ESTIMATORS, LOBE_OF_COMPONENT, make_estimator, scene_components
    from tracer.film import Film
    from tracer.integrator import Integrator
    from tracer.render import dedicated_pixels, render_gbuffer, sample_batches
    from tracer import lobes as L

    v = view.with_resolution(*resolution)
    cam = camera_basis(v)
    comps = scene_components(scene.lobes_present())
    integ = Integrator(scene)
    gb = render_gbuffer(scene, v)
    mat_lobes = L.material_lobes(scene.materials)
    names = [n for n in ESTIMATORS if n in comps or n == "full"]
    if estimators:
        names = [n for n in names if n in estimators]
    rows = []
    for name in names:
        est = make_estimator(name, comps)
        n_pix = v.width * v.height
        if name in ("D", "full"):
            pixels = np.arange(n_pix)
        else:
            pixels = dedicated_pixels(gb, mat_lobes, LOBE_OF_COMPONENT[name])
        film = Film.empty(est.records, v.width, v.height)
        # Warm-up (compilation, caches) and one recorded trace call, batched like the timed
        # ones, for the ceiling.
        integ.ray_log = []
        integ.trace(est, cam, *next(sample_batches(pixels, 0, spp, integ.batch)), film)
        log, integ.ray_log = integ.ray_log, None
        path_rates, ray_rates, raw_rates, rpp = [], [], [], []
        integ.stage_seconds, timed = {}, 0.0
        for rep in range(repeats):
            t0 = time.perf_counter()
            st = None
            for pix, sample in sample_batches(pixels, 1 + rep * spp, spp, integ.batch):
                r = integ.trace(est, cam, pix, sample, film)
                if st is None:
                    st = r
                else:
                    st.add(r)
            dt = time.perf_counter() - t0
            timed += dt
            path_rates.append(st.paths / dt)
            ray_rates.append((st.rays + st.shadow_rays) / dt)
            rpp.append((st.rays + st.shadow_rays) / max(st.paths, 1))
            raw_rates.append(replay_rate(integ.bvh, log))  # embree alone: adds to no stage
        stages, integ.stage_seconds = integ.stage_seconds, None
        share = {k: stages.get(k, 0.0) / timed for k in STAGES}
        share["other"] = max(0.0, 1.0 - sum(share.values()))
        pr, rr, raw = (statistics.median(x) for x in (path_rates, ray_rates, raw_rates))
        rows.append(SpeedRow(scene.name, tuple(resolution), name, spp, pr, rr, raw, rr / raw,
                             statistics.median(rpp), share))
    return rows


def format_rows(rows: list[SpeedRow]) -> str:
    head = f"{'scene':<16}{'res':>9}  {'estimator':<9}{'Mpaths/s':>9}{'Mrays/s':>9}{'raw Mrays/s':>12}{'ratio':>7}{'rays/path':>10}"
    lines = [head, "-" * len(head)]
    for r in rows:
        res = f"{r.resolution[0]}x{r.resolution[1]}"
        lines.append(f"{r.scene:<16}{res:>9}  {r.estimator:<9}{r.paths_per_s / 1e6:>9.3f}{r.rays_per_s / 1e6:>9.2f}"
                     f"{r.raw_rays_per_s / 1e6:>12.2f}{r.ratio:>7.2f}{r.rays_per_path:>10.2f}")
    names = list(STAGES) + ["other"]
    short = {"compact_shadows": "cmp_sh", "compact_rays": "cmp_rays"}
    head = f"{'share of wall time':<34}" + "".join(f"{short.get(n, n):>10}" for n in names)
    lines += ["", head, "-" * len(head)]
    for r in rows:
        res = f"{r.resolution[0]}x{r.resolution[1]}"
        lines.append(f"{r.scene:<16}{res:>9}  {r.estimator:<7}"
                     + "".join(f"{100 * r.stage_share.get(n, 0.0):>9.1f}%" for n in names))
    return "\n".join(lines)
