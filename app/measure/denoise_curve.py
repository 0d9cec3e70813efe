"""Each component's error after denoising against its samples per pixel, the measurement a
denoise-aware allocation would be fitted to (docs/denoising.md, "Error against samples").

``python -m app.measure.denoise_curve SCENE VIEW [--res N] [--spp 1,2,4,8,16,32]``: renders
the view at each spp (the full tracer, a fixed seed per spp) and two independent references,
denoises every component with its guides (``app.denoise``) and prints, per component, the
relative MSE of the raw and the denoised image against the references' mean, on gold's scale
(err^2 / (gold^2 + 0.01), the references' own noise subtracted; emitters seen directly and
the background left out, as the denoiser leaves them raw), with the log-log slope of each
(-1: the error falls as 1/n).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np


def denoise_curves(scene, view, spps, *, reference_spp: int = 256, quality: str = "fast", seed: int = 17) -> dict:
    """{component: {"raw": [relative MSE per spp], "denoised": [...]}} and "spp" (module docstring)."""
    from tracer.camera import camera_basis
    from tracer.render import render

    from ..denoise import components as dc

    refs = [render(scene, view, spp=reference_spp, seed=900 + k) for k in range(2)]
    cam = camera_basis(view)
    gb = refs[0].gbuffer
    keep = dc.emitter_pixels(scene, gb)
    ok = ~keep & (gb.material_id >= 0)
    comps = refs[0].components
    mirror = dc.mirror_guides(scene, cam, gb)
    ref = {c: 0.5 * (refs[0].image(c).astype(np.float64) + refs[1].image(c).astype(np.float64)) for c in comps}
    ref_var = {c: (refs[0].image(c).astype(np.float64) - refs[1].image(c).astype(np.float64)) ** 2 / 4.0
               for c in comps}  # the variance of the two references' mean
    den = sum(ref.values()) ** 2 + 0.01

    def relmse(x, c):
        e = (np.asarray(x, np.float64) - ref[c]) ** 2 - ref_var[c]
        return float(np.mean((e / den)[ok])) if ok.any() else 0.0

    out = {c: {"raw": [], "denoised": []} for c in comps}
    for n in spps:
        r = render(scene, view, spp=int(n), seed=seed + int(n))
        for c in comps:
            g = dc.component_guides(c, scene, cam, r.gbuffer, _mirror=mirror)
            y = dc.denoise_image(r.image(c), g, r.gbuffer, quality, keep=keep)
            out[c]["raw"].append(relmse(r.image(c), c))
            out[c]["denoised"].append(relmse(y, c))
    return {"spp": list(spps), "components": out}


def slope(spps, values) -> float:
    """The log-log slope of ``values`` against ``spps`` (values below 1e-12 read as 1e-12)."""
    return float(np.polyfit(np.log(np.asarray(spps, float)), np.log(np.maximum(np.asarray(values, float), 1e-12)),
                            1)[0])


def main(argv=None) -> int:
    from tracer import load_scene

    p = argparse.ArgumentParser(prog="python -m app.measure.denoise_curve", description=__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("view")
    p.add_argument("--res", type=int, default=128)
    p.add_argument("--spp", default="1,2,4,8,16,32")
    p.add_argument("--reference-spp", dest="reference_spp", type=int, default=256)
    p.add_argument("--quality", default="fast")
    args = p.parse_args(argv)
    spps = [int(t) for t in args.spp.split(",") if t.strip()]
    scene = load_scene(args.scene, resolution=(args.res, args.res))
    res = denoise_curves(scene, scene.view(args.view), spps, reference_spp=args.reference_spp, quality=args.quality)
    print(f"{args.scene} {args.view} {args.res}x{args.res}: relative MSE on gold's scale at spp {spps}")
    for c, d in res["components"].items():
        raw, dn = d["raw"], d["denoised"]
        print(f"{c:3} raw      " + " ".join(f"{v:.2e}" for v in raw) + f"   slope {slope(spps, raw):+.2f}")
        print("    denoised " + " ".join(f"{v:.2e}" for v in dn) + f"   slope {slope(spps, dn):+.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
