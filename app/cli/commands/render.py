"""`pic render`: render a view by components to EXR, PNG, the G-buffer and summary.json."""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ...errors import UsageError
from ...files.imageio import MAX_EXPOSURE_STOPS, auto_exposure, preview_exposure, write_exr, write_png
from ..scene_args import add_scene_arguments, load_with_inputs, resolution_origin
from ..tracer_args import (add_path_arguments, add_seed_argument, check_path_arguments, check_seed,
                           print_compile_notice)

PREVIEW_DIR = "preview"  # each component's PNG exposed on its own (the top-level PNGs share one)


def register(sub) -> None:
    p = sub.add_parser("render", help="render a view by components (EXR + PNG + G-buffer + summary.json)",
                       description="Render one view of a scene by light-transport components. Writes each "
                       "component, gold (D+ID+IG+IS+H) and silver (D+ID+IG+IS) as linear EXR and "
                       "tone-mapped PNG, the G-buffer, and summary.json.")
    add_scene_arguments(p)
    p.add_argument("--spp", action="append", default=None, metavar="SPP",
                   help="samples per pixel: N for every component, or items such as 'ID=64,IG=32' or "
                   "'8,IS=128' (a bare N is the default for the rest; repeatable) [default: 16]")
    p.add_argument("--out", type=Path, required=True,
                   help="output directory; in one an earlier pic run wrote, pic's files are replaced "
                   "and any other file is kept")
    p.add_argument("--force", action="store_true",
                   help="replace --out as a whole even if it is a folder pic did not write")
    p.add_argument("--component", action="append", default=None, metavar="C",
                   help="restrict to components (repeat or comma-separate: D,ID,IG,IS,H) [default: all "
                   "the scene has]")
    add_seed_argument(p)
    add_path_arguments(p)
    p.add_argument("--exposure", type=float, default=None,
                   help="PNG exposure in stops [default: automatic, from the rendered sum]")
    p.add_argument("--sampling", choices=("shared", "separate", "shared-primary"), default="shared",
                   help="shared: one camera path per sample serves every component (the full tracer, "
                   "each contribution routed to its class; per-component spp become survival "
                   "probabilities); separate: one independent estimator per component, as the paper; "
                   "shared-primary: separate's estimators sharing each sample's camera ray and first hit")
    p.add_argument("--denoise", nargs="?", const="fast", default=None, metavar="QUALITY",
                   help="also write denoised/: each component denoised by Open Image Denoise with its "
                   "own guides, their composite gold, and gold-whole (the raw gold denoised as one "
                   "image); QUALITY fast, balanced or high [default when given: fast]")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    p.set_defaults(func=run)


def parse_components(values) -> tuple[str, ...] | None:
    from tracer.path_classes import COMPONENTS  # here, not at the top: `pic --help` loads no numba

    if not values:
        return None
    comps = [c.strip() for v in values for c in v.split(",") if c.strip()]
    bad = [c for c in comps if c not in COMPONENTS]
    if bad:
        raise UsageError(f"--component: unknown {', '.join(bad)} (choose from {', '.join(COMPONENTS)})")
    return tuple(dict.fromkeys(comps))


def parse_spp(values) -> dict[str, int]:
    """``--spp`` (one string or a list from repeated flags): 'N' or comma-separated 'C=N' items,
    with at most one bare N (the default for the components not named)."""
    from tracer.path_classes import COMPONENTS
    from tracer.render import DEFAULT_SPP

    if values is None:
        values = []
    elif isinstance(values, str):
        values = [values]
    default, per = None, {}
    for item in (t.strip() for v in values for t in str(v).split(",")):
        name, sep, value = item.rpartition("=")
        name = name.strip()
        try:
            n = int(value)
        except ValueError:
            raise UsageError(f"--spp: expected N or C=N items such as ID=64, got {item!r}") from None
        if n < 1:
            raise UsageError(f"--spp must be at least 1, got {item!r}")
        if not sep:
            if default is not None and default != n:
                raise UsageError(f"--spp: two defaults ({default} and {n}); give one bare N and C=N for "
                                 "the rest, e.g. 8,IS=128")
            default = n
        elif name not in COMPONENTS:
            raise UsageError(f"--spp: unknown component {name!r} (choose from {', '.join(COMPONENTS)})")
        elif name in per and per[name] != n:
            raise UsageError(f"--spp: {name} given twice ({per[name]} and {n})")
        else:
            per[name] = n
    default = DEFAULT_SPP if default is None else default
    return {c: per.get(c, default) for c in COMPONENTS}


