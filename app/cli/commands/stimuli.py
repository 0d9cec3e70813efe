"""`pic stimuli`: per view, the eight composites and gold, equalised (Appendix A), as PNG + manifest."""
from __future__ import annotations

import json
import time
from pathlib import Path

from ...errors import UsageError
from ..tracer_args import add_seed_argument, check_seed


def register(sub) -> None:
    p = sub.add_parser("stimuli", help="render ranking-experiment stimuli: 8 composites + gold per view",
                       description="For each view: render D, ID, IG, IS and H, compose D plus every subset of "
                       "ID, IG, IS and gold, equalise contrast and hue against gold (paper Appendix A), and "
                       "write PNGs (one exposure per set) plus manifest.json and indicators.csv.")
    p.add_argument("--scene", required=True, help="scene name in assets/scenes or a scene file")
    p.add_argument("--views", nargs="+", default=None, metavar="V", help="views (default: all)")
    p.add_argument("--spp", type=int, required=True, help="samples per pixel per component")
    p.add_argument("--out", type=Path, required=True,
                   help="output directory: a new one, or one an earlier pic run wrote (its files replaced, "
                   "others kept)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out directory even if pic did not write it")
    p.add_argument("--res", default=None, help="resolution WxH (default: the views'; the paper used 512x512)")
    add_seed_argument(p)
    p.add_argument("--no-equalise", dest="equalise", action="store_false", help="skip contrast equalisation")
    p.add_argument("--no-hue-shift", dest="hue_shift", action="store_false", help="skip the albedo hue shift")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np
    from PIL import Image

    from metric import gbuffer_indicators
    from metric.stimuli import build_stimuli, display_exposure, to_srgb8

    from ...files.outputs import OutputDir
    from ..scene_args import parse_resolution
    from .metric import indicators_csv_text

    if args.spp < 1:
        raise UsageError("--spp must be at least 1")
    check_seed(args)
    resolution = parse_resolution(args.res)
    # The output is checked (and its staging folder made) before the scene is even loaded;
    # leaving the block without commit() removes the staging folder.
    with OutputDir(args.out, "stimuli", force=args.force) as out_dir:
        from tracer import load_scene
        from tracer.path_classes import COMPONENTS
        from tracer.render import render

        from ...files.outputs import recording_reads, scene_inputs

        with recording_reads() as opened:
            scene = load_scene(args.scene)
        out_dir.add_inputs(scene_inputs(scene, "--scene", opened))
        names = args.views or list(scene.views)
        if not names:
            raise UsageError(f"--scene {args.scene}: the scene has no views")
        views = [scene.view(n) for n in names]  # unknown names fail before any rendering
        tmp = out_dir.staging
        manifest = {"written_by": "pic stimuli", "scene": scene.name, "spp": args.spp, "seed": args.seed,
                    "ranking_csv": "subject,set,image,rank with set = view name, image = stimulus name, "
                                   "rank 1 = lowest quality; read back by pic scale / pic calibrate",
                    "views": {}}
        indicators = {}
        for view in views:
            t0 = time.perf_counter()
            result = render(scene, view, spp=args.spp, components=COMPONENTS, seed=args.seed,
                            resolution=resolution, progress=not args.quiet)
            comps = {c: result.image(c) for c in COMPONENTS}
            comps["gold"] = result.image("gold")
            albedo = result.gbuffer.rho_d
            images, info = build_stimuli(comps, albedo, equalise_contrast=args.equalise,
                                         shift_hue=args.hue_shift)
            exposure = display_exposure(images["gold"])
            folder = out_dir.mkdir(view.name)
            for name, img in images.items():
                if not np.all(np.isfinite(img)):
                    raise UsageError(f"view {view.name}: stimulus {name} has non-finite pixels")
                Image.fromarray(to_srgb8(img, exposure)).save(folder / f"{name}.png")
                info["images"][name]["file"] = f"{view.name}/{name}.png"
            info["exposure"] = exposure
            info["render_seconds"] = time.perf_counter() - t0
            indicators[view.name] = gbuffer_indicators(result.gbuffer)
            info["indicators"] = indicators[view.name].as_dict()
            manifest["views"][view.name] = info
            if not args.quiet:
                print(f"view {view.name}: {len(images)} stimuli ({info['render_seconds']:.1f} s)")
        (tmp / "indicators.csv").write_text(indicators_csv_text(indicators, "stimuli"), encoding="utf-8")
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n",
                                           encoding="utf-8")
        out = out_dir.commit()
    if not args.quiet:
        print(f"wrote {out}/")
    return 0
