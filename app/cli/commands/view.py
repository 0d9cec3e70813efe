"""`pic view`: the desktop viewer (a GL window with a fly camera, UI and the allocation pie).

Interactive by default; ``--frames N --screenshot FILE.png`` renders N snapshots in a real
window, writes the screenshot and exits (tests, demos). Without a display it prints one
line that points at the headless commands and exits with status 2. See docs/viewer.md.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from ...errors import UsageError
from ..scene_args import add_scene_arguments, load_with_inputs, parse_resolution
from ..tracer_args import add_path_arguments, add_seed_argument, check_path_arguments, check_seed

DEFAULT_SCENE, DEFAULT_VIEW = "office", "3"
VIEW_POLICIES = ("perceptual", "balanced", "uniform", "full")  # oracle needs a reference: pic bench


def register(sub) -> None:
    p = sub.add_parser("view", help="the interactive viewer: fly through a scene, see the allocation",
                       description="Open a window that renders a scene progressively by components, "
                       "composites them with display weights, shows the metric and the allocation as a pie "
                       "chart, and flies with WASD/Q/E and the mouse. With --frames N it renders N frames, "
                       "writes --screenshot/--exr/--record and exits. Needs a display; headless, use "
                       "`pic render` or `pic bench`. Controls: docs/viewer.md.")
    add_scene_arguments(p, required=False)
    for action in p._actions:
        if "--scene" in action.option_strings:
            action.help += f" [default: {DEFAULT_SCENE}, view {DEFAULT_VIEW}]"
    p.add_argument("--policy", choices=VIEW_POLICIES, default="perceptual", help="allocation policy")
    p.add_argument("--mode", choices=("fps", "quality"), default="fps",
                   help="fps: constant frame rate; quality: refine until --target, then stop")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of the tracer in fps mode")
    p.add_argument("--target", type=float, default=0.9, help="quality target in quality mode, in (0, 1]")
    p.add_argument("--importance", default="auto",
                   help="importance model: auto (the scene's set, pooled where it extrapolates), paper, pooled, "
                   "equal or a .toml file")
    p.add_argument("--exposure", type=float, default=None, help="display exposure in stops [default: automatic]")
    p.add_argument("--frames", type=int, default=None,
                   help="scripted run: show this many snapshots, write the outputs and exit")
    p.add_argument("--screenshot", type=Path, default=None, metavar="FILE.png",
                   help="with --frames: the window's last frame as PNG")
    p.add_argument("--exr", type=Path, default=None, metavar="DIR",
                   help="with --frames: each component of the last frame as linear EXR (+ gold, silver)")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.csv",
                   help="per-frame timings and allocations as CSV (one row per snapshot shown)")
    p.add_argument("--camera-path", dest="camera_path", type=Path, default=None, metavar="FILE.csv",
                   help="replay a camera path (a --record file or assets/camera_paths/*.csv) from its first pose; "
                   "the keys and the mouse take over when it ends")
    p.add_argument("--reproject", choices=("on", "off"), default="off",
                   help="carry the samples through camera moves (reprojected history) [default: off]")
    p.add_argument("--cache", choices=("on", "off"), default="off",
                   help="with --reproject on: fill the pixels a move leaves without indirect diffuse history "
                   "from a world-space irradiance cache [default: off]")
    p.add_argument("--denoise", nargs="?", const="fast", default=None, metavar="QUALITY",
                   help="show a still view denoised by component (Open Image Denoise, on a thread beside the "
                   "tracer); QUALITY fast, balanced or high [default when given: fast; the Display panel "
                   "toggles it]")
    p.add_argument("--force", action="store_true", help="replace output files pic did not write")
    p.add_argument("--window", default="1280x800", help="window size WxH")
    p.add_argument("--ui-fps", dest="ui_fps", type=float, default=30.0,
                   help="cap of the window's redraw rate (the tracer shares the CPU)")
    p.add_argument("--hidden", action="store_true", help="an invisible window (scripted runs)")
    p.add_argument("--screenshot-dir", dest="screenshot_dir", type=Path, default=None,
                   help="where the P key and the screenshot button write their folders [default: pic in the "
                   "user's pictures folder (XDG_PICTURES_DIR, ~/Pictures), else $XDG_DATA_HOME/pic/screenshots]")
    p.add_argument("--ground", choices=("auto", "on", "off"), default="auto",
                   help="a ground plane under the model that catches its shadow (auto: under a bare .obj/.gltf/.glb "
                   "mesh, not in a scene file; the panel toggles it)")
    p.add_argument("--camera", choices=("auto", "orbit", "fly"), default="auto",
                   help="orbit the model or fly (auto: orbit a bare mesh, fly through a scene file; O switches)")
    add_seed_argument(p, "RNG seed of the session")
    add_path_arguments(p)
    p.set_defaults(func=run)


def _window_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise UsageError(f"--window: expected WxH such as 1280x800, got {text!r}") from None
    if not (64 <= w <= 16384 and 64 <= h <= 16384):
        raise UsageError(f"--window {text}: width and height must lie in [64, 16384]")
    return w, h


def check_args(args):
    """Every check that needs no scene and no window; returns (settings, window size, recorder)."""
    from ...interactive.importance import check_model
    from ...files.outputs import check_output_dir
    from ...interactive.session import Settings
    from ...viewer.record import Recorder
    from ...viewer.screenshot import check_png_file

    settings = Settings(policy=args.policy, mode=args.mode, fps=args.fps, target=args.target,
                        importance=args.importance, exposure=args.exposure,
                        reproject=args.reproject == "on", cache=args.cache == "on",
                        denoise=args.denoise).validate()
    check_model(settings.importance)
    if args.frames is not None and args.frames < 1:
        raise UsageError(f"--frames must be at least 1, got {args.frames}")
    if args.frames is None and (args.screenshot or args.exr):
        raise UsageError("--screenshot and --exr belong to a scripted run: add --frames N")
    check_path_arguments(args)
    check_seed(args)
    if not (args.ui_fps > 0 and args.ui_fps <= 1000):
        raise UsageError(f"--ui-fps must lie in (0, 1000], got {args.ui_fps}")
    if args.screenshot is not None:
        check_png_file(args.screenshot, force=args.force)
    if args.exr is not None:
        check_output_dir(args.exr, flag="--exr", force=args.force)
    recorder = Recorder(args.record, force=args.force) if args.record is not None else None
    return settings, _window_size(args.window), recorder


def run(args) -> int:
    from ...viewer.window import HEADLESS_HINT, NoDisplay, display_problem

    problem = display_problem()
    if problem:
        print(f"pic view: {problem}; {HEADLESS_HINT}", file=sys.stderr)
        return 2
    if args.scene is None:
        args.scene = DEFAULT_SCENE
        if args.view is None and args.eye is None:
            args.view = DEFAULT_VIEW
    settings, window_size, recorder = check_args(args)
    path = None
    if args.camera_path is not None:
        from tracer.camera_path import CameraPath

        path = CameraPath.read(args.camera_path)
    scene, view, inputs = load_with_inputs(args)
    if path is not None:
        view = path.view(0.0, view.width, view.height, name=view.name)
    if args.exr is not None:
        from ...files.outputs import check_inputs_outside

        check_inputs_outside(args.exr, inputs, flag="--exr")
    render_size = parse_resolution(args.res)

    from ...viewer.window import Viewer

    label = scene.name if args.scene == scene.name else args.scene
    try:
        viewer = Viewer(scene, view, settings, scene_label=label, render_size=render_size,
                        window_size=window_size, visible=not args.hidden, ui_fps=args.ui_fps, seed=args.seed,
                        max_bounces=args.max_bounces, classification=args.classification,
                        screenshot_dir=args.screenshot_dir, recorder=recorder, sampler=args.sampler,
                        on_window_lost=lambda v: _end_with_a_lost_window(v, recorder, args),
                        ground=args.ground, camera_mode=args.camera, camera_path=path)
    except NoDisplay as exc:
        print(f"pic view: {exc}; {HEADLESS_HINT}", file=sys.stderr)
        return 2
    try:
        shown = viewer.run(frames=args.frames)
    finally:
        try:
            error = viewer.close()  # stops the tracer thread (also on Ctrl-C)
        finally:
            if recorder is not None:  # what was recorded, also when the window was destroyed from outside
                recorder.write()
    if error:
        print(f"pic view: error: the tracer failed: {error}", file=sys.stderr)
        return 1
    return _write_outputs(args, viewer, shown) if args.frames is not None else 0


def _end_with_a_lost_window(viewer, recorder, args) -> None:
    """The window was destroyed from outside (``xdotool windowclose``): called from inside the
    X error handler, where returning would hand Mesa a failed request's unset drawable size
    (app.viewer.window.XErrors). Stops the tracer, writes what was recorded and ends the
    process: status 0, or 1 for a scripted run that had not shown its frames yet."""
    try:
        if viewer.session is not None:
            viewer.session.stop(timeout=10.0)
    except Exception:  # noqa: BLE001 - ending anyway; the recording matters more
        pass
    status = 0
    try:
        if recorder is not None:
            recorder.write()
        if args.frames is not None:
            print(f"pic view: the window was closed after {viewer.shown_count} of {args.frames} frames; "
                  "no screenshot written", file=sys.stderr)
            status = 1
    except Exception as exc:  # noqa: BLE001
        print(f"pic view: error: {exc}", file=sys.stderr)
        status = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def _write_outputs(args, viewer, shown: int) -> int:
    from ...viewer.screenshot import write_component_folder, write_png_file

    finished = viewer.shown is not None and (shown >= args.frames or viewer.shown.converged)
    if not finished or viewer.last_rgb is None:
        print(f"pic view: the window closed after {shown} of {args.frames} frames; no screenshot written",
              file=sys.stderr)
        return 1
    written = []
    if args.screenshot is not None:
        written.append(str(write_png_file(args.screenshot, viewer.last_rgb, force=args.force)))
    if args.exr is not None:
        written.append(str(write_component_folder(args.exr, viewer.shown, flag="--exr", force=args.force,
                                                  extra={"scene": viewer.label})) + "/")
    if args.record is not None:
        written.append(str(args.record))
    snap = viewer.shown
    how = "converged" if snap.converged and shown < args.frames else f"{shown} frames"
    print(f"pic view: {viewer.label} / {snap.view.name} {snap.view.width}x{snap.view.height}, {how}"
          + (f"; wrote {', '.join(written)}" if written else ""))
    return 0
