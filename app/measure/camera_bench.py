"""Error along a camera path (``pic bench --camera-path``): what a user sees while flying.

The path (``tracer.camera_path``) is cut into frames of 1 / fps seconds.  Each policy runs one
:class:`app.interactive.session.Session` synchronously: at frame i the camera takes the path's
pose at t = i / fps (a ``set_view`` where the path moved since the previous frame, else the
session goes on refining), and the frame ends on a wall clock, ``(i + 1) / fps`` seconds after
the run began, so every cost of a move (its G-buffer, the carry of the films) is paid from the
frame's own time.  Scoring is not timed: the clock is set back by the seconds it took.

Every ``score_every``-th frame the displayed composite (the sum of the snapshot's components,
the snapshot a viewer would show then) is scored by HDR-FLIP against a converged reference of
that frame's pose (``app.measure.bench.render_reference``, cached; a stop's frames share one).

Summary per policy (medians over repeats): mean FLIP of the scored frames while moving and
while still; after each stop, the seconds until a scored frame reaches the FLIP that the still
full tracer reaches in 1 s at that pose (run once per stop, from empty films); the flicker at a
still camera (mean absolute change of the composite between consecutive still frames, relative
to the mean of the reference); and the final FLIP, at the last frame of the path.
"""
from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass

import numpy as np

from tracer.path_classes import COMPONENTS

# policy -> (session policy, reproject, irradiance cache)
CAMERA_POLICIES = {
    "full": ("full", False, False),
    "full-reproject": ("full", True, False),
    "full-reproject-cache": ("full", True, True),
    "perceptual": ("perceptual", True, True),
    "perceptual-no-cache": ("perceptual", True, False),
    "perceptual-no-reproject": ("perceptual", False, False),
}
DEFAULT_CAMERA_POLICIES = "full,full-reproject,perceptual,perceptual-no-cache,perceptual-no-reproject"
STILL_FULL_SECONDS = 1.0  # the still full tracer's time that sets each stop's FLIP to reach

FRAME_FIELDS = ("scene", "policy", "repeat", "frame", "t", "moving", "scored", "flip", "wall_s", "trace_s",
                *(f"spp_{c}" for c in COMPONENTS), "history_kept", "cache_filled", "cache_fill", "flicker")


@dataclass(frozen=True)
class FramePlan:
    index: int
    t: float
    view: object  # tracer.scene.View of the pose
    moved: bool  # the pose differs from the previous frame's
    moving: bool  # the path moves at t (or moved into this frame)
    scored: bool


def plan_frames(path, fps: float, width: int, height: int, score_every: int = 1) -> list[FramePlan]:
    """The frames of ``path`` at ``fps`` (the last at or after its end), each with its pose."""
    times = path.frames(fps)
    plan = []
    for i, t in enumerate(times):
        t = float(t)
        moved = i > 0 and path.moves_between(float(times[i - 1]), t)
        moving = moved or path.moving(t)
        scored = i % score_every == 0 or i == len(times) - 1
        plan.append(FramePlan(i, t, path.view(t, width, height, name=f"path-{i}"), moved, moving, scored))
    return plan


def composite(snap) -> np.ndarray:
    """The displayed linear composite of a snapshot: every component at weight 1."""
    return sum(snap.mean[c].astype(np.float64) for c in snap.components)


def flip_of(image: np.ndarray, reference: np.ndarray) -> float:
    from .bench import hdr_flip

    return hdr_flip(image, reference)


class PoseReferences:
    """Converged references of the scored poses, rendered once each (and cached on disk)."""

    def __init__(self, scene, *, spp: int, max_bounces: int, classification: str, cache=None):
        self.scene, self.spp, self.max_bounces, self.classification, self.cache = \
            scene, spp, max_bounces, classification, cache
        self._gold: dict = {}
        self.rendered = self.cached = 0
        self.seconds = 0.0

    @staticmethod
    def _key(view) -> tuple:
        return (*map(float, view.eye), *map(float, view.look_at), *map(float, view.up), float(view.fov_deg),
                view.width, view.height)

    def gold(self, view) -> np.ndarray:
        from .bench import render_reference

        key = self._key(view)
        if key not in self._gold:
            ref = render_reference(self.scene, view, spp=self.spp, max_bounces=self.max_bounces,
                                   classification=self.classification, cache=self.cache)
            self.cached += ref.cached
            self.rendered += not ref.cached
            self.seconds += 0.0 if ref.cached else ref.seconds
            self._gold[key] = ref.gold
        return self._gold[key]


