"""Error against run time (docs/design.md, section 6): ``pic bench``'s machinery.

A converged reference of the view is rendered once with the plain full tracer and cached
(``reference_path``): two independent halves (seeds A and B, ``spp / 2`` each), so the
reference's own noise is known: with r = (A + B) / 2, E[(x - r)^2] = E[(x - truth)^2] +
Var(r) and Var(r) is estimated per pixel by (A - B)^2 / 4, which is subtracted from the
MSE and the relative MSE (never below 0).  FLIP cannot be corrected that way; the FLIP of
half A against half B is reported as the reference's own floor.

Each policy then runs a :class:`app.interactive.session.Session` synchronously (``step``) for the
same wall-clock budget; at geometric checkpoints in time the session is paused (the
scoring is not timed) and the composite of its snapshot (all components, weight 1) is
read back from the GL composite shader in linear mode (EGL; numpy's identical reference
mapping when no GL context can be made) and scored against the reference: RMSE, relative
MSE = mean((x - r)^2 / (r^2 + 0.01)) over pixels and channels, and HDR-FLIP
(``flip-evaluator``).
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracer.path_classes import COMPONENTS

from ..files.outputs import atomic_write, cache_dir, json_default

REFERENCE_VERSION = 1
RELMSE_EPS = 0.01
CHECKPOINTS_PER_OCTAVE = 1
MIN_CHECKPOINT = 0.05  # seconds
MAX_EXTRAPOLATION = 10.0  # times the budget: beyond it, "not within reach"


def reference_cache_dir() -> Path:
    """Where references are cached: $PIC_CACHE_DIR, else $XDG_CACHE_HOME/pic/references, else
    ~/.cache/pic/references."""
    return cache_dir("references", env_subfolder=False)


def scene_digest(scene, view, *, spp: int, max_bounces: int, classification: str) -> str:
    h = hashlib.sha256()
    arrays = [scene.tri_vertices, scene.tri_normals, scene.tri_uvs, scene.tri_material, scene.materials,
              scene.environment, scene.textures.data]
    arrays += [a for a in getattr(scene, "env_arrays", ()) if isinstance(a, np.ndarray)]  # maps and skies
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    meta = {"v": REFERENCE_VERSION, "eye": list(map(float, view.eye)), "look_at": list(map(float, view.look_at)),
            "up": list(map(float, view.up)), "fov": float(view.fov_deg), "res": [view.width, view.height],
            "spp": int(spp), "max_bounces": int(max_bounces), "classification": classification}
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()[:24]


@dataclass
class Reference:
    """Per-component reference halves: a[c], b[c] (H, W, 3) float32."""

    a: dict
    b: dict
    spp: int
    path: Path | None
    seconds: float = 0.0
    cached: bool = False

    @property
    def components(self) -> tuple[str, ...]:
        return tuple(self.a)

    def component(self, c: str) -> np.ndarray:
        return 0.5 * (self.a[c].astype(np.float64) + self.b[c].astype(np.float64))

    @property
    def gold(self) -> np.ndarray:
        return sum(self.component(c) for c in self.components)

    @property
    def gold_halves(self) -> tuple[np.ndarray, np.ndarray]:
        return (sum(self.a[c].astype(np.float64) for c in self.components),
                sum(self.b[c].astype(np.float64) for c in self.components))


def render_reference(scene, view, *, spp: int, max_bounces: int = 4, classification: str = "pure",
                     progress=None, cache: Path | None = None) -> Reference:
    """The converged reference (cached under ``cache``, default :func:`reference_cache_dir`)."""
    from tracer.camera import camera_basis
    from tracer.estimators import make_estimator, scene_components
    from tracer.film import Film
    from tracer.integrator import Integrator
    from tracer.render import sample_batches, warm_up

    cache = reference_cache_dir() if cache is None else Path(cache)
    key = scene_digest(scene, view, spp=spp, max_bounces=max_bounces, classification=classification)
    path = cache / f"{scene.name}-{view.name}-{view.width}x{view.height}-{spp}spp-{key}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                comps = [str(c) for c in z["components"]]
                return Reference({c: z[f"a_{c}"] for c in comps}, {c: z[f"b_{c}"] for c in comps}, spp, path,
                                 float(z["seconds"]), True)
        except (OSError, KeyError, ValueError):
            pass  # unreadable cache entry: render again and replace it
    comps = scene_components(scene.lobes_present(), classification)
    integ = Integrator(scene, max_bounces=max_bounces, classification=classification)
    cam = camera_basis(view)
    est = make_estimator("full", comps)
    warm_up(integ, est, cam)
    halves = []
    t0 = time.perf_counter()
    n = view.width * view.height
    for half in range(2):
        film = Film.empty(comps, view.width, view.height)
        for pix, smp in sample_batches(np.arange(n), 0, spp // 2, integ.batch):
            integ.trace(est, cam, pix, smp, film, seed=1_000_003 + 7 * half,
                        progress=progress)
        halves.append({c: film.mean(c).astype(np.float32) for c in comps})
    seconds = time.perf_counter() - t0
    ref = Reference(halves[0], halves[1], spp, path, seconds, False)

    def save(tmp) -> None:
        with open(tmp, "wb") as f:  # a file object: savez would add ".npz" to a name
            np.savez_compressed(f, components=np.array(comps), seconds=seconds,
                                **{f"a_{c}": ref.a[c] for c in comps}, **{f"b_{c}": ref.b[c] for c in comps})

    try:
        atomic_write(path, save)  # a per-process temporary, removed on an error or SIGTERM
    except OSError:
        ref.path = None  # cache not writable: the reference is used but not kept
    return ref


# ---------------------------------------------------------------------- scoring
def hdr_flip(image: np.ndarray, reference: np.ndarray) -> float:
    """Mean HDR-FLIP of ``image`` against ``reference`` ((H, W, 3) linear; ``flip-evaluator``)."""
    import flip_evaluator

    _, mean, _ = flip_evaluator.evaluate(np.ascontiguousarray(reference, np.float32),
                                         np.ascontiguousarray(image, np.float32), "HDR")
    return float(mean)


class Scorer:
    """Scores composites against a reference (the error measures of docs/design.md, section 6)."""

    def __init__(self, reference: Reference, *, use_gl: bool = True):
        self.ref = reference
        self.gold = reference.gold
        a, b = reference.gold_halves
        self._var_ref = (a - b) ** 2 / 4.0  # per-pixel Var(r) estimate
        self._den = self.gold ** 2 + RELMSE_EPS
        self.compositor = None
        self.gl_error = None
        if use_gl:
            try:
                from ..viewer.composite import Compositor, create_headless_context

                self._ctx = create_headless_context()
                self.compositor = Compositor(self._ctx)
            except Exception as exc:  # noqa: BLE001 - GL is optional for scoring; numpy is identical
                self.gl_error = f"{type(exc).__name__}: {exc}"
        self.floor_flip = self.flip(a.astype(np.float32), b.astype(np.float32))

    @property
    def backend(self) -> str:
        return "gl" if self.compositor is not None else "numpy"

    def composite(self, snapshot) -> np.ndarray:
        """The linear gold composite of a snapshot, through the GL composite shader."""
        from ..viewer.composite import composite_reference

        weights = {c: 1.0 for c in snapshot.components}
        if self.compositor is not None:
            self.compositor.clear()
            for c in snapshot.components:
                self.compositor.upload(c, snapshot.mean[c])
            return self.compositor.render(weights, 0.0, "clip", mode="linear")
        return composite_reference({c: snapshot.mean[c] for c in snapshot.components}, weights, 0.0, "clip",
                                   mode="linear")

    def flip(self, image: np.ndarray, reference: np.ndarray | None = None) -> float:
        return hdr_flip(image, self.gold if reference is None else reference)

    def score(self, image: np.ndarray) -> dict:
        x = np.asarray(image, np.float64)
        err2 = (x - self.gold) ** 2
        mse = max(float(np.mean(err2 - self._var_ref)), 0.0)
        rel = max(float(np.mean((err2 - self._var_ref) / self._den)), 0.0)
        return {"flip": self.flip(image), "rmse": math.sqrt(mse), "relmse": rel,
                "rmse_raw": math.sqrt(float(np.mean(err2))), "relmse_raw": float(np.mean(err2 / self._den))}

    def close(self) -> None:
        if self.compositor is not None:
            self.compositor.release()
            self._ctx.release()
            self.compositor = None


def checkpoints(budget: float) -> list[float]:
    """Geometric checkpoints: budget, budget/2, ... down to MIN_CHECKPOINT (ascending)."""
    out = [budget]
    while out[-1] / 2.0 >= MIN_CHECKPOINT:
        out.append(out[-1] / 2.0)
    return sorted(out)


# ---------------------------------------------------------------------- runs
ROW_FIELDS = ("scene", "view", "policy", "repeat", "checkpoint", "seconds", "denoise_s", "flip", "rmse", "relmse",
              "rmse_raw", "relmse_raw", "quality", "predicted_q", "frames", "rays_per_s",
              *(f"spp_{c}" for c in COMPONENTS), *(f"sec_{c}" for c in COMPONENTS), "flags")


def warm_kernels(scene, view, integrator, *, max_bounces: int, classification: str) -> float:
    """Compile (or load) every kernel a session uses, outside any timed run; returns seconds."""
    from ..interactive.session import Session, Settings

    t0 = time.perf_counter()
    tiny = view.with_resolution(8, 8)
    for policy in ("perceptual", "uniform"):
        Session(scene, tiny, Settings(policy=policy, fps=100.0, importance="equal"), max_bounces=max_bounces,
                classification=classification, integrator=integrator).step(0.05)
    return time.perf_counter() - t0


# Bench-only policies: the perceptual policy with a fixed importance model, so one table shows
# the paper's sets against the pooled set beside ``perceptual`` (which uses --importance).
FIXED_MODEL_POLICIES = {"paper": "paper", "pooled": "pooled"}
# Denoised policies (app.denoise): the session's policy, and how its image is denoised at each
# checkpoint ("whole": gold as one image, what other renderers do; "components": each
# component with its own guides, then composited).  The denoiser's seconds count in the clock.
DENOISE_POLICIES = {"full+denoise": ("full", "whole"), "components+denoise": ("full", "components"),
                    "perceptual+denoise": ("perceptual", "components")}
BENCH_POLICIES = ("perceptual", "paper", "pooled", "balanced", "uniform", "full", "oracle", *DENOISE_POLICIES)


def session_policy(policy: str, importance: str) -> tuple[str, str]:
    """(Session policy, importance model) of a bench policy name."""
    if policy in FIXED_MODEL_POLICIES:
        return "perceptual", FIXED_MODEL_POLICIES[policy]
    if policy in DENOISE_POLICIES:
        return DENOISE_POLICIES[policy][0], importance
    return policy, importance


def denoised_image(policy: str, image: np.ndarray, snap, scene, quality: str) -> tuple[np.ndarray, float]:
    """A denoised policy's image at a checkpoint and the seconds the denoiser took."""
    from tracer.camera import camera_basis

    from ..denoise import denoise_components, denoise_gold

    t0 = time.perf_counter()
    if DENOISE_POLICIES[policy][1] == "whole":
        out = denoise_gold(image, snap.gbuffer, quality, scene=scene)
    else:
        out = denoise_components({c: snap.mean[c] for c in snap.components}, scene, camera_basis(snap.view),
                                 snap.gbuffer, quality).images["gold"]
    return out, time.perf_counter() - t0


