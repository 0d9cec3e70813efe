"""Generate the shipped camera paths: assets/camera_paths/{office,kitchen}.csv.

Each path walks between the scene's own views (read from assets/scenes/NAME.toml) as a
visitor would: it holds a view, moves or turns to the next one with eased motion (smootherstep:
it starts and stops with zero speed and acceleration), holds again, and ends with a long stop,
where a renderer that keeps its work across moves should converge to the still image.  A
turn keeps the eye and moves the look-at point to a target between views.  Rows are written
every 1/20 s while the camera moves and only at the ends of a stop (the camera is still
between two equal rows), so the path reads the same at any frame rate.

Output is deterministic: times are integer ticks divided by 20 and positions only ever see
+, -, * and / (correctly rounded in IEEE arithmetic, no library transcendental functions),
every number rounded to 4 decimals.  tests/test_camera_path.py regenerates both files and
compares them byte for byte, and checks that every eye stays inside the room and away from
every surface.

Usage: python assets/generators/make_camera_paths.py [OUTPUT_DIR]   (default: assets/camera_paths)
"""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

from tracer.camera_path import CameraPath

ASSETS = Path(__file__).resolve().parents[1]
TICKS_PER_SECOND = 20  # rows per second while the camera moves

# Steps: ("hold", seconds) keeps the camera where it is; ("move", target, seconds) goes there
# with eased motion, the target being a view of the scene ("view 1") or a look-at point for a
# turn in place ("turn", (x, y, z)). Durations are multiples of 1 / TICKS_PER_SECOND.
PLANS = {
    "office": ("view 6", [
        ("hold", 2.0),                                # the wide view from the south wall
        ("move", "view 1", 2.5),                      # dolly in to the seated view of the desk
        ("hold", 2.0),
        ("move", ("turn", (0.3, 1.0, 1.2)), 2.0),     # turn right, in place, to the bookshelf
        ("hold", 2.0),
        ("move", "view 4", 3.0),                      # walk and turn to the picture and the lamp
        ("hold", 4.5),                                # the long stop
    ]),
    "kitchen": ("view 1", [
        ("hold", 2.0),                                # facing the counter
        ("move", "view 2", 3.0),                      # step right and turn to the window and fridge
        ("hold", 2.0),
        ("move", "view 6", 3.0),                      # walk past the island's end, along the counter
        ("hold", 2.0),
        ("move", ("turn", (3.0, 1.3, 4.0)), 2.0),     # turn, in place, to the hob and the window
        ("hold", 4.5),                                # the long stop
    ]),
}


def smootherstep(s: float) -> float:
    """6 s^5 - 15 s^4 + 10 s^3: 0 -> 0, 1 -> 1, zero first and second derivatives at both ends."""
    return s * s * s * (s * (s * 6.0 - 15.0) + 10.0)


def lerp(a: tuple, b: tuple, s: float) -> tuple:
    return tuple(x + s * (y - x) for x, y in zip(a, b))


def rounded(v) -> tuple:
    return tuple(round(float(x), 4) + 0.0 for x in v)  # + 0.0: no -0.0 in the file


def scene_views(name: str) -> dict[str, dict]:
    with open(ASSETS / "scenes" / f"{name}.toml", "rb") as f:
        views = tomllib.load(f)["views"]
    return {f"view {k}": {"eye": tuple(map(float, v["eye"])), "look_at": tuple(map(float, v["look_at"])),
                          "up": tuple(map(float, v.get("up", (0, 1, 0)))), "fov": float(v["fov"])}
            for k, v in views.items()}


def build(name: str) -> tuple[CameraPath, list[str]]:
    """The path of scene ``name`` and the comment lines that describe it."""
    views = scene_views(name)
    start, steps = PLANS[name]
    pose = dict(views[start])
    rows = [(0, pose)]  # (tick, pose)
    tick = 0
    story = [f"starts at {start}"]
    for step in steps:
        ticks = round(step[-1] * TICKS_PER_SECOND)
        assert abs(ticks - step[-1] * TICKS_PER_SECOND) < 1e-9, step
        if step[0] == "hold":
            story.append(f"{tick / TICKS_PER_SECOND:g}-{(tick + ticks) / TICKS_PER_SECOND:g} s still")
            tick += ticks
            rows.append((tick, pose))
            continue
        target = step[1]
        if target[0] == "turn":
            goal = dict(pose, look_at=tuple(map(float, target[1])))
            what = f"turns to look at {target[1]}"
        else:
            goal = dict(views[target])
            what = f"moves to {target}"
        story.append(f"{tick / TICKS_PER_SECOND:g}-{(tick + ticks) / TICKS_PER_SECOND:g} s {what}")
        for k in range(1, ticks):
            s = smootherstep(k / ticks)
            rows.append((tick + k, {"eye": lerp(pose["eye"], goal["eye"], s),
                                    "look_at": lerp(pose["look_at"], goal["look_at"], s),
                                    "up": lerp(pose["up"], goal["up"], s),
                                    "fov": pose["fov"] + s * (goal["fov"] - pose["fov"])}))
        rows.append((tick + ticks, goal))
        pose = goal
        tick += ticks
    times = np.array([t / TICKS_PER_SECOND for t, _ in rows])
    path = CameraPath(times, [rounded(p["eye"]) for _, p in rows], [rounded(p["look_at"]) for _, p in rows],
                      [rounded(p["up"]) for _, p in rows], [round(p["fov"], 4) for _, p in rows],
                      source=f"{name} camera path")
    comments = [f"{name}: generated by assets/generators/make_camera_paths.py from the views of "
                f"assets/scenes/{name}.toml; edit the generator, not this file.",
                "Camera path: t in seconds, eye and look-at in metres, vertical fov in degrees "
                "(format: assets/README.md, \"Camera paths\").",
                "; ".join(story) + "."]
    return path, comments


def main(argv: list[str]) -> int:
    out = Path(argv[1]) if len(argv) > 1 else ASSETS / "camera_paths"
    out.mkdir(parents=True, exist_ok=True)
    for name in PLANS:
        path, comments = build(name)
        path.write(out / f"{name}.csv", comments=comments)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
