"""Cached kernels are keyed on every source file of the tracer package and on the files outside it
whose values they compile in (tracer/kernel_cache.py)."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numba

import tracer  # noqa: F401 - installs the package-wide stamp
from tracer import film_kernels, kernel_cache


def test_digest_follows_every_source_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not source\n")
    first = kernel_cache.package_digest(str(tmp_path))
    assert kernel_cache.package_digest(str(tmp_path)) == first
    (tmp_path / "notes.txt").write_text("changed, but not source\n")
    assert kernel_cache.package_digest(str(tmp_path)) == first
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert kernel_cache.package_digest(str(tmp_path)) != first


def test_package_kernels_carry_the_package_digest():
    assert kernel_cache.install()  # idempotent; tracer/__init__ ran it already
    stamp = film_kernels.flush_paths._cache._cache_file._source_stamp
    assert isinstance(stamp, tuple) and stamp[1] == kernel_cache.kernel_digest()


def test_digest_follows_the_files_the_kernels_compile_in(tmp_path):
    import metric.colour

    assert os.path.abspath(metric.colour.__file__) in map(os.path.abspath, kernel_cache.COMPILED_IN)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    constants = tmp_path / "colour.py"
    constants.write_text("W = 1.0\n")
    first = kernel_cache.kernel_digest(str(tmp_path / "pkg"), (str(constants),))
    assert kernel_cache.kernel_digest(str(tmp_path / "pkg"), (str(constants),)) == first
    constants.write_text("W = 2.0\n")
    assert kernel_cache.kernel_digest(str(tmp_path / "pkg"), (str(constants),)) != first


def test_kernels_outside_the_package_keep_numbas_stamp():
    @numba.njit(cache=True)
    def outside(x):
        return x + 1

    assert not isinstance(outside._cache._cache_file._source_stamp, tuple)


def test_an_edit_to_a_callee_file_recompiles_the_caller(tmp_path):
    """The failure this guards against, end to end: kernel k in one file calls f from another;
    editing only f's file must change what the cached k computes."""
    pkg = tmp_path / "tracer"
    pkg.mkdir()
    (pkg / "kernel_cache.py").write_bytes(Path(kernel_cache.__file__).read_bytes())
    (pkg / "__init__.py").write_text("from .kernel_cache import install\ninstall()\n")
    (pkg / "callee.py").write_text("from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    (pkg / "caller.py").write_text("from numba import njit\nfrom .callee import f\n"
                                   "@njit(cache=True)\ndef k(x):\n    return f(x) * 10\n")
    run = textwrap.dedent("""
        import sys
        sys.path.insert(0, sys.argv[1])
        from tracer.caller import k
        print(k(1))
    """)

    def result():
        out = subprocess.run([sys.executable, "-c", run, str(tmp_path)], capture_output=True, text=True,
                             check=True, env={"PATH": "", "NUMBA_CACHE_DIR": str(tmp_path / "cache")})
        return int(out.stdout.split()[-1])

    assert result() == 20
    assert result() == 20  # from the cache
    (pkg / "callee.py").write_text("from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x + 2\n")
    assert result() == 30


def test_an_edit_to_a_compiled_in_constant_recompiles_the_kernel(tmp_path):
    """A kernel reading a number from metric/colour.py (as tracer/bsdf.py reads the luminance
    weights): numba freezes it at compile time, so editing only that file must recompile."""
    pkg = tmp_path / "tracer"
    pkg.mkdir()
    (pkg / "kernel_cache.py").write_bytes(Path(kernel_cache.__file__).read_bytes())
    (pkg / "__init__.py").write_text("from .kernel_cache import install\ninstall()\n")
    (pkg / "caller.py").write_text("from numba import njit\nfrom metric.colour import W\n"
                                   "@njit(cache=True)\ndef k(x):\n    return x * W\n")
    (tmp_path / "metric").mkdir()
    (tmp_path / "metric" / "__init__.py").write_text("")
    (tmp_path / "metric" / "colour.py").write_text("W = 10.0\n")
    run = textwrap.dedent("""
        import sys
        sys.path.insert(0, sys.argv[1])
        from tracer.caller import k
        print(k(1.0))
    """)

    def result():
        out = subprocess.run([sys.executable, "-c", run, str(tmp_path)], capture_output=True, text=True,
                             check=True, env={"PATH": "", "NUMBA_CACHE_DIR": str(tmp_path / "cache")})
        return float(out.stdout.split()[-1])

    assert result() == 10.0
    assert result() == 10.0  # from the cache
    (tmp_path / "metric" / "colour.py").write_text("W = 20.0\n")
    assert result() == 20.0
