"""Safe outputs: every command checks where it will write before any work, and never
deletes or overwrites what it did not create.

Directories (``pic render --out DIR``, ``pic stimuli``, ``pic bench``, ``pic observe``,
``pic view --exr``) are written into a hidden staging sibling and moved into place at the
end, so a failed or interrupted run (an error, Ctrl-C, SIGTERM or SIGHUP) leaves nothing
half-written.  A finished directory carries a marker file (:data:`MARKER`, JSON) that lists
the files pic wrote there.  A new or empty directory receives the staged one whole.  Into a
directory pic wrote, a later run moves its new files, replacing the ones the marker lists
and removing those it no longer writes; every other file (a user's notes, a scene kept
there) stays, and a user's file where pic would write one is refused.  Only ``--force``
replaces a directory pic did not write, as a whole.  An input of the command (the scene
file, a mesh, a texture, an environment map, a parameter file, a cache) inside the output
directory is refused, ``--force`` or not.

Each staging folder holds a :data:`STAGING_MARKER` naming the process that made it; a
later run for the same target removes a staging folder whose process is gone (it was
killed with SIGKILL), and nothing else.

Single files (``pic calibrate --out fit.toml``, ``--json FILE``) are written atomically; an
existing file is replaced only when pic wrote it (TOML/CSV: a first line ``# written by
pic``; JSON: a top-level ``"written_by"`` that starts with ``pic``) or with ``--force``, and
never when it is one of the command's inputs.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path, PurePosixPath

from ..errors import UsageError

MARKER = ".pic-output"
STAGING_MARKER = ".pic-staging"
SIGNATURE = "written by pic"
TERMINATING_SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                            if s is not None)


def _umask_mode(mode: int = 0o777) -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


def installed_version(distribution: str) -> str:
    """The installed version of a Python distribution, or "unknown" when it is not installed
    (pic itself, run from a source tree that is not installed)."""
    try:
        from importlib.metadata import version

        return version(distribution)
    except Exception:  # noqa: BLE001 - not installed, or metadata unreadable
        return "unknown"


def pic_version() -> str:
    """The installed pic version, or "unknown" in a source tree that is not installed."""
    return installed_version("perceptual-components")


def cache_dir(name: str, *, env_subfolder: bool = True) -> Path:
    """The folder of pic's cache ``name`` (``references``, ``observe``): $PIC_CACHE_DIR/name
    ($PIC_CACHE_DIR itself when ``env_subfolder`` is False: where ``pic bench`` and ``pic speed``
    keep their references), else $XDG_CACHE_HOME/pic/name, else ~/.cache/pic/name."""
    if os.environ.get("PIC_CACHE_DIR"):
        root = Path(os.environ["PIC_CACHE_DIR"])
        return root / name if env_subfolder else root
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pic" / name


# ------------------------------------------------------------------ the marker
def read_marker(path: Path) -> dict | None:
    """The marker of a directory an earlier pic command wrote, or None (no marker, or a file
    of that name that is not pic's: a user's folder is never taken for pic's by its name)."""
    marker = Path(path) / MARKER
    if marker.is_symlink() or not marker.is_file():
        return None
    try:
        doc = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not str(doc.get("written_by", "")).startswith("pic"):
        return None
    return doc


def is_pic_output(path: Path) -> bool:
    """True when ``path`` is a directory an earlier pic command wrote."""
    return read_marker(path) is not None


def _safe_relative(name) -> str | None:
    """``name`` as a clean relative path inside a directory, or None (absolute, '..', empty)."""
    if not isinstance(name, str) or not name or "\\" in name or "\0" in name:
        return None
    p = PurePosixPath(name)
    if p.is_absolute() or any(part in ("", ".", "..") for part in p.parts) or str(p) != name:
        return None
    return name


def marker_files(doc: dict) -> set[str] | None:
    """The files a marker says pic wrote (relative paths), or None for a marker without the
    list (written before pic listed its files)."""
    files = doc.get("files")
    if not isinstance(files, list):
        return None
    return {f for f in map(_safe_relative, files) if f is not None and f != MARKER}


# ------------------------------------------------------------------ checks
def _contains_cwd(path: Path) -> bool:
    try:
        cwd = Path.cwd().resolve()
    except OSError:
        return False
    target = path.resolve()
    return cwd == target or target in cwd.parents


def _describe(flag: str, path: Path) -> str:
    return f"{flag} {path}"


def check_output_dir(path: Path, *, flag: str = "--out", force: bool = False) -> None:
    """Raise a UsageError unless ``path`` may become (or be updated as) a pic output directory."""
    path = Path(path)
    where = _describe(flag, path)
    if str(path) in ("", "."):
        raise UsageError(f"{where}: is the current directory; name a new folder for the output")
    if path.is_symlink() and not path.exists():
        raise UsageError(f"{where}: is a broken symbolic link")
    if path.exists():
        if not path.is_dir():
            raise UsageError(f"{where}: exists and is a file, not a directory; choose another path")
        if _contains_cwd(path):
            raise UsageError(f"{where}: is (or contains) the current directory; name a new folder")
        with os.scandir(path) as it:
            entries = [e.name for e in it]
        if entries and not is_pic_output(path) and not force:
            raise UsageError(f"{where}: exists and was not written by pic ({len(entries)} entries, e.g. "
                             f"{sorted(entries)[0]!r}); choose a new folder, or add --force to replace it")
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(f"{where}: {ancestor} is a file, so the folder cannot be created")


def _resolved(path) -> Path | None:
    try:
        return Path(path).resolve()
    except (OSError, RuntimeError, ValueError):
        return None


def check_inputs_outside(target: Path, inputs, *, flag: str = "--out") -> None:
    """UsageError when one of ``inputs`` ((label, path) pairs: the flag that brought it in, the
    file or folder) lies inside the output directory ``target``, or is it."""
    target = Path(target)
    if not target.exists():
        return
    root = _resolved(target)
    if root is None:
        return
    for label, path in inputs:
        p = _resolved(path)
        if p is not None and (p == root or root in p.parents):
            read = f"read for {label}" if label else "an input"
            raise UsageError(f"{_describe(flag, target)}: {path} ({read}) lies inside this output folder; "
                             "write the output to another folder, or move the input out of it")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        ra, rb = _resolved(a), _resolved(b)
        return ra is not None and ra == rb


# ------------------------------------------------------------------ inputs a command reads
_reads: dict[int, set[str]] = {}  # thread id -> files opened for reading while recording
_hook_lock = threading.Lock()
_hook_installed = False
_CODE_SUFFIXES = (".py", ".pyc", ".so", ".pth")


def _audit(event: str, args) -> None:
    if event != "open" or not _reads:
        return
    log = _reads.get(threading.get_ident())
    if log is None:
        return
    try:
        path, mode, flags = args
        if isinstance(path, int):
            return
        if mode is None:
            if (flags or 0) & os.O_ACCMODE != os.O_RDONLY:
                return
        elif any(c in str(mode) for c in "wax+"):
            return
        name = os.fsdecode(os.fspath(path))
        if not name.endswith(_CODE_SUFFIXES):  # modules imported or inspected on the way
            log.add(name)
    except Exception:  # noqa: BLE001 - an audit hook must never raise into the code it watches
        return


@contextlib.contextmanager
def recording_reads():
    """Collect the files this thread opens for reading inside the block (the set yielded).

    Loaders open meshes, MTL files, textures and glTF buffers wherever the scene file points,
    so the files a scene really needs are known only by watching it load: Python's ``open``
    audit event reports each one.  A file read by C code (OpenEXR) is not seen; callers add
    those they know (the environment map)."""
    global _hook_installed
    with _hook_lock:
        if not _hook_installed:
            sys.addaudithook(_audit)
            _hook_installed = True
    ident = threading.get_ident()
    log: set[str] = set()
    outer = _reads.get(ident)
    _reads[ident] = log
    try:
        yield log
    finally:
        if outer is None:
            _reads.pop(ident, None)
        else:
            outer.update(log)
            _reads[ident] = outer


def scene_inputs(scene, label: str, opened=(), env_map=None) -> list[tuple[str, Path]]:
    """(flag, path) of every file a loaded scene came from: the scene file and the files its
    loading opened (``opened``, from :func:`recording_reads`) under ``label``, and its
    environment map (``env_map``: the ``--env-map`` file, else the scene file's map)."""
    found = [(label, Path(p)) for p in opened]
    if getattr(scene, "path", None):
        found.append((label, Path(scene.path)))
    if env_map is not None:
        found.insert(0, ("--env-map", Path(env_map)))
    else:
        source = getattr(getattr(scene, "env", None), "source", None)
        if source and getattr(scene, "path", None) and not Path(source).is_absolute():
            found.append((label, Path(scene.path).parent / source))
        elif source:
            found.append((label, Path(source)))
    seen, out = set(), []
    for flag, p in found:
        key = _resolved(p)
        if key is not None and key not in seen and p.exists():
            seen.add(key)
            out.append((flag, p))
    return out


# ------------------------------------------------------------------ signals
class _TerminationGuard:
    """While active (in the main thread): SIGTERM and SIGHUP raise SystemExit(128 + signal),
    so the ``with`` blocks above unwind and remove their staging; inside :meth:`deferred` a
    signal waits until the block (moving a finished output into place) has ended."""

    def __init__(self):
        self._previous: dict[int, object] = {}
        self._defer = 0
        self._pending: int | None = None
        self.active = False

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        try:
            for s in TERMINATING_SIGNALS:
                if signal.getsignal(s) is signal.SIG_IGN:  # nohup: the signal stays ignored
                    continue
                self._previous[s] = signal.signal(s, self._handle)
            self.active = True
        except (ValueError, OSError):  # not the main interpreter, or the signal cannot be caught
            self._restore()
        return self

    def __exit__(self, *exc):
        self._restore()

    def _restore(self):
        for s, handler in self._previous.items():
            try:
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)
            except (ValueError, OSError):
                pass
        self._previous = {}
        self.active = False

    def _handle(self, signum, frame):
        if self._defer:
            self._pending = signum
            return
        raise SystemExit(128 + signum)

    @contextlib.contextmanager
    def deferred(self):
        self._defer += 1
        try:
            yield
        finally:
            self._defer -= 1
            if not self._defer and self._pending is not None:
                signum, self._pending = self._pending, None
                raise SystemExit(128 + signum)