def check_memory(view, components, flag: str = "--res") -> None:
    """Refuse a render whose buffers would not fit in the memory the machine has available;
    ``flag`` names what gave the resolution (``scene_args.resolution_origin``)."""
    from tracer.render import available_memory, estimate_memory

    need = estimate_memory(view.width, view.height, components)
    have = available_memory()
    if have is not None and need > 0.8 * have:
        raise UsageError(f"{flag} {view.width}x{view.height}: the render needs about {need / 1e9:.1f} GB, "
                         f"more than the {have / 1e9:.1f} GB this machine has available; use a smaller "
                         "resolution")


def run(args) -> int:
    from tracer.estimators import scene_components
    from tracer.render import render

    from ...files.outputs import OutputDir

    spp = parse_spp(args.spp)
    check_path_arguments(args)
    check_seed(args)
    if args.exposure is not None and not abs(args.exposure) <= MAX_EXPOSURE_STOPS:
        raise UsageError(f"--exposure must lie in [-{MAX_EXPOSURE_STOPS:g}, {MAX_EXPOSURE_STOPS:g}] stops, "
                         f"got {args.exposure}")
    requested = parse_components(args.component)
    check_denoise(args)
    scene, view, inputs = load_with_inputs(args)
    have = scene_components(scene.lobes_present(), args.classification)
    comps = have if requested is None else tuple(c for c in requested if c in have)
    missing = [c for c in (requested or ()) if c not in have]
    if missing:
        why = ", ".join(f"{c} ({_absence(c, args.classification)})" for c in missing)
        if not comps:
            raise UsageError(f"--component: {scene.name} has no {why}; it has {', '.join(have)}")
        if not args.quiet:
            print(f"pic render: note: {scene.name} has no {why}; rendering {', '.join(comps)}",
                  file=sys.stderr)
    check_memory(view, comps, resolution_origin(args, scene, view))
    with OutputDir(args.out, "render", force=args.force, inputs=inputs) as out:
        print_compile_notice(args)
        t0 = time.perf_counter()
        result = render(scene, view, spp=spp, components=comps, seed=args.seed,
                        classification=args.classification, max_bounces=args.max_bounces,
                        progress=not args.quiet, estimators=args.sampling, sampler=args.sampler)
        seconds = time.perf_counter() - t0 - result.warmup_seconds
        written = write_outputs(out, scene, view, result, comps, args, seconds)
        denoise_seconds = 0.0
        if args.denoise:
            t_dn = time.perf_counter()
            written.append(write_denoised(out, scene, view, result, comps, args.denoise))
            denoise_seconds = time.perf_counter() - t_dn
        out.commit()
    if not args.quiet:
        dn = f", denoised in {denoise_seconds:.2f} s" if args.denoise else ""
        print(f"wrote {args.out}/ ({', '.join(written)}; {seconds:.1f} s{dn}, {result.discarded} discarded samples)")
    return 0


def check_denoise(args) -> None:
    """``--denoise``: a known quality, and Open Image Denoise loadable (checked before rendering)."""
    if args.denoise is None:
        return
    from ...denoise import QUALITIES, DenoiserUnavailable
    from ...denoise.oidn_filter import shared

    if args.denoise not in QUALITIES:
        raise UsageError(f"--denoise {args.denoise}: choose a quality from {', '.join(QUALITIES)}")
    try:
        shared()._get_device()
    except DenoiserUnavailable as exc:
        raise UsageError(f"--denoise: {exc}") from None


