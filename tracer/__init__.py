"""CPU component path tracer: numba kernels over an embree BVH.

Notebook use::

    from tracer import load_scene, render
    scene = load_scene("cornell")          # a name in assets/, a .toml or an .obj path
    result = render(scene, "main", spp=64)  # RenderResult: per-component mean/variance, G-buffer
"""
import os

# numba's OpenMP workers spin after each parallel kernel and steal the cores
# from any other threads (embreex's thread pool in the wavefront fallback, the
# viewer's); passive waiting doubled throughput when Embree ran on that pool
# (`pic speed`, cornell 256x256: 0.51 -> 0.91 M paths/s for the full tracer).
# The megakernel runs one parallel region per batch; there active and passive
# waiting measured alike within this machine's noise (0.9-1.5 M paths/s either way).
# It must be set before the OpenMP runtime starts, i.e. before the first kernel.
# Passive workers sleep at the end of every parallel kernel, though, and on these virtual
# CPUs one that has slept for 10 ms or more takes 4-6 ms to wake (a parallel launch after
# 1-5 ms idle: 10-80 us), which the progressive session paid on most frames: it runs the
# metric, the allocation and its snapshot between kernels.  So with Embree called from the
# kernels (nothing else then needs the cores between them) libgomp's workers first spin for
# about 50 ms (GOMP_SPINCOUNT iterations, which override PASSIVE's zero).  A 30 fps cornell
# 256x256 session reached 1.02-1.28 times the samples in 6 s; `pic render` measured alike.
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