def run_policy(scene, view, policy: str, repeat: int, budget: float, scorer: Scorer, *, fps: float,
               importance: str, max_bounces: int, classification: str, reference: Reference,
               integrator=None, on_checkpoint=None, denoise_quality: str = "fast") -> list[dict]:
    """One policy, one repeat: rows at every checkpoint (a denoised policy's ``seconds`` include
    the denoiser's, ``denoise_s``)."""
    from ..interactive.session import Session, Settings

    session_name, importance = session_policy(policy, importance)
    settings = Settings(policy=session_name, mode="fps", fps=fps, importance=importance)
    ref = {c: reference.component(c) for c in reference.components}
    session = Session(scene, view, settings, seed=1 + repeat, max_bounces=max_bounces,
                      classification=classification, integrator=integrator, reference=ref)
    rows = []
    done = 0.0
    for i, cp in enumerate(checkpoints(budget)):
        snap = session.step(cp - done)
        done = snap.elapsed
        image = scorer.composite(snap)
        dn_s = 0.0
        if policy in DENOISE_POLICIES:
            image, dn_s = denoised_image(policy, image, snap, scene, denoise_quality)
        s = scorer.score(image)
        row = {"scene": scene.name, "view": view.name, "policy": policy, "repeat": repeat, "checkpoint": i,
               "seconds": round(snap.elapsed + dn_s, 6), "denoise_s": round(dn_s, 6),
               **{k: round(v, 8) for k, v in s.items()},
               "quality": round(snap.quality, 6), "predicted_q": round(snap.predicted_quality, 6),
               "frames": snap.frame, "rays_per_s": round(snap.rays_per_second, 1),
               "flags": " ".join(snap.weights.flags)}
        for c in COMPONENTS:
            row[f"spp_{c}"] = round(snap.spp.get(c, 0.0), 4)
            row[f"sec_{c}"] = round(snap.seconds.get(c, 0.0), 5)
        rows.append(row)
        if on_checkpoint is not None:
            on_checkpoint(row)
    return rows


