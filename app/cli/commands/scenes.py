"""`pic scenes`: the shipped scenes, their views and metric parameter sets."""
from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("scenes", help="list the shipped scenes and their views",
                       description="List the scenes in assets/scenes with their views (eye, look-at, fov, "
                       "resolution), the components they have and their metric parameter set.")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def describe(name: str) -> dict:
    from tracer.estimators import scene_components
    from tracer.scene_file import load_scene

    scene = load_scene(name)
    return {
        "name": name,
        "file": str(scene.path),
        "triangles": int(scene.triangle_count),
        "components": list(scene_components(scene.lobes_present())),
        "metric_params": scene.metric_params,
        "views": {v.name: {"eye": [round(float(x), 4) for x in v.eye],
                           "look_at": [round(float(x), 4) for x in v.look_at],
                           "fov": float(v.fov_deg), "resolution": [v.width, v.height]}
                  for v in scene.views.values()},
    }


def run(args) -> int:
    from tracer.scene_file import list_scenes

    docs = [describe(n) for n in list_scenes()]
    if args.json:
        print(json.dumps(docs, indent=2))
        return 0
    for d in docs:
        print(f"{d['name']}  ({d['triangles']} triangles; components {' '.join(d['components'])}; "
              f"metric {d['metric_params']})")
        for vname, v in d["views"].items():
            eye = ",".join(f"{x:g}" for x in v["eye"])
            at = ",".join(f"{x:g}" for x in v["look_at"])
            print(f"    --view {vname:<8} eye {eye:<22} look-at {at:<22} fov {v['fov']:g}  "
                  f"{v['resolution'][0]}x{v['resolution'][1]}")
    print("any .toml scene file or bare .obj/.gltf/.glb also works as --scene")
    return 0
