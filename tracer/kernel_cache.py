"""numba's on-disk kernel cache, keyed on the whole ``tracer`` package.

numba stamps each cached kernel with the hash of the one source file that defines it, but
the cached machine code also holds every device function the kernel calls or inlines from
other files: after an edit to ``bsdf.py`` the megakernel of ``megakernel.py`` would load
from the cache with the old BSDF in it, silently.  :func:`install` makes the stamp of every
kernel defined in this package also carry a digest of all the package's sources, so any
edit to any of them recompiles its kernels, and an unchanged package loads them as before.
It must run before the first ``@njit(cache=True)`` decoration in the package (numba takes
the stamp then): ``tracer/__init__.py`` calls it first.

The stamp also covers :data:`COMPILED_IN`, the files outside the package whose values the
kernels compile in (numba freezes a module-level number a kernel reads as a constant).
"""
from __future__ import annotations

import hashlib
import os

_PACKAGE = os.path.dirname(os.path.abspath(__file__))
# metric/colour.py: the luminance weights of tracer/bsdf.py (metric sits beside tracer, in the
# source tree and in an install alike).
COMPILED_IN = (os.path.join(os.path.dirname(_PACKAGE), "metric", "colour.py"),)
_installed = False


def package_digest(root: str = _PACKAGE) -> str:
    """sha256 over the relative paths and bytes of every ``.py`` file under ``root``."""
    h = hashlib.sha256()
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for name in sorted(filenames):
            if name.endswith(".py"):
                path = os.path.join(dirpath, name)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as f:
                    h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def kernel_digest(root: str = _PACKAGE, compiled_in=COMPILED_IN) -> str:
    """sha256 over :func:`package_digest` of ``root`` and the bytes of each ``compiled_in`` file
    that exists (a baseline package extracted alone has none beside it)."""
    h = hashlib.sha256(package_digest(root).encode())
    for path in compiled_in:
        if os.path.isfile(path):
            h.update(os.path.basename(path).encode())
            with open(path, "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def _in_package(locator) -> bool:
    path = getattr(locator, "_py_file", None)
    return bool(path) and os.path.abspath(path).startswith(_PACKAGE + os.sep)


def install() -> bool:
    """Key the cache of this package's kernels on :func:`kernel_digest` as well; idempotent.
    Returns False where numba's cache internals are not the expected ones (then numba's own
    per-file stamp stays, and ``pic cache --clear`` is the remedy)."""
    global _installed
    if _installed:
        return True
    try:
        from numba.core import caching

        impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")  # 0.68 / older
        classes = impl._locator_classes
    except (ImportError, AttributeError):  # pragma: no cover - other numba versions
        return False
    digest = kernel_digest()

    def stamped(cls):
        def get_source_stamp(self, _own=cls.get_source_stamp):
            own = _own(self)
            return (own, digest) if _in_package(self) else own

        return type(cls.__name__, (cls,), {"get_source_stamp": get_source_stamp,
                                           "__module__": __name__, "__doc__": cls.__doc__})

    classes[:] = [stamped(cls) for cls in classes]
    _installed = True
    return True