# ------------------------------------------------------------------ staging folders
def _staging_info(target: Path) -> dict:
    return {"written_by": "pic", "target": str(_absolute(target)), "pid": os.getpid(),
            "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def _absolute(path: Path) -> Path:
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    return (_resolved(parent) or parent.absolute()) / path.name


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, OverflowError):
        return True  # exists (another user's), or cannot tell: keep its folder
    return True


def remove_stale_staging(target: Path) -> list[Path]:
    """Remove the staging (``.partial``) and swap (``.old``) folders an earlier pic run for
    ``target`` left behind when it was killed: only folders that carry pic's staging marker
    for this target, from this host, whose process has ended.  Returns what was removed."""
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    removed = []
    try:
        with os.scandir(parent) as it:
            entries = list(it)
    except OSError:
        return removed
    want = str(_absolute(target))
    host = socket.gethostname()
    for e in entries:
        if not (e.name.startswith(f".{target.name}.") and e.name.endswith((".partial", ".old"))):
            continue
        if not e.is_dir(follow_symlinks=False):
            continue
        try:
            info = json.loads((Path(e.path) / STAGING_MARKER).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # not pic's (or unreadable): never touched
        if not isinstance(info, dict) or info.get("target") != want or info.get("host") != host:
            continue
        pid = info.get("pid")
        if not isinstance(pid, int) or pid <= 0 or _process_alive(pid):
            continue
        shutil.rmtree(e.path, ignore_errors=True)
        removed.append(Path(e.path))
    return removed


def _is_empty_dir(path: Path) -> bool:
    with os.scandir(path) as it:
        return next(it, None) is None


def _files_under(root: Path) -> list[str]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        for name in filenames:
            out.append((rel / name).as_posix() if str(rel) != "." else name)
    return sorted(out)


class OutputDir:
    """A directory written by one command: ``staging`` now, ``target`` after :meth:`commit`.

    Creating it checks the target and the command's ``inputs`` ((label, path) pairs, more with
    :meth:`add_inputs`), removes what a killed earlier run for this target left behind, and
    makes the staging folder (and any missing parents), so an unwritable place fails before
    the work starts.  Use as a context manager: leaving the block without :meth:`commit` (an
    error, Ctrl-C, SIGTERM) removes everything it created.
    """

    def __init__(self, target: Path, command: str, *, flag: str = "--out", force: bool = False,
                 inputs=()):
        self.target = Path(target)
        self.command = command
        self.flag = flag
        self.force = force
        self.committed = False
        self.inputs: list[tuple[str, Path]] = []
        self._guard = _TerminationGuard()
        check_output_dir(self.target, flag=flag, force=force)
        self.add_inputs(inputs)
        remove_stale_staging(self.target)
        self._created_parents: list[Path] = []
        parent = self.target.parent if str(self.target.parent) else Path(".")
        missing = []
        p = parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        try:
            for d in reversed(missing):
                d.mkdir(mode=_umask_mode())
                self._created_parents.append(d)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".partial",
                                                 dir=parent))
            os.chmod(self.staging, _umask_mode())
            (self.staging / STAGING_MARKER).write_text(json.dumps(_staging_info(self.target)) + "\n",
                                                       encoding="utf-8")
        except OSError as exc:
            if getattr(self, "staging", None) is not None:
                shutil.rmtree(self.staging, ignore_errors=True)
            self._remove_parents()
            raise UsageError(f"{_describe(flag, self.target)}: cannot write there "
                             f"({exc.strerror or exc})") from None

    def __enter__(self) -> "OutputDir":
        self._guard.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if not self.committed:
                self.discard()
        finally:
            self._guard.__exit__(exc_type, exc, tb)

    def add_inputs(self, inputs) -> None:
        """Check (now, and again at commit) that none of these inputs lies inside the target."""
        inputs = [(label, Path(path)) for label, path in inputs]
        check_inputs_outside(self.target, inputs, flag=self.flag)
        self.inputs.extend(inputs)

    def mkdir(self, name: str) -> Path:
        d = self.staging / name
        d.mkdir(mode=_umask_mode(), parents=True, exist_ok=True)
        return d

    def commit(self, extra: dict | None = None) -> Path:
        """Mark the staged folder as pic's and move it into place (module docstring)."""
        (self.staging / STAGING_MARKER).unlink(missing_ok=True)
        files = [f for f in _files_under(self.staging) if f != MARKER]
        marker = {"written_by": f"pic {self.command}", "version": pic_version(),
                  "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        marker.update(extra or {})
        marker["files"] = files
        (self.staging / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
        check_output_dir(self.target, flag=self.flag, force=self.force)  # unchanged since the start?
        check_inputs_outside(self.target, self.inputs, flag=self.flag)
        with self._guard.deferred():
            if not self.target.exists() or _is_empty_dir(self.target):
                os.replace(self.staging, self.target)
            elif is_pic_output(self.target):
                self._update(files, marker)
            else:  # --force: the user gave this folder up
                self._swap()
            self.committed = True
        return self.target

    def _conflicts(self, files: list[str], ours: set[str]) -> list[str]:
        """Paths pic would write where something not pic's is (a user's file, a folder, a link)."""
        bad = []
        for name in files:
            dest = self.target / name
            parts = PurePosixPath(name).parts
            for i in range(1, len(parts)):
                d = self.target.joinpath(*parts[:i])
                if d.is_symlink() or (d.exists() and not d.is_dir()):
                    bad.append("/".join(parts[:i]))
                    break
            else:
                if dest.is_dir() and not dest.is_symlink():
                    bad.append(name)
                elif (dest.exists() or dest.is_symlink()) and name not in ours and not self.force:
                    bad.append(name)
        return bad

    def _update(self, files: list[str], marker: dict) -> None:
        """Into a folder pic wrote: replace pic's files, remove the ones no longer written,
        keep everything else.  The target's marker lists every file of pic's there at every
        step, so an interrupted update is finished by the next run."""
        old = marker_files(read_marker(self.target) or {})
        if old is None:  # an older pic's marker: the names written again were its files
            old = {f for f in files if (self.target / f).is_file()}
        bad = self._conflicts(files, old)
        if bad:
            raise UsageError(f"{_describe(self.flag, self.target)}: {self.target / bad[0]} exists and was not "
                             f"written by pic ({len(bad)} such path{'s' if len(bad) > 1 else ''}); move it away, "
                             "or add --force to replace it")
        union = dict(marker, files=sorted(old | set(files)), finished=None)
        interim = self.staging / f"{MARKER}.interim"
        interim.write_text(json.dumps(union, indent=2) + "\n", encoding="utf-8")
        os.replace(interim, self.target / MARKER)
        stale = sorted(old - set(files))
        for name in stale:
            dest = self.target / name
            if dest.is_symlink() or dest.is_file():
                dest.unlink(missing_ok=True)
        for name in files:
            dest = self.target / name
            dest.parent.mkdir(mode=_umask_mode(), parents=True, exist_ok=True)
            os.replace(self.staging / name, dest)
        dirs = {self.target.joinpath(*PurePosixPath(n).parts[:i])
                for n in stale for i in range(1, len(PurePosixPath(n).parts))}
        for d in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
            try:
                d.rmdir()  # only when empty: a user's file in it keeps it
            except OSError:
                pass
        os.replace(self.staging / MARKER, self.target / MARKER)
        shutil.rmtree(self.staging, ignore_errors=True)

    def _swap(self) -> None:
        old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".old", dir=self.staging.parent))
        (old / STAGING_MARKER).write_text(json.dumps(_staging_info(self.target)) + "\n", encoding="utf-8")
        os.replace(self.target, old / "previous")
        os.replace(self.staging, self.target)
        shutil.rmtree(old, ignore_errors=True)

    def discard(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)
        self._remove_parents()

    def _remove_parents(self) -> None:
        for d in reversed(self._created_parents):
            try:
                d.rmdir()
            except OSError:
                break
        self._created_parents = []