def time_to_reach(rows: list[dict], level: float, *, extrapolate: bool = False) -> float | None:
    """Seconds a run (rows of one policy and repeat, ascending) needs to reach FLIP <= level:
    log-log interpolation between checkpoints.  Never reached: None, or with ``extrapolate``
    the power law through the last two checkpoints continued (FLIP ~ t^-a), if it falls."""
    prev = None
    for r in rows:
        if r["flip"] <= level:
            if prev is None or prev["flip"] <= level:
                return r["seconds"]
            return _loglog(prev, r, level)
        prev = r
    if extrapolate and len(rows) >= 2:
        a, b = rows[-2], rows[-1]
        if b["flip"] < a["flip"]:
            return _loglog(a, b, level)
    return None


def _loglog(a: dict, b: dict, level: float) -> float:
    t0, t1 = math.log(a["seconds"]), math.log(b["seconds"])
    f0, f1 = math.log(a["flip"]), math.log(max(b["flip"], 1e-12))
    if f1 == f0:
        return b["seconds"]
    x = t0 + (math.log(level) - f0) * (t1 - t0) / (f1 - f0)
    # An almost flat pair extrapolates to times past any float: out of reach, not an error.
    return math.exp(x) if x < 700.0 else math.inf


def runs_of(rows, scene, view, policy):
    out = {}
    for r in rows:
        if (r["scene"], r["view"], r["policy"]) == (scene, view, policy):
            out.setdefault(r["repeat"], []).append(r)
    return [sorted(v, key=lambda r: r["seconds"]) for _, v in sorted(out.items())]


