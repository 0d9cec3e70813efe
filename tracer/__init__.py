"""CPU component path tracer: numba kernels over an embree BVH.

Notebook use::

    from tracer import load_scene, render
    scene = load_scene("cornell")          # a name in assets/, a .toml or an .obj path
    result = render(scene, "main", spp=64)  # RenderResult: per-component mean/variance, G-buffer
"""
from .errors import SceneError
from .lobes import Lobe


def load_scene(*args, **kwargs):
    from .scene_file import load_scene as _load

    return _load(*args, **kwargs)


def render(*args, **kwargs):
    from .render import render as _render

    return _render(*args, **kwargs)


__all__ = ["SceneError", "Lobe", "load_scene", "render"]
