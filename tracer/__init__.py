"""CPU component path tracer: numba kernels over an embree BVH.

Notebook use::

    from tracer import load_scene, render
    scene = load_scene("cornell")          # a name in assets/, a .toml or an .obj path
    result = render(scene, "main", spp=64)  # RenderResult: per-component mean/variance, G-buffer
"""
import os

# numba's OpenMP workers spin after each parallel kernel and take the cores from any other
# threads (embreex's thread pool in the wavefront fallback, the viewer's), so they wait
# passively.  It must be set before the OpenMP runtime starts, i.e. before the first kernel.
# Passive workers sleep at the end of every parallel kernel, though, and waking them costs
# milliseconds on these virtual CPUs, which the progressive session would pay on most frames:
# it runs the metric, the allocation and its snapshot between kernels.  So with Embree called
# from the kernels (nothing else then needs the cores between them) libgomp's workers first
# spin for some tens of milliseconds (GOMP_SPINCOUNT iterations, which override PASSIVE's zero).
# docs/speed.md, section 6, has the measurements.
if "OMP_WAIT_POLICY" not in os.environ and os.environ.get("PIC_EMBREE", "native") != "embreex":
    os.environ.setdefault("GOMP_SPINCOUNT", "3000000")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("KMP_BLOCKTIME", "0")

# Before any kernel module is imported: cached kernels are keyed on every source file of
# the package, not only their own (see tracer/kernel_cache.py).
from .kernel_cache import install as _install_kernel_cache  # noqa: E402

_install_kernel_cache()

from .errors import SceneError  # noqa: E402
from .lobes import Lobe  # noqa: E402


# Bound after the submodule of the same name is imported, so that the package attribute
# ``render`` stays this function: importing ``tracer.render`` later does not rebind it (a lazy
# wrapper here was replaced by the module as soon as anything imported ``tracer.render``).
from .render import render  # noqa: E402
from .scene_file import load_scene  # noqa: E402


__all__ = ["SceneError", "Lobe", "load_scene", "render"]
