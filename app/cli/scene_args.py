"""The scene and camera flags every command shares (``--scene``, ``--view``, ``--eye``,
``--look-at``, ``--up``, ``--fov``, ``--res``) and their one reading.

Precedence: ``--view V`` starts from the scene's view V (default: its first view) and any
explicit camera flag overrides that view's field; ``--eye`` and ``--look-at`` without
``--view`` define a fresh view named ``cli`` (up 0,1,0 and fov 45 unless given). A scene without
views has the view ``auto`` (``tracer.framing``), framing its bounding box.
"""
from __future__ import annotations

from ..errors import UsageError

DEFAULT_UP = "0,1,0"
DEFAULT_FOV = 45.0
CLI_RESOLUTION = (512, 512)


def add_scene_arguments(p, *, views: bool = True, required: bool = True) -> None:
    """--scene/--view plus the camera flags of the bare-mesh form."""
    p.add_argument("--scene", required=required,
                   help="scene name in assets/scenes (see `pic scenes`), a .toml scene file, or a bare "
                   ".obj/.gltf/.glb mesh")
    if views:
        p.add_argument("--view", default=None,
                       help="named view (default: the scene's first); camera flags override its fields")
    p.add_argument("--eye", help="camera position x,y,z")
    p.add_argument("--look-at", dest="look_at", help="camera target x,y,z")
    p.add_argument("--up", default=None, help=f"camera up x,y,z (default: the view's, else {DEFAULT_UP})")
    p.add_argument("--fov", type=float, default=None,
                   help=f"vertical field of view in degrees (default: the view's, else {DEFAULT_FOV:g})")
    p.add_argument("--res", default=None, help="resolution WxH (default: the view's)")
    p.add_argument("--env", default=None, metavar="R,G,B",
                   help="constant environment radiance (replaces the scene's; one number means grey) "
                   "[default: the scene's; a scene without lights gets the default sky]")
    p.add_argument("--env-map", dest="env_map", default=None, metavar="FILE",
                   help="equirectangular environment map (.hdr or .exr, 2:1) that replaces the scene's environment")
    p.add_argument("--env-scale", dest="env_scale", type=float, default=None, metavar="S",
                   help="multiplier of the environment map's texels (default: the scene's, else 1)")
    p.add_argument("--env-rotate", dest="env_rotate", type=float, default=None, metavar="DEG",
                   help="turn the environment map by DEG degrees about +y (default: the scene's, else 0)")