def write_denoised(out, scene, view, result, comps, quality: str) -> str:
    """denoised/: each rendered component denoised with its guides, their composite gold (when
    every component was rendered) and gold-whole (the raw gold denoised as one image), as EXR
    and PNG at the raw images' exposure, and denoised/summary.json with what it cost."""
    from tracer.camera import camera_basis

    from ...denoise import denoise_components, denoise_gold

    folder = out.mkdir("denoised")
    gb = result.gbuffer
    dn = denoise_components({c: result.image(c) for c in comps}, scene, camera_basis(view), gb, quality)
    images = {c: dn.images[c] for c in comps}
    seconds = dict(dn.seconds)
    whole = set(result.components) <= set(comps)
    if whole:
        images["gold"] = dn.images["gold"]
        t0 = time.perf_counter()
        images["gold-whole"] = denoise_gold(result.image("gold"), gb, quality, scene=scene)
        seconds["gold-whole"] = time.perf_counter() - t0
    summary = json.loads((out.staging / "summary.json").read_text())
    scale = summary["png_scale"]
    for name, img in images.items():
        write_exr(folder / f"{name}.exr", img)
        write_png(folder / f"{name}.png", img, scale)
    doc = {"written_by": "pic render --denoise", "denoiser": "Intel Open Image Denoise (pyoidn), RT filter, HDR",
           "quality": quality, "images": list(images),
           "seconds": {k: round(v, 4) for k, v in seconds.items()},
           "components_seconds": round(sum(dn.seconds.values()), 4),
           "guides": {**dn.guides, **({"gold-whole": "the raw gold as one image; visible albedo and normal"}
                                      if whole else {})},
           "clean_aux": True, "png_scale": scale}
    (folder / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    summary["denoise"] = {"folder": "denoised", "quality": quality, "seconds": doc["components_seconds"]}
    (out.staging / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return "denoised/"


def _absence(component: str, classification: str) -> str:
    if component == "H":
        return ("hybrid paths: H needs two kinds of lobe" if classification == "pure"
                else "H in first-lobe classification")
    return {"ID": "diffuse", "IG": "glossy", "IS": "specular"}[component] + " lobe"


def write_outputs(out, scene, view, result, comps, args, seconds: float) -> list[str]:
    """Write the rendered components (and gold / silver when every part was rendered) into the
    staging folder ``out.staging``; returns the image names written."""
    tmp = out.staging
    have = result.components
    images = {c: result.image(c) for c in comps}
    if set(have) <= set(comps):
        images["gold"] = result.image("gold")
    if set(c for c in have if c != "H") <= set(comps):
        images["silver"] = result.image("silver")
    exposure_source = images.get("gold", sum(images.values()))
    scale = auto_exposure(exposure_source) if args.exposure is None else 2.0 ** args.exposure
    for name, img in images.items():
        write_exr(tmp / f"{name}.exr", img)
        write_png(tmp / f"{name}.png", img, scale)
    previews = write_previews(out.mkdir(PREVIEW_DIR), {c: images[c] for c in comps})
    gb = result.gbuffer
    gdir = out.mkdir("gbuffer")
    for name in ("rho_d", "rho_hg", "rho_lg", "rho_s", "normal"):
        write_exr(gdir / f"{name}.exr", getattr(gb, name))
    depth = np.where(np.isfinite(gb.depth), gb.depth, 0.0)
    write_exr(gdir / "depth.exr", depth)
    np.save(gdir / "material_id.npy", gb.material_id)
    write_png(gdir / "rho_d.png", gb.rho_d, 1.0)
    write_png(gdir / "normal.png", (0.5 * gb.normal + 0.5) ** 2.2, 1.0)
    summary = make_summary(scene, view, result, comps, list(images), args, seconds, scale)
    summary["png"] = png_summary(list(images), scale, args.exposure, previews)
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return list(images)


def write_previews(folder, images: dict) -> dict:
    """Each component's PNG exposed on its own (``imageio.preview_exposure``) into ``folder``;
    returns name -> scale (None for an all-zero image, written black)."""
    scales = {}
    for name, img in images.items():
        s = preview_exposure(img)
        write_png(folder / f"{name}.png", img, s if s is not None else 1.0)
        scales[name] = s
    return scales


def png_summary(names: list[str], scale: float, exposure, previews: dict) -> dict:
    """summary.json's ``png``: which PNGs share one exposure and which are exposed alone."""
    return {
        "shared": {"files": [f"{n}.png" for n in names], "scale": scale,
                   "exposure_stops": round(math.log2(scale), 4) if 0.0 < scale < math.inf else None,
                   "exposure": "--exposure" if exposure is not None else "automatic, from gold",
                   "use": "one exposure for every image: compare components and composites"},
        "preview": {"files": {n: f"{PREVIEW_DIR}/{n}.png" for n in previews},
                    "scale": previews,
                    "exposure_stops": {n: (round(math.log2(s), 4) if s is not None else None)
                                       for n, s in previews.items()},
                    "all_zero": [n for n, s in previews.items() if s is None],
                    "exposure": "each component alone: the 97th percentile of its lit pixels' luminance "
                                "maps to 0.85 (an all-zero component is black, scale null)",
                    "use": "see what one component holds; not for comparing components"},
    }


def make_summary(scene, view, result, comps, images, args, seconds, scale) -> dict:
    """summary.json: what was rendered, how, and at what cost.

    ``estimators`` is keyed by estimator: D, ID, IG, IS are the dedicated estimators of those
    components; ``full`` is the routing path tracer whose H class is the H image (``serves``).
    With ``--sampling shared`` only ``full`` runs and serves every component; its ``spp`` is
    camera paths per pixel and ``survival`` each class's q_c (expected spp = q_c x spp).
    With ``--sampling shared-primary`` the estimators' paths are interleaved batch by batch, so
    one clock covers them all (each estimator's ``seconds`` is null) and D's rays include the
    shared camera rays.
    """
    shared = result.estimators == "shared"
    per = {}
    total_rays = 0
    for name, st in result.stats.items():
        rays = st.rays + st.shadow_rays
        total_rays += rays
        secs = result.seconds.get(name)
        per[name] = {
            "serves": (list(result.films[name].names) if shared else ["H"]) if name == "full" else [name],
            "spp": result.spp.get(name, 0),
            "records": list(result.films[name].names),
            "paths": st.paths,
            "rays": st.rays,
            "shadow_rays": st.shadow_rays,
            "seconds": round(secs, 4) if secs is not None else None,
            "rays_per_second": round(rays / secs, 1) if secs else None,
            "paths_per_second": round(st.paths / secs, 1) if secs else None,
            "discarded_samples": st.discarded,
        }
        if shared and name == "full":
            per[name]["survival"] = {c: round(q, 6) for c, q in result.survival.items()}
    return {
        "written_by": "pic render",
        "scene": scene.name,
        "scene_source": str(scene.path) if scene.path else None,
        "view": view.name,
        "camera": {"eye": list(map(float, view.eye)), "look_at": list(map(float, view.look_at)),
                   "up": list(map(float, view.up)), "fov_deg": float(view.fov_deg)},
        "resolution": [view.width, view.height],
        "environment": scene.env.summary(),
        "seed": args.seed,
        "max_bounces": args.max_bounces,
        "classification": args.classification,
        "sampling": result.estimators,
        "sampler": args.sampler,
        "scene_components": list(result.components),
        "components": list(comps),
        "images": list(images),
        "estimators": per,
        "seconds": round(seconds, 4),
        "warmup_seconds": round(result.warmup_seconds, 4),
        "rays": total_rays,
        "rays_per_second": round(total_rays / seconds, 1) if seconds > 0 else None,
        "discarded_samples": result.discarded,
        "png_scale": scale,
        "metric_params": scene.metric_params,
        "material_names": {str(i): name for i, name in enumerate(scene.material_names)},
    }
