"""Screenshot files: the window as PNG, each component of the snapshot shown as EXR.

Like every pic output (app.files.outputs), nothing is overwritten that pic did not write: a PNG
pic writes carries a ``written_by`` text chunk, and a screenshot folder is an
:class:`app.files.outputs.OutputDir` (with its marker file).
"""
from __future__ import annotations

import json
import os
import re
import shlex
import time
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..files.outputs import OutputDir, atomic_write, check_output_file

PNG_KEY = "written_by"


def png_written_by_pic(path: Path) -> bool:
    """True when ``path`` is a PNG whose ``written_by`` text chunk names pic."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return im.format == "PNG" and str(im.text.get(PNG_KEY, "")).startswith("pic")
    except Exception:  # noqa: BLE001 - not an image, unreadable: not ours
        return False


def check_png_file(path: Path, *, flag: str = "--screenshot", force: bool = False) -> None:
    """Raise a UsageError unless a PNG may be written at ``path`` (before any work)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise UsageError(f"{flag} {path}: the screenshot is a PNG; give a file name ending in .png")
    check_output_file(path, flag=flag, force=force or png_written_by_pic(path))


def write_png_file(path: Path, rgb: np.ndarray, *, flag: str = "--screenshot", force: bool = False,
                   note: str = "pic view") -> Path:
    """Write (H, W, 3) uint8 ``rgb`` (row 0 at the top) as a PNG, atomically, signed as pic's."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    path = Path(path)
    check_png_file(path, flag=flag, force=force)
    info = PngInfo()
    info.add_text(PNG_KEY, note)
    image = Image.fromarray(np.ascontiguousarray(rgb, np.uint8))
    return atomic_write(path, lambda tmp: image.save(tmp, format="PNG", pnginfo=info))


def component_images(snap) -> dict[str, np.ndarray]:
    """The snapshot's images by name: each component, gold, and silver when it differs."""
    images = {c: snap.image(c) for c in snap.components}
    images["gold"] = snap.image("gold")
    if "H" in snap.components:
        images["silver"] = snap.image("silver")
    return images


def snapshot_info(snap, extra: dict | None = None) -> dict:
    view = snap.view
    info = {
        "written_by": "pic view",
        "frame": snap.frame,
        "view": view.name,
        "camera": {"eye": [float(v) for v in view.eye], "look_at": [float(v) for v in view.look_at],
                   "up": [float(v) for v in view.up], "fov_deg": float(view.fov_deg)},
        "resolution": [view.width, view.height],
        "spp": {c: float(v) for c, v in snap.spp.items()},
        "shares": {c: float(v) for c, v in snap.shares.items()},
        "weights": {c: float(v) for c, v in snap.weights.weight.items()},
        "flags": list(snap.weights.flags),
        "quality": snap.quality,
        "predicted_quality": snap.predicted_quality,
        "elapsed": snap.elapsed,
        "exposure_scale": snap.exposure_scale,
        "settings": {"policy": snap.settings.policy, "mode": snap.settings.mode, "fps": snap.settings.fps,
                     "target": snap.settings.target, "importance": snap.settings.importance},
    }
    info.update(extra or {})
    return info


def write_component_folder(target: Path, snap, window_rgb: np.ndarray | None = None, *,
                           flag: str = "--exr", force: bool = False, extra: dict | None = None) -> Path:
    """A folder with each component (and gold, silver) as linear EXR, the window as
    ``window.png`` when given, and ``snapshot.json``; replaced only if pic wrote it."""
    from ..files.imageio import write_exr

    with OutputDir(Path(target), "view", flag=flag, force=force) as out:
        for name, image in component_images(snap).items():
            write_exr(out.staging / f"{name}.exr", image)
        if window_rgb is not None:
            write_png_file(out.staging / "window.png", window_rgb, flag=flag, force=True)
        (out.staging / "snapshot.json").write_text(json.dumps(snapshot_info(snap, extra), indent=2) + "\n",
                                                    encoding="utf-8")
        return out.commit()


def _pictures_dir(home: Path) -> Path | None:
    """The user's pictures folder: ``$XDG_PICTURES_DIR``, else the one xdg-user-dirs names in
    ``$XDG_CONFIG_HOME/user-dirs.dirs``, else ``~/Pictures``; None unless it exists."""
    named = os.environ.get("XDG_PICTURES_DIR")
    if not named:
        config = Path(os.environ.get("XDG_CONFIG_HOME") or home / ".config") / "user-dirs.dirs"
        try:
            for line in config.read_text(encoding="utf-8").splitlines():
                key, _, value = line.partition("=")
                if key.strip() == "XDG_PICTURES_DIR" and value.strip():
                    named = " ".join(shlex.split(value.strip())).replace("$HOME", str(home))
        except (OSError, ValueError):
            pass
    for candidate in ([Path(named).expanduser()] if named else []) + [home / "Pictures"]:
        if candidate.is_dir() and candidate.resolve() != home.resolve():
            return candidate
    return None


def default_screenshot_dir() -> Path:
    """Where P, F12 and the screenshot button write without ``--screenshot-dir``: ``pic`` in
    the user's pictures folder (:func:`_pictures_dir`), else ``$XDG_DATA_HOME/pic/screenshots``
    (``~/.local/share/pic/screenshots``); never the working directory, which may be a clone."""
    home = Path.home()
    pictures = _pictures_dir(home)
    if pictures is not None:
        return pictures / "pic"
    return Path(os.environ.get("XDG_DATA_HOME") or home / ".local" / "share") / "pic" / "screenshots"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", str(text)).strip("-.") or "scene"


def next_screenshot_folder(base: Path, scene: str, view: str | None) -> Path:
    """A new folder name under ``base``: ``<scene>-<view>-<date>-<time>[-n]``."""
    stem = f"{_slug(Path(scene).stem if ('/' in scene or '.' in scene) else scene)}-{_slug(view or 'free')}-" \
           f"{time.strftime('%Y%m%d-%H%M%S')}"
    candidate = Path(base) / stem
    n = 1
    while candidate.exists():
        n += 1
        candidate = Path(base) / f"{stem}-{n}"
    return candidate