def parse_resolution(text: str | None):
    """'WxH' -> (W, H), or None for None."""
    from tracer.scene import MAX_PIXELS  # the limit of scene files too (imported here: numba is slow to load)

    if text is None:
        return None
    try:
        w, h = (int(x) for x in str(text).lower().split("x"))
    except ValueError:
        raise UsageError(f"--res: expected WxH such as 512x512, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise UsageError(f"--res {text}: width and height must be positive")
    if w * h > MAX_PIXELS:
        raise UsageError(f"--res {text}: {w * h:,} pixels is above the limit of {MAX_PIXELS:,} (8192x8192)")
    return w, h


def load_from_args(args):
    """(scene, view) from --scene, --view and the camera flags (validated before any work)."""
    scene, view, _ = load_with_inputs(args)
    return scene, view


def load_with_inputs(args):
    """(scene, view, inputs): :func:`load_from_args` and the files the scene was read from, as
    (flag, path) pairs (``app.files.outputs.OutputDir`` refuses an output folder that holds one)."""
    from tracer.camera import camera_basis
    from tracer.scene import View
    from tracer.scene_file import load_scene, parse_vec3

    res = parse_resolution(getattr(args, "res", None))
    view_name = getattr(args, "view", None)
    eye = parse_vec3(args.eye, "--eye") if args.eye is not None else None
    look_at = parse_vec3(args.look_at, "--look-at") if args.look_at is not None else None
    up = parse_vec3(args.up, "--up") if args.up is not None else None
    fov = args.fov
    if fov is not None and not 0.0 < fov < 180.0:
        raise UsageError(f"--fov must lie in (0, 180) degrees, got {fov}")
    from ..files.outputs import recording_reads, scene_inputs

    overrides = env_overrides(args)
    with recording_reads() as opened:
        scene = load_scene(args.scene, resolution=res, **overrides)
    inputs = scene_inputs(scene, "--scene", opened, overrides.get("env_map"))
    fresh = view_name is None and (eye is not None or look_at is not None)
    if fresh:
        if eye is None or look_at is None:
            hint = " (or --view V to move one of the scene's views)" if scene.views else ""
            raise UsageError(f"--eye and --look-at go together{hint}")
        w, h = res or CLI_RESOLUTION
        view = View("cli", eye, look_at, up if up is not None else parse_vec3(DEFAULT_UP, "--up"),
                    float(fov if fov is not None else DEFAULT_FOV), w, h)
    else:
        base = scene.view(view_name)  # raises a SceneError naming the known views
        view = View(base.name, eye if eye is not None else base.eye,
                    look_at if look_at is not None else base.look_at,
                    up if up is not None else base.up, float(fov if fov is not None else base.fov_deg),
                    base.width, base.height)
    camera_basis(view)  # validates the camera before anything is written
    print_notices(args, scene, view)
    return scene, view, inputs


def resolution_origin(args, scene, view) -> str:
    """What gave ``view`` (from :func:`load_from_args`) its resolution, as messages about it
    name it: ``--res``, the scene file's field, or the default."""
    if getattr(args, "res", None) is not None:
        return "--res"
    return scene.resolution_from.get(view.name, "the default resolution (--res to choose another)")


def env_overrides(args) -> dict:
    """load_scene's environment keywords from --env/--env-map/--env-scale/--env-rotate (checked here)."""
    import math

    import numpy as np

    env = getattr(args, "env", None)
    env_map = getattr(args, "env_map", None)
    scale = getattr(args, "env_scale", None)
    rotate = getattr(args, "env_rotate", None)
    if env is not None and env_map is not None:
        raise UsageError("--env and --env-map: give one environment, not both")
    out: dict = {}
    if env is not None:
        try:
            values = [float(t) for t in str(env).replace(" ", "").split(",")]
        except ValueError:
            raise UsageError(f"--env: expected R,G,B (or one number), got {env!r}") from None
        if len(values) == 1:
            values = values * 3
        if len(values) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
            raise UsageError(f"--env: expected three finite non-negative numbers R,G,B, got {env!r}")
        out["env"] = np.array(values)
    if env_map is not None:
        out["env_map"] = env_map
    if scale is not None:
        if not (math.isfinite(scale) and scale >= 0):
            raise UsageError(f"--env-scale must be a finite number >= 0, got {scale}")
        out["env_scale"] = scale
    if rotate is not None:
        if not math.isfinite(rotate):
            raise UsageError(f"--env-rotate must be a finite number of degrees, got {rotate}")
        out["env_rotate"] = rotate
    return out


def print_notices(args, scene, view=None) -> None:
    """The scene's load notices (``Scene.notices``) as ``pic CMD: note: ...`` lines on stderr,
    unless --quiet; the auto-framing one only when ``view`` is the auto view (None: always)."""
    import sys

    from tracer.framing import AUTO_VIEW

    if getattr(args, "quiet", False):
        return
    command = getattr(args, "command", None) or "pic"
    for key, text in scene.notices.items():
        if key == "views" and view is not None and view.name != AUTO_VIEW:
            continue
        print(f"pic {command}: note: {text}", file=sys.stderr)


VECTOR_FLAGS = ("--eye", "--look-at", "--up", "--env", "--env-scale", "--env-rotate")


def join_negative_vectors(argv: list[str]) -> list[str]:
    """``--eye -1,2,3`` -> ``--eye=-1,2,3``: argparse takes a value starting with '-' for a flag
    unless it is a plain number, so coordinate lists with a negative first value need this."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in VECTOR_FLAGS and i + 1 < len(argv) and argv[i + 1].startswith("-") and _numbers(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _numbers(text: str) -> bool:
    try:
        [float(t) for t in text.split(",")]
    except ValueError:
        return False
    return True