def summarise(rows: list[dict], policies: list[str], budget: float) -> dict:
    """Per view: the full tracer's median FLIP at the budget, and each policy's median time to
    reach it, as seconds and as a ratio of the budget (< 1: faster than the full tracer)."""
    views = sorted({(r["scene"], r["view"]) for r in rows}, key=lambda sv: (sv[0], str(sv[1])))
    out = {}
    for scene, view in views:
        entry = {}
        full_runs = runs_of(rows, scene, view, "full")
        finals = [run[-1]["flip"] for run in full_runs if run]
        target = statistics.median(finals) if finals else None
        entry["full_flip_at_budget"] = target
        for p in policies:
            runs = runs_of(rows, scene, view, p)
            if not runs:
                continue
            final = [run[-1]["flip"] for run in runs]
            times = [time_to_reach(run, target, extrapolate=True) for run in runs] if target is not None else []
            reached = [t for t in times if t is not None]
            med = statistics.median(reached) if len(reached) * 2 > len(times) else None
            if med is not None and med > MAX_EXTRAPOLATION * budget:
                med = math.inf  # a plateau (e.g. a component never rendered): not within reach
            inside = [run[-1]["flip"] <= target for run in runs] if target is not None else []
            entry[p] = {"flip_at_budget": statistics.median(final),
                        "time_to_full_flip": med if med is None or math.isfinite(med) else None,
                        "ratio_to_budget": (med / budget) if med is not None and math.isfinite(med) else
                        (None if med is None else f">{MAX_EXTRAPOLATION:g}"),
                        "extrapolated": (sum(inside) * 2 <= len(inside)) if inside else None,
                        "reached": f"{sum(inside)}/{len(inside)}"}
        out[f"{scene}:{view}"] = entry
    return out


