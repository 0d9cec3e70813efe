"""`pic render`: render a view by components to EXR, PNG, the G-buffer and summary.json."""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..cli import UsageError
from ..imageio import auto_exposure, write_exr, write_png

COMPONENT_CHOICES = ("D", "ID", "IG", "IS", "H")


def register(sub) -> None:
    p = sub.add_parser("render", help="render a view by components (EXR + PNG + G-buffer + summary.json)",
                       description="Render one view of a scene by light-transport components. Writes each "
                       "component, gold (D+ID+IG+IS+H) and silver (D+ID+IG+IS) as linear EXR and "
                       "tone-mapped PNG, the G-buffer, and summary.json.")
    add_scene_arguments(p)
    p.add_argument("--spp", default="16",
                   help="samples per pixel per component: N for all, or per component such as "
                   "'ID=64,IG=32' or '8,IS=128' (a bare number is the default for the rest; default 16)")
    p.add_argument("--out", type=Path, required=True, help="output directory (replaced atomically)")
    p.add_argument("--component", action="append", default=None, metavar="C",
                   help="restrict to components (repeat or comma-separate: D,ID,IG,IS,H)")
    p.add_argument("--seed", type=int, default=0, help="RNG seed (renders are reproducible)")
    p.add_argument("--max-bounces", type=int, default=4,
                   help="indirect bounces (Cycles' convention; Mitsuba max_depth = this + 2)")
    p.add_argument("--classification", choices=("pure", "first-lobe"), default="pure",
                   help="pure: the paper's classes with hybrid H; first-lobe: Cycles-style passes, H empty")
    p.add_argument("--exposure", type=float, default=None,
                   help="PNG exposure in stops (default: automatic, from gold)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def add_scene_arguments(p) -> None:
    """--scene/--view plus the camera flags of the bare-mesh form (shared with other commands)."""
    p.add_argument("--scene", required=True,
                   help="scene name in assets/scenes, a .toml scene file, or a bare .obj/.gltf/.glb mesh")
    p.add_argument("--view", default=None, help="named view (default: the scene's first; 'cli' with --eye)")
    p.add_argument("--eye", help="camera position x,y,z (defines a view named 'cli')")
    p.add_argument("--look-at", dest="look_at", help="camera target x,y,z")
    p.add_argument("--up", default="0,1,0", help="camera up x,y,z (default 0,1,0)")
    p.add_argument("--fov", type=float, default=45.0, help="vertical field of view in degrees (default 45)")
    p.add_argument("--res", default=None, help="resolution WxH (overrides the scene's)")


def parse_resolution(text: str | None):
    if text is None:
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--res: expected WxH such as 512x512, got {text!r}") from None
    if w <= 0 or h <= 0 or w * h > 1 << 26:
        raise UsageError(f"--res: {text} is not a usable resolution")
    return w, h


def load_from_args(args):
    """(scene, view name) from --scene and the camera flags."""
    from tracer.scene import View
    from tracer.scene_file import load_scene, parse_vec3

    res = parse_resolution(args.res)
    views = None
    view_name = args.view
    if args.eye is not None or args.look_at is not None:
        if args.eye is None or args.look_at is None:
            raise UsageError("--eye and --look-at go together")
        w, h = res or (512, 512)
        views = {"cli": View("cli", parse_vec3(args.eye, "--eye"), parse_vec3(args.look_at, "--look-at"),
                             parse_vec3(args.up, "--up"), float(args.fov), w, h)}
        view_name = view_name or "cli"
    scene = load_scene(args.scene, views=views, resolution=res)
    view = scene.view(view_name)  # raises a SceneError naming the known views
    from tracer.camera import camera_basis

    camera_basis(view)  # validates the camera before anything is written
    return scene, view


def parse_components(values) -> tuple[str, ...] | None:
    if not values:
        return None
    comps = [c.strip() for v in values for c in v.split(",") if c.strip()]
    bad = [c for c in comps if c not in COMPONENT_CHOICES]
    if bad:
        raise UsageError(f"--component: unknown {', '.join(bad)} (choose from {', '.join(COMPONENT_CHOICES)})")
    return tuple(dict.fromkeys(comps))


def parse_spp(text: str) -> dict[str, int]:
    """``--spp``: 'N' or comma-separated 'C=N' items with at most one bare N (the default)."""
    default, per = 16, {}
    for item in (t.strip() for t in str(text).split(",")):
        name, sep, value = item.rpartition("=")
        name = name.strip()
        try:
            n = int(value)
        except ValueError:
            raise UsageError(f"--spp: expected N or C=N items such as ID=64, got {item!r}") from None
        if n < 1:
            raise UsageError(f"--spp must be at least 1, got {item!r}")
        if not sep:
            default = n
        elif name not in COMPONENT_CHOICES:
            raise UsageError(f"--spp: unknown component {name!r} (choose from {', '.join(COMPONENT_CHOICES)})")
        else:
            per[name] = n
    return {c: per.get(c, default) for c in COMPONENT_CHOICES}


def run(args) -> int:
    from tracer.render import render

    spp = parse_spp(args.spp)
    if args.max_bounces < 0:
        raise UsageError("--max-bounces must be >= 0")
    if args.exposure is not None and not math.isfinite(args.exposure):
        raise UsageError(f"--exposure must be a finite number of stops, got {args.exposure}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    comps = parse_components(args.component)
    scene, view = load_from_args(args)
    out = Path(args.out)
    t0 = time.perf_counter()
    result = render(scene, view, spp=spp, components=comps, seed=args.seed,
                    classification=args.classification, max_bounces=args.max_bounces,
                    progress=not args.quiet)
    seconds = time.perf_counter() - t0
    write_outputs(out, scene, view, result, args, seconds)
    if not args.quiet:
        print(f"wrote {out}/ ({seconds:.1f} s, {result.discarded} discarded samples)")
    return 0


def write_outputs(out: Path, scene, view, result, args, seconds: float) -> None:
    """Write into a temporary sibling directory, then move it into place: no partial output."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        gold = result.image("gold")
        scale = auto_exposure(gold) if args.exposure is None else 2.0 ** args.exposure
        images = {c: result.image(c) for c in result.components}
        images["gold"] = gold
        images["silver"] = result.image("silver")
        for name, img in images.items():
            write_exr(tmp / f"{name}.exr", img)
            write_png(tmp / f"{name}.png", img, scale)
        gb = result.gbuffer
        gdir = tmp / "gbuffer"
        gdir.mkdir()
        for name in ("rho_d", "rho_hg", "rho_lg", "rho_s", "normal"):
            write_exr(gdir / f"{name}.exr", getattr(gb, name))
        depth = np.where(np.isfinite(gb.depth), gb.depth, 0.0)
        write_exr(gdir / "depth.exr", depth)
        np.save(gdir / "material_id.npy", gb.material_id)
        write_png(gdir / "rho_d.png", gb.rho_d, 1.0)
        write_png(gdir / "normal.png", (0.5 * gb.normal + 0.5) ** 2.2, 1.0)
        summary = make_summary(scene, view, result, args, seconds, scale)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def make_summary(scene, view, result, args, seconds, scale) -> dict:
    per = {}
    total_rays = 0
    for name, st in result.stats.items():
        rays = st.rays + st.shadow_rays
        total_rays += rays
        secs = result.seconds.get(name, 0.0)
        per[name] = {
            "spp": result.spp.get(name, 0),
            "components": list(result.films[name].names),
            "paths": st.paths,
            "rays": st.rays,
            "shadow_rays": st.shadow_rays,
            "seconds": round(secs, 4),
            "rays_per_second": round(rays / secs, 1) if secs > 0 else None,
            "paths_per_second": round(st.paths / secs, 1) if secs > 0 else None,
            "discarded_samples": st.discarded,
        }
    return {
        "scene": scene.name,
        "scene_source": str(scene.path) if scene.path else None,
        "view": view.name,
        "resolution": [view.width, view.height],
        "seed": args.seed,
        "max_bounces": args.max_bounces,
        "classification": args.classification,
        "components": list(result.components),
        "estimators": per,
        "seconds": round(seconds, 4),
        "rays": total_rays,
        "rays_per_second": round(total_rays / seconds, 1) if seconds > 0 else None,
        "discarded_samples": result.discarded,
        "png_scale": scale,
        "metric_params": scene.metric_params,
    }