# ------------------------------------------------------------------ single files
def written_by_pic(path: Path) -> bool:
    """True when the file at ``path`` carries pic's signature (see the module docstring)."""
    path = Path(path)
    try:
        with path.open("r", encoding="utf-8", errors="replace") as f:
            head = f.read(4096)
    except OSError:
        return False
    if head.lstrip().startswith("{"):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return isinstance(doc, dict) and str(doc.get("written_by", "")).startswith("pic")
    first = head.splitlines()[0] if head else ""
    return first.startswith("#") and SIGNATURE in first


def check_output_file(path: Path, *, flag: str = "--out", force: bool = False, inputs=()) -> None:
    """Raise a UsageError unless a file may be written at ``path`` (checked before any work).
    ``inputs``: (flag, path) of the files the command reads; the output is never one of them."""
    path = Path(path)
    where = _describe(flag, path)
    if path.is_dir():
        raise UsageError(f"{where}: is a directory; give a file name")
    for label, source in inputs:
        if source is not None and path.exists() and Path(source).is_file() and _same_file(path, Path(source)):
            raise UsageError(f"{where}: is the input file of {label}; write the output to another file")
    if path.exists() and not force and not written_by_pic(path):
        raise UsageError(f"{where}: exists and was not written by pic; choose another name, or add "
                         "--force to replace it")
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(f"{where}: {ancestor} is a file, so the file cannot be created")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=ancestor)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{where}: cannot write there ({exc.strerror or exc})") from None


def atomic_write(path: Path, write) -> Path:
    """Call ``write(tmp_path)`` on a temporary sibling of ``path``, then rename it into place
    (mode from the umask): the file is either the old one or complete, never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True, mode=_umask_mode())
    with _TerminationGuard():
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
        os.close(fd)
        try:
            write(tmp)
            os.chmod(tmp, _umask_mode(0o666))
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
    return path


def write_output_file(path: Path, text: str, *, flag: str = "--out", force: bool = False, inputs=()) -> Path:
    """Write ``text`` to ``path`` atomically (checked first: :func:`check_output_file`)."""
    check_output_file(path, flag=flag, force=force, inputs=inputs)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def json_default(o):
    """``json.dumps``' ``default`` for what pic's JSON files hold besides plain Python values:
    numpy scalars and arrays, paths and sets."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (set, frozenset)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def signature_line(command: str) -> str:
    """First line of a TOML or CSV file pic writes (lets a later run replace it)."""
    return f"# {SIGNATURE} {command} {pic_version()}"