def session_settings(policy: str, fps: float, importance: str):
    from ..interactive.session import Settings

    name, reproject, cache = CAMERA_POLICIES[policy]
    return Settings(policy=name, mode="fps", fps=fps, importance=importance if name == "perceptual" else "equal",
                    reproject=reproject, cache=cache)


def run_path(scene, plan: list[FramePlan], policy: str, repeat: int, fps: float, refs: PoseReferences, *,
             importance: str, max_bounces: int, classification: str, integrator=None,
             on_frame=None) -> list[dict]:
    """One policy, one repeat along the planned frames: a row per frame."""
    from ..interactive.session import Session

    settings = session_settings(policy, fps, importance)
    session = Session(scene, plan[0].view, settings, seed=1 + repeat, max_bounces=max_bounces,
                      classification=classification, integrator=integrator)
    period = 1.0 / fps
    rows = []
    previous = None  # (frame plan, composite) of the last frame
    start = time.perf_counter()
    for f in plan:
        t0 = time.perf_counter()
        if f.moved:
            session.set_view(f.view)
            session.step(0.0)  # the move itself (G-buffer, carried films), on this frame's clock
        left = start + (f.index + 1) * period - time.perf_counter()
        snap = session.step(max(left, 0.0))
        wall = time.perf_counter() - t0
        t_score = time.perf_counter()
        image = composite(snap)
        gold = refs.gold(f.view) if f.scored else None
        flicker = math.nan
        if previous is not None and not f.moved and not f.moving and not previous[0].moving:
            scale = max(float(np.mean(refs.gold(f.view))) if gold is None else float(np.mean(gold)), 1e-12)
            flicker = float(np.mean(np.abs(image - previous[1]))) / scale
        row = {"scene": scene.name, "policy": policy, "repeat": repeat, "frame": f.index, "t": round(f.t, 6),
               "moving": int(f.moving), "scored": int(f.scored),
               "flip": round(flip_of(image, gold), 6) if gold is not None else math.nan,
               "wall_s": round(wall, 6), "trace_s": round(snap.trace_seconds, 6),
               **{f"spp_{c}": round(snap.spp.get(c, 0.0), 4) for c in COMPONENTS},
               "history_kept": round(snap.history["pixels_kept"], 4) if f.moved and snap.history is not None
               else math.nan,
               "cache_filled": round(snap.history["cache_filled"], 4) if f.moved and snap.history is not None
               else math.nan,
               "cache_fill": round(snap.history["cache"]["fill"], 6)
               if snap.history is not None and snap.history.get("cache") else math.nan,
               "flicker": round(flicker, 6) if math.isfinite(flicker) else math.nan}
        rows.append(row)
        previous = (f, image)
        start += time.perf_counter() - t_score  # scoring is not timed
        if on_frame is not None:
            on_frame(row)
    return rows


def still_full_flips(scene, path, plan: list[FramePlan], fps: float, refs: PoseReferences, *, max_bounces: int,
                     classification: str, integrator=None) -> list[dict]:
    """Per stop of the path: its start, the first scored frame in it and the FLIP of the still
    full tracer after STILL_FULL_SECONDS at that pose, from empty films."""
    from ..interactive.session import Session

    out = []
    for a, b in path.stops():
        frames = [f for f in plan if f.scored and a <= f.t <= b and not f.moving]
        if not frames:
            continue
        view = frames[0].view
        session = Session(scene, view, session_settings("full", fps, "equal"), seed=99, max_bounces=max_bounces,
                          classification=classification, integrator=integrator)
        snap = session.step(STILL_FULL_SECONDS)
        out.append({"start": a, "end": b, "flip_1s": flip_of(composite(snap), refs.gold(view))})
    return out


