"""Safe outputs: every command checks where it will write before any work, and never
deletes or overwrites what it did not create.

Directories (``pic render --out DIR``, ``pic stimuli``, ``pic bench``) are written into a
hidden staging sibling and moved into place at the end, so a failed or interrupted run
leaves nothing half-written.  A finished directory carries a marker file
(:data:`MARKER`); only a marked directory, an empty one, or (with ``--force``) one the
user explicitly gives up is replaced.  Single files (``pic calibrate --out fit.toml``,
``--json FILE``) are written atomically; an existing file is replaced only when pic wrote
it (TOML/CSV: a first line ``# written by pic``; JSON: a top-level ``"written_by"`` that
starts with ``pic``) or with ``--force``.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from .cli import UsageError

MARKER = ".pic-output"
SIGNATURE = "written by pic"


def _umask_mode(mode: int = 0o777) -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mode & ~mask


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("perceptual-components")
    except Exception:  # noqa: BLE001 - not installed (running from a source tree)
        return "unknown"


def is_pic_output(path: Path) -> bool:
    """True when ``path`` is a directory an earlier pic command finished writing."""
    return (Path(path) / MARKER).is_file()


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
    """Raise a UsageError unless ``path`` may become (or be replaced by) a pic output directory."""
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
        entries = [e.name for e in os.scandir(path)]
        if entries and not is_pic_output(path) and not force:
            raise UsageError(f"{where}: exists and was not written by pic ({len(entries)} entries, e.g. "
                             f"{sorted(entries)[0]!r}); choose a new folder, or add --force to replace it")
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(f"{where}: {ancestor} is a file, so the folder cannot be created")


class OutputDir:
    """A directory written by one command: ``staging`` now, ``target`` after :meth:`commit`.

    Creating it checks the target and makes the staging folder (and any missing parents),
    so an unwritable place fails before the work starts.  Use as a context manager: leaving
    the block without :meth:`commit` (an error, Ctrl-C) removes everything it created.
    """

    def __init__(self, target: Path, command: str, *, flag: str = "--out", force: bool = False):
        self.target = Path(target)
        self.command = command
        self.flag = flag
        self.force = force
        self.committed = False
        check_output_dir(self.target, flag=flag, force=force)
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
        except OSError as exc:
            self._remove_parents()
            raise UsageError(f"{_describe(flag, self.target)}: cannot write there "
                             f"({exc.strerror or exc})") from None

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            self.discard()

    def mkdir(self, name: str) -> Path:
        d = self.staging / name
        d.mkdir(mode=_umask_mode(), parents=True, exist_ok=True)
        return d

    def commit(self, extra: dict | None = None) -> Path:
        """Mark the staged folder as pic's and move it into place (replacing an old pic output)."""
        marker = {"written_by": f"pic {self.command}", "version": _version(),
                  "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        marker.update(extra or {})
        (self.staging / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
        check_output_dir(self.target, flag=self.flag, force=self.force)  # unchanged since the start?
        old = None
        if self.target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".old",
                                        dir=self.staging.parent))
            os.replace(self.target, old / "previous")
        os.replace(self.staging, self.target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self.committed = True
        return self.target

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


def check_output_file(path: Path, *, flag: str = "--out", force: bool = False) -> None:
    """Raise a UsageError unless a file may be written at ``path`` (checked before any work)."""
    path = Path(path)
    where = _describe(flag, path)
    if path.is_dir():
        raise UsageError(f"{where}: is a directory; give a file name")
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


def write_output_file(path: Path, text: str, *, flag: str = "--out", force: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically (checked first: :func:`check_output_file`)."""
    check_output_file(path, flag=flag, force=force)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def signature_line(command: str) -> str:
    """First line of a TOML or CSV file pic writes (lets a later run replace it)."""
    return f"# {SIGNATURE} {command} {_version()}"