def levels_table(rows, policies, levels) -> dict:
    """Median time (over repeats) each policy needs to reach each FLIP level, per view."""
    views = sorted({(r["scene"], r["view"]) for r in rows}, key=lambda sv: (sv[0], str(sv[1])))
    out = {}
    for scene, view in views:
        out[f"{scene}:{view}"] = {}
        for p in policies:
            runs = runs_of(rows, scene, view, p)
            if not runs:
                continue
            cells = {}
            for lv in levels:
                ts = [time_to_reach(run, lv) for run in runs]
                ok = [t for t in ts if t is not None]
                cells[f"{lv:g}"] = statistics.median(ok) if len(ok) * 2 > len(ts) else None
            out[f"{scene}:{view}"][p] = cells
    return out


def rows_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROW_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


POLICY_COLOURS = {"perceptual": "#d62728", "paper": "#ff7f0e", "pooled": "#8c564b", "balanced": "#1f77b4",
                  "uniform": "#7f7f7f", "full": "#2ca02c", "oracle": "#9467bd", "full+denoise": "#17becf",
                  "components+denoise": "#bcbd22", "perceptual+denoise": "#e377c2"}


def plot(rows: list[dict], policies: list[str], path: Path, title: str, floor: float | None = None) -> None:
    """Log-log FLIP against seconds: median over repeats per policy, min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    for p in policies:
        runs = [r for r in (runs_of(rows, rows[0]["scene"], rows[0]["view"], p) if rows else []) if r]
        if not runs:
            continue
        k = min(len(r) for r in runs)
        t = np.array([[r[i]["seconds"] for i in range(k)] for r in runs])
        f = np.array([[r[i]["flip"] for i in range(k)] for r in runs])
        ts = np.median(t, axis=0)
        ax.plot(ts, np.median(f, axis=0), "-o", ms=3, color=POLICY_COLOURS.get(p), label=p)
        if len(runs) > 1:
            ax.fill_between(ts, f.min(axis=0), f.max(axis=0), color=POLICY_COLOURS.get(p), alpha=0.15, lw=0)
    if floor is not None and floor > 0:
        ax.axhline(floor, color="k", lw=0.8, ls=":", label="reference's own FLIP")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds (wall clock, 2 cores)")
    ax.set_ylabel("HDR-FLIP against the reference")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------- constant frame rate
def frame_rate_run(scene, view, *, fps: float, seconds: float, policy: str, importance: str,
                   max_bounces: int, classification: str, integrator=None) -> dict:
    """Achieved frame times of the constant-frame-rate controller (synchronous frames)."""
    from ..interactive.session import Session, Settings

    session_name, importance = session_policy(policy, importance)
    session = Session(scene, view, Settings(policy=session_name, mode="fps", fps=fps, importance=importance),
                      max_bounces=max_bounces, classification=classification, integrator=integrator)
    times = []
    metric = []
    while sum(times) < seconds:
        t0 = time.perf_counter()
        snap = session.frame()  # one frame of the loop the viewer's thread runs, snapshot included
        times.append(time.perf_counter() - t0)
        metric.append(snap.metric_ms)
    times = times[1:] or times  # the first frame after a change is deliberately short
    target = 1.0 / fps
    return {"scene": scene.name, "view": view.name, "res": f"{view.width}x{view.height}", "fps": fps,
            "policy": policy, "frames": len(times), "target_ms": 1e3 * target,
            "median_ms": 1e3 * statistics.median(times), "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "within_10pct": float(np.mean(np.abs(np.array(times) - target) <= 0.1 * target)),
            "metric_ms_median": statistics.median(metric)}


def write_json(path: Path, doc: dict) -> None:
    path.write_text(json.dumps(doc, indent=2, allow_nan=False, default=json_default) + "\n", encoding="utf-8")