def without_nan(obj):
    """``obj`` with every NaN (a figure that does not exist: a frame not scored, a stop never
    reached) as None, for JSON and CSV."""
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: without_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [without_nan(v) for v in obj]
    return obj


def _median(values):
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else math.nan


def summarise(rows: list[dict], policies: list[str], stops: list[dict]) -> dict:
    """Medians over repeats of each policy's figures (module docstring)."""
    out = {}
    for p in policies:
        mine = [r for r in rows if r["policy"] == p]
        repeats = sorted({r["repeat"] for r in mine})
        per = {"moving": [], "still": [], "final": [], "flicker": [], "reach": [[] for _ in stops]}
        for rep in repeats:
            run = [r for r in mine if r["repeat"] == rep]
            scored = [r for r in run if r["scored"] and math.isfinite(r["flip"])]
            per["moving"].append(_mean([r["flip"] for r in scored if r["moving"]]))
            per["still"].append(_mean([r["flip"] for r in scored if not r["moving"]]))
            per["final"].append(scored[-1]["flip"] if scored else math.nan)
            per["flicker"].append(_mean([r["flicker"] for r in run if math.isfinite(r["flicker"])]))
            for k, stop in enumerate(stops):
                hit = [r["t"] - stop["start"] for r in scored
                       if stop["start"] <= r["t"] <= stop["end"] and not r["moving"] and r["flip"] <= stop["flip_1s"]]
                per["reach"][k].append(min(hit) if hit else math.nan)
        out[p] = {"mean_flip_moving": _median(per["moving"]), "mean_flip_still": _median(per["still"]),
                  "final_flip": _median(per["final"]), "flicker": _median(per["flicker"]),
                  "seconds_to_still_full_1s": [_median(v) for v in per["reach"]],
                  "mean_wall_s": _median([_mean([r["wall_s"] for r in mine if r["repeat"] == rep]) for rep in repeats])}
    return out


def _mean(values):
    values = [v for v in values if math.isfinite(v)]
    return float(np.mean(values)) if values else math.nan


def summary_text(summary: dict, stops: list[dict], scene_name: str, fps: float, res) -> str:
    lines = [f"{scene_name} along its camera path at {fps:g} fps, {res[0]}x{res[1]} (medians over repeats)",
             f"{'policy':<26}{'FLIP moving':>12}{'FLIP still':>12}{'final FLIP':>12}{'flicker':>10}{'frame s':>9}"]
    for p, s in summary.items():
        lines.append(f"{p:<26}{s['mean_flip_moving']:>12.4f}{s['mean_flip_still']:>12.4f}{s['final_flip']:>12.4f}"
                     f"{s['flicker']:>10.4f}{s['mean_wall_s']:>9.3f}")
    if stops:
        lines.append("")
        lines.append("seconds after each stop to reach the still full tracer's FLIP at 1 s (- = not within the stop)")
        lines.append(f"{'policy':<26}" + "".join(f"{'%.1f s' % s['start']:>10}" for s in stops))
        lines.append(f"{'(FLIP to reach)':<26}" + "".join(f"{s['flip_1s']:>10.4f}" for s in stops))
        for p, s in summary.items():
            cells = ["-" if not math.isfinite(v) else f"{v:.2f}" for v in s["seconds_to_still_full_1s"]]
            lines.append(f"{p:<26}" + "".join(f"{c:>10}" for c in cells))
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], policies: list[str], plan: list[FramePlan], path_out, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    period = plan[1].t - plan[0].t if len(plan) > 1 else 1.0
    for f in plan:
        if f.moving:
            ax.axvspan(f.t - period, f.t, color="0.9", lw=0)
    for p in policies:
        pts = sorted((r["t"], r["flip"]) for r in rows if r["policy"] == p and r["repeat"] == 0
                     and math.isfinite(r["flip"]))
        if pts:
            ax.plot([t for t, _ in pts], [v for _, v in pts], label=p, lw=1.2)
    ax.set_xlabel("seconds along the path (grey: the camera moves)")
    ax.set_ylabel("HDR-FLIP of the displayed frame")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path_out, dpi=110)
    plt.close(fig)
