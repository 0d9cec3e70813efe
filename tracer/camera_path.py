"""Camera paths: timed camera poses, read from and written to CSV, interpolated in time.

A camera path is what the viewer records (``pic view --record``) and replays, and what
``pic bench --camera-path`` renders headless, frame by frame.  It only deals with views, so it
lives beside :class:`tracer.scene.View` and imports nothing but numpy and the tracer's error
type and View (no numba, no GL, no app/).

**The file.** CSV, UTF-8.  The header names the columns
``t,eye_x,eye_y,eye_z,look_x,look_y,look_z,up_x,up_y,up_z,fov``: the time in seconds, the
eye and the look-at point in scene units, the up vector and the vertical field of view in
degrees.  They may stand in any order and other columns may stand among them (the viewer's
recording adds its frame times, camera mode, ...): those are read past and ignored.  Lines
whose first character is ``#`` are comments (pic's signature line), and blank lines are
skipped.  Every row has one value per column of the header; times increase strictly from
t >= 0.  Rows are numbered as lines of the file (the header of a file without comments is
row 1), the way an editor or a spreadsheet numbers them, and every error names the file,
the row and the field in one line (:class:`tracer.errors.SceneError`).

**Between rows** (``s`` the fraction of the way from one row to the next):

* the eye and the field of view move linearly;
* the view direction turns along the great circle from one row's direction to the next at a
  constant angular speed (spherical interpolation), and the look-at point sits on it at the
  linearly interpolated distance.  Linear look-at would turn the camera fastest where the
  look-at point passes closest to the eye (twice as fast as on average for a turn of 90
  degrees in place, without bound near 180) and through the eye itself for a turn of 180
  degrees; on a path recorded frame by frame the two differ only to second order in the
  step.  A turn of 179 degrees or more between two rows is refused (which way round would
  be a guess): add a row between them;
* the up vector (each row's made unit) moves linearly and is then made orthonormal to the
  view direction, so the camera does not roll when the rows' up vectors agree (the viewer's
  cameras never roll).  Rows whose up vector lies within 0.01 degree of their view direction
  are refused, and so are two rows between which the view direction would pass that close
  to the up vector.

Before the first row's time the first pose is held, after the last row's the last one.  The
path runs from t = 0 to :attr:`CameraPath.duration`, the last row's time.

**Still and moving.** Two consecutive rows describe the same camera when their eyes, unit
view directions, orthonormal up vectors and fields of view (degrees) differ by at most
``eps`` each (default 1e-9: the rounding of a file written by pic); the camera is then still
from the first row's time to the second's, and the pose is exactly the first row's.  Only the
view direction counts, not the distance to the look-at point, which the picture does not
show.
"""
from __future__ import annotations

import csv
import io
import math
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import SceneError
from .scene import MAX_COORDINATE, View

COLUMNS = ("t", "eye_x", "eye_y", "eye_z", "look_x", "look_y", "look_z", "up_x", "up_y", "up_z", "fov")
HEADER = ",".join(COLUMNS)
LOOK, UP = "look_x,look_y,look_z", "up_x,up_y,up_z"  # the fields an error about a vector names
STILL_EPS = 1e-9
MAX_TURN_DEG = 179.0  # the largest turn of the view direction (or of up) between two rows
MIN_UP_ANGLE_DEG = 0.01  # the least angle between the up vector and the view direction
MAX_FRAMES = 10_000_000  # frames(fps): more is a mistyped fps, not a path to render
_SAMPLES_PER_CHUNK = 1 << 20  # the segment check's samples held at once


class Pose(NamedTuple):
    """A camera at one instant; ``up`` is unit and orthogonal to the view direction."""

    eye: np.ndarray  # (3,) float64
    look_at: np.ndarray  # (3,) float64
    up: np.ndarray  # (3,) float64
    fov_deg: float  # vertical, degrees

    def view(self, width: int, height: int, name: str = "path") -> View:
        return View(name, self.eye.copy(), self.look_at.copy(), self.up.copy(), float(self.fov_deg),
                    int(width), int(height))


@dataclass(frozen=True, eq=False)
class CameraPath:
    """Rows of timed poses (n >= 1), checked when made: see the module docstring.

    ``source`` (the file) and ``rows`` (each pose's row in it) only name what an error is
    about; a path made in memory numbers its poses from 1 instead.  The arrays are read-only
    float64 copies.
    """

    times: np.ndarray  # (n,) seconds, strictly increasing, >= 0
    eye: np.ndarray  # (n, 3)
    look_at: np.ndarray  # (n, 3)
    up: np.ndarray  # (n, 3) as given (any length but zero)
    fov_deg: np.ndarray  # (n,) vertical degrees, in (0, 180)
    source: str = "camera path"
    rows: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        n = len(np.atleast_1d(np.asarray(self.times)))
        if n == 0:
            raise SceneError(f"{self.source}: no poses: a camera path needs at least one row after the header")
        shapes = {"times": (n,), "eye": (n, 3), "look_at": (n, 3), "up": (n, 3), "fov_deg": (n,)}
        for name, shape in shapes.items():
            value = np.array(getattr(self, name), dtype=np.float64, copy=True)
            if value.shape != shape:
                raise SceneError(f"{self.source}: {name} has shape {value.shape}, expected {shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.rows is not None:
            object.__setattr__(self, "rows", tuple(int(r) for r in self.rows))
            if len(self.rows) != n:
                raise SceneError(f"{self.source}: {len(self.rows)} row numbers for {n} poses")
        _check_rows(self)
        forward, distance, up = _row_geometry(self.eye, self.look_at, self.up)
        object.__setattr__(self, "_forward", forward)
        object.__setattr__(self, "_distance", distance)
        object.__setattr__(self, "_unit_up", up)
        _check_segments(self)

    # ------------------------------------------------------------------ reading and writing
    @classmethod
    def read(cls, path: str | os.PathLike) -> "CameraPath":
        """The path in the CSV file ``path``; any problem is one :class:`SceneError` line."""
        return cls.from_csv(_read_text(Path(path)), source=str(path))

    @classmethod
    def from_csv(cls, text: str, *, source: str = "camera path") -> "CameraPath":
        """The path in CSV ``text`` (the contents of the file ``source``, named in errors)."""
        return _parse(text, source)

    def to_csv(self, *, extra: Mapping[str, Sequence] | None = None, comments: Sequence[str] = ()) -> str:
        """The file's text: ``comments`` (one ``#`` line each), the header, one row per pose.

        Numbers are written in Python's shortest form that reads back to the same float, so a
        path read back is the same path.  ``extra`` adds columns after the pose's (name ->
        one value per pose, written with ``str``), as the viewer's recording does.
        """
        extra = dict(extra or {})
        for name, values in extra.items():
            if name in COLUMNS or not name or any(c in name for c in ',"\r\n'):
                raise ValueError(f"extra column name {name!r}: empty, a pose column or not a plain name")
            if len(values) != len(self):
                raise ValueError(f"extra column {name}: {len(values)} values for {len(self)} poses")
            if any("\n" in str(v) or "\r" in str(v) for v in values):
                raise ValueError(f"extra column {name}: a value spans lines")
        lines = []
        for comment in comments:
            if "\n" in comment or "\r" in comment:
                raise ValueError("a comment is one line")
            lines.append(f"# {comment}".rstrip())
        cells = [self.times[:, None], self.eye, self.look_at, self.up, self.fov_deg[:, None]]
        numbers = np.concatenate(cells, axis=1)
        out = io.StringIO()
        for line in lines:
            out.write(line + "\n")
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(COLUMNS + tuple(extra))
        for i, row in enumerate(numbers):
            writer.writerow([repr(float(x)) for x in row] + [str(extra[name][i]) for name in extra])
        return out.getvalue()

    def write(self, path: str | os.PathLike, *, extra: Mapping[str, Sequence] | None = None,
              comments: Sequence[str] = ()) -> Path:
        """Write :meth:`to_csv` to ``path`` atomically (a temporary sibling renamed into place:
        the file is the old one or complete).  Whether ``path`` may be replaced is the
        caller's decision (``app.files.outputs`` checks pic's own outputs)."""
        path = Path(path)
        text = self.to_csv(extra=extra, comments=comments)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.partial")
        try:
            # os.open applies the umask to 0o666, as for any new file (mkstemp would give 0o600).
            with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "w", encoding="utf-8",
                           newline="") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException as exc:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            if isinstance(exc, OSError):
                raise SceneError(f"{path}: cannot write: {exc.strerror or exc}") from None
            raise
        return path

    # ------------------------------------------------------------------ time
    def __len__(self) -> int:
        return int(self.times.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from t = 0 to the last row (the last pose is held after it)."""
        return float(self.times[-1])

    def frames(self, fps: float) -> np.ndarray:
        """The frame times 0, 1/fps, 2/fps, ... up to the duration (included when it falls on a
        frame): ``floor(duration * fps) + 1`` frames, each time k / fps computed from k."""
        try:
            rate = float(fps)
        except (TypeError, ValueError):
            raise SceneError(f"{self.source}: fps {fps!r}: not a number") from None
        if not math.isfinite(rate) or rate <= 0:
            raise SceneError(f"{self.source}: fps {fps!r}: must be a positive number of frames per second")
        count = math.floor(self.duration * rate * (1 + 1e-12)) + 1
        if count > MAX_FRAMES:
            raise SceneError(f"{self.source}: fps {fps!r}: {count} frames over {self.duration:g} s, "
                             f"more than {MAX_FRAMES}")
        return np.arange(count, dtype=np.float64) / rate

    # ------------------------------------------------------------------ poses
    def pose(self, t: float) -> Pose:
        """The camera at time ``t`` (seconds): a row's own eye, look-at and fov at its time,
        interpolated between rows as the module docstring says, held outside them."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"camera path time {t}: not finite")
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i < 0:
            return self._row_pose(0)
        if i >= len(self) - 1 or self._segment_still(i, 0.0):
            return self._row_pose(i)
        s = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        if s <= 0.0:
            return self._row_pose(i)
        eye = _lerp(self.eye[i], self.eye[i + 1], s)
        forward = _slerp(self._forward[i], self._forward[i + 1], s)
        distance = _lerp(self._distance[i], self._distance[i + 1], s)
        up = _orthonormal_up(_lerp(self._unit_up[i], self._unit_up[i + 1], s), forward)
        fov = float(_lerp(self.fov_deg[i], self.fov_deg[i + 1], s))
        return Pose(eye, eye + distance * forward, up, fov)

    def view(self, t: float, width: int, height: int, name: str = "path") -> View:
        """:meth:`pose` at ``t`` as a View of ``width`` x ``height`` pixels."""
        return self.pose(t).view(width, height, name)

    def _row_pose(self, i: int) -> Pose:
        return Pose(self.eye[i].copy(), self.look_at[i].copy(),
                    _orthonormal_up(self._unit_up[i], self._forward[i]), float(self.fov_deg[i]))

    # ------------------------------------------------------------------ still and moving
    def _segment_still(self, i: int, eps: float) -> bool:
        return bool(self._still_segments(eps)[i])

    def _still_segments(self, eps: float) -> np.ndarray:
        """(n - 1,) bool: whether the camera is still from row i to row i + 1."""
        eps = float(eps)
        if not (math.isfinite(eps) and eps >= 0):
            raise ValueError(f"eps {eps}: must be finite and >= 0")
        if eps == 0.0 and getattr(self, "_exact_still", None) is not None:
            return self._exact_still
        up = _orthonormal_ups(self._unit_up, self._forward)
        change = np.zeros(max(len(self) - 1, 0))
        for values in (self.eye, self._forward, up, self.fov_deg[:, None]):
            change = np.maximum(change, np.abs(np.diff(values, axis=0)).max(axis=1))
        still = change <= eps
        if eps == 0.0:
            object.__setattr__(self, "_exact_still", still)
        return still

    def moving(self, t: float, eps: float = STILL_EPS) -> bool:
        """Whether the camera moves at time ``t``: ``t`` lies in [t_i, t_i+1) of two rows that
        differ by more than ``eps`` (see the module docstring).  Held poses are still."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"camera path time {t}: not finite")
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        if i < 0 or i >= len(self) - 1:
            return False
        return not bool(self._still_segments(eps)[i])

    def moves_between(self, t0: float, t1: float, eps: float = STILL_EPS) -> bool:
        """Whether the pose changes anywhere between ``t0`` and ``t1`` (``t0 < t1``): a frame at
        ``t1`` shows a camera that moved since the frame at ``t0``."""
        t0, t1 = float(t0), float(t1)
        if not t0 < t1:
            raise ValueError(f"moves_between({t0}, {t1}): needs t0 < t1")
        moving = ~self._still_segments(eps)
        starts, ends = self.times[:-1], self.times[1:]
        return bool(np.any(moving & (starts < t1) & (ends > t0)))

    def stops(self, eps: float = STILL_EPS) -> list[tuple[float, float]]:
        """The intervals [start, end) of [0, duration] where the camera is still (each of
        positive length; the first pose held from 0 to the first row counts, and the last
        interval ends at the duration when the path ends still)."""
        still = self._still_segments(eps)
        stops: list[tuple[float, float]] = []
        start = 0.0 if self.times[0] > 0 else None
        for i, is_still in enumerate(still):
            if is_still and start is None:
                start = float(self.times[i])
            elif not is_still and start is not None:
                stops.append((start, float(self.times[i])))
                start = None
        if start is not None and self.duration > start:
            stops.append((start, self.duration))
        return stops


# ---------------------------------------------------------------------- parsing
def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        row = data[:exc.start].count(b"\n") + 1
        raise SceneError(f"{path}: row {row}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                         f"{exc.start})") from None
    return text[1:] if text.startswith("\ufeff") else text


def _parse(text: str, source: str) -> CameraPath:
    if not text.strip():
        raise SceneError(f"{source}: empty file: a camera path starts with the header {HEADER}")
    if "\x00" in text:
        row = text[:text.index("\x00")].count("\n") + 1
        raise SceneError(f"{source}: row {row}: a NUL character: not a CSV text file")
    header: list[str] | None = None
    header_row = 0
    columns: dict[str, int] = {}
    numbers: list[list[float]] = []
    rows: list[int] = []
    for row, line in enumerate(text.split("\n"), start=1):  # rows as an editor numbers its lines
        line = line.removesuffix("\r")
        if not line.strip() or line.startswith("#"):
            continue
        try:
            cells = next(csv.reader([line]))
        except csv.Error as exc:
            raise SceneError(f"{source}: row {row}: not CSV ({exc})") from None
        if header is None:
            header, header_row = [c.strip() for c in cells], row
            columns = _header_columns(header, source, row)
            continue
        numbers.append(_row_values(cells, header, columns, source, row))
        rows.append(row)
    if not numbers:
        raise SceneError(f"{source}: row {header_row}: no rows after the header: "
                         "a camera path needs at least one pose")
    table = np.array(numbers, dtype=np.float64)
    return CameraPath(table[:, 0], table[:, 1:4], table[:, 4:7], table[:, 7:10], table[:, 10],
                      source=source, rows=tuple(rows))


def _header_columns(header: list[str], source: str, row: int) -> dict[str, int]:
    """Column name -> its index, for the pose's columns."""
    for name in COLUMNS:
        if header.count(name) > 1:
            raise SceneError(f"{source}: row {row}: {name}: the header names this column twice")
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        hint = ""
        if _is_number(header[0]):
            hint = " (the first line that is not a comment must be the header)"
        raise SceneError(f"{source}: row {row}: {missing[0]}: missing column{hint}; the header must name "
                         f"{HEADER}")
    return {name: header.index(name) for name in COLUMNS}


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _row_values(cells: list[str], header: list[str], columns: dict[str, int], source: str, row: int) -> list[float]:
    if len(cells) < len(header):
        name = header[len(cells)] or f"column {len(cells) + 1}"
        raise SceneError(f"{source}: row {row}: {name}: missing value ({len(cells)} values, "
                         f"the header names {len(header)} columns)")
    if len(cells) > len(header):
        raise SceneError(f"{source}: row {row}: {len(cells)} values, the header names {len(header)} columns")
    values = []
    for name in COLUMNS:
        cell = cells[columns[name]].strip()
        if not cell:
            raise SceneError(f"{source}: row {row}: {name}: missing value")
        try:
            value = float(cell)
        except ValueError:
            raise SceneError(f"{source}: row {row}: {name}: not a number: {cell!r}") from None
        if not math.isfinite(value):
            raise SceneError(f"{source}: row {row}: {name}: non-finite value {cell}")
        values.append(value)
    return values


# ---------------------------------------------------------------------- checks
def _where(path: CameraPath, i: int) -> str:
    return f"{path.source}: row {path.rows[i]}" if path.rows is not None else f"{path.source}: pose {i + 1}"


def _first(mask: np.ndarray) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def _vec(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(x):g}" for x in v) + ")"


def _check_rows(path: CameraPath) -> None:
    """Each row on its own, in the order of the fields; the first bad row is reported."""
    table = np.concatenate([path.times[:, None], path.eye, path.look_at, path.up, path.fov_deg[:, None]], axis=1)
    bad = ~np.isfinite(table)
    if bad.any():
        i, k = map(int, np.argwhere(bad)[0])
        raise SceneError(f"{_where(path, i)}: {COLUMNS[k]}: non-finite value {table[i, k]}")
    if path.times[0] < 0:
        raise SceneError(f"{_where(path, 0)}: t: negative time {path.times[0]:g} (a path's clock starts at 0)")
    i = _first(np.diff(path.times) <= 0)
    if i is not None:
        raise SceneError(f"{_where(path, i + 1)}: t: {path.times[i + 1]:g} is not after the previous row's "
                         f"{path.times[i]:g} (times must increase strictly)")
    far = np.abs(table[:, 1:7]) > MAX_COORDINATE
    if far.any():
        i, k = map(int, np.argwhere(far)[0])
        raise SceneError(f"{_where(path, i)}: {COLUMNS[1 + k]}: {table[i, 1 + k]:g} lies beyond "
                         f"+-{MAX_COORDINATE:g} scene units, the range pic renders")
    i = _first(~((path.fov_deg > 0) & (path.fov_deg < 180)))
    if i is not None:
        raise SceneError(f"{_where(path, i)}: fov: {path.fov_deg[i]:g} outside (0, 180) degrees")
    offset = path.look_at - path.eye
    scale = np.maximum(np.abs(path.eye).max(axis=1), np.abs(path.look_at).max(axis=1))
    i = _first(np.linalg.norm(offset, axis=1) <= 1e-12 * scale)
    if i is not None:
        raise SceneError(f"{_where(path, i)}: {LOOK}: look-at {_vec(path.look_at[i])} equals the eye")
    i = _first(np.linalg.norm(path.up, axis=1) == 0)
    if i is not None:
        raise SceneError(f"{_where(path, i)}: {UP}: zero up vector")
    forward = offset / np.linalg.norm(offset, axis=1, keepdims=True)
    up = path.up / np.linalg.norm(path.up, axis=1, keepdims=True)
    i = _first(_line_angle(forward, up) < math.radians(MIN_UP_ANGLE_DEG))
    if i is not None:
        raise SceneError(f"{_where(path, i)}: {UP}: up {_vec(path.up[i])} is parallel to the view direction "
                         f"{_vec(forward[i])}")


def _row_geometry(eye, look_at, up):
    """Per row: the unit view direction, the distance to the look-at point, the unit up."""
    offset = look_at - eye
    distance = np.linalg.norm(offset, axis=1)
    forward = offset / distance[:, None]
    unit_up = up / np.linalg.norm(up, axis=1, keepdims=True)
    for a in (forward, distance, unit_up):
        a.setflags(write=False)
    return forward, distance, unit_up


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between rows of unit vectors (accurate near 0 and pi, unlike arccos)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i->...", a, b))


def _line_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in [0, pi/2] between the lines along rows of unit vectors."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.abs(np.einsum("...i,...i->...", a, b)))


def _check_segments(path: CameraPath) -> None:
    """Between two rows: no turn of 179 degrees or more (of the view or of up), and no instant
    at which the view direction comes within MIN_UP_ANGLE_DEG of the up vector.

    The last is checked on samples: the angle between the lines of the view direction and of
    the normalised linear up changes at most L = turn + 2 tan(up's turn / 2) per unit of the
    segment's fraction s (the direction turns at a constant rate, the normalised lerp of two
    unit vectors an angle phi apart at most 2 tan(phi / 2)), so with samples 1/N apart and
    N >= 2 L / limit, a segment whose samples all keep the limit keeps 3/4 of it throughout,
    and :meth:`CameraPath.pose` never builds a degenerate camera.  Only segments whose ends
    leave room for a dip below the limit are sampled.
    """
    if len(path) < 2:
        return
    f, u = path._forward, path._unit_up
    turn = _angle(f[:-1], f[1:])
    limit = math.radians(MAX_TURN_DEG)
    i = _first(turn >= limit)
    if i is not None:
        raise SceneError(f"{_where(path, i + 1)}: {LOOK}: the view turns by {math.degrees(turn[i]):.1f} degrees "
                         f"from the previous row, which way round is ambiguous from {MAX_TURN_DEG:g} on: "
                         "add a row between them")
    up_turn = _angle(u[:-1], u[1:])
    i = _first(up_turn >= limit)
    if i is not None:
        raise SceneError(f"{_where(path, i + 1)}: {UP}: up turns by {math.degrees(up_turn[i]):.1f} degrees "
                         f"from the previous row (at most {MAX_TURN_DEG:g}): add a row between them")
    min_angle = math.radians(MIN_UP_ANGLE_DEG)
    rate = turn + 2.0 * np.tan(up_turn / 2.0)
    # From its two ends the angle can fall at most to (start + end - L) / 2: most segments
    # (every one whose view stays far from up) need no samples.
    ends = _line_angle(f, u)
    near = (ends[:-1] + ends[1:] - rate) / 2.0 < min_angle
    samples = np.where(near, np.ceil(2.0 * rate / min_angle), 0).astype(np.int64)
    segments = np.flatnonzero(samples > 1)
    start = 0
    while start < len(segments):
        stop = start + 1
        total = samples[segments[start]]
        while stop < len(segments) and total + samples[segments[stop]] <= _SAMPLES_PER_CHUNK:
            total += samples[segments[stop]]
            stop += 1
        _check_up_inside(path, segments[start:stop], samples, min_angle)
        start = stop


def _check_up_inside(path: CameraPath, segments: np.ndarray, samples: np.ndarray, min_angle: float) -> None:
    counts = samples[segments] - 1  # interior samples s = k / N, 0 < k < N
    seg = np.repeat(segments, counts)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(counts) - counts, counts) + 1
    s = k / samples[seg]
    f = _slerp_rows(path._forward[seg], path._forward[seg + 1], s)
    u = path._unit_up[seg] + s[:, None] * (path._unit_up[seg + 1] - path._unit_up[seg])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    j = _first(_line_angle(f, u) < min_angle)
    if j is not None:
        i = int(seg[j])
        t = path.times[i] + s[j] * (path.times[i + 1] - path.times[i])
        raise SceneError(f"{_where(path, i + 1)}: {UP}: at t = {t:.4g} s, between this row and the previous "
                         f"one, the view direction passes within {MIN_UP_ANGLE_DEG:g} degrees of up: add a row "
                         "between them or change up")


# ---------------------------------------------------------------------- interpolation
def _lerp(a, b, s: float):
    """a + s (b - a): exactly a at s = 0 and wherever b equals a."""
    return a + s * (b - a)


def _slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    return _slerp_rows(a[None], b[None], np.array([s]))[0]


def _slerp_rows(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unit vectors a fraction ``s`` of the way along the great circle from rows ``a`` to ``b``
    (unit, less than MAX_TURN_DEG apart)."""
    theta = _angle(a, b)
    out = a.copy()
    small = (theta > 0) & (theta < 1e-6)  # sin(s theta) / sin(theta) = s there, to rounding
    lerp = a[small] + s[small, None] * (b[small] - a[small])
    out[small] = lerp / np.linalg.norm(lerp, axis=1, keepdims=True)
    big = theta >= 1e-6
    th, sb = theta[big], s[big]
    wa = np.sin((1.0 - sb) * th) / np.sin(th)
    wb = np.sin(sb * th) / np.sin(th)
    v = wa[:, None] * a[big] + wb[:, None] * b[big]
    out[big] = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


def _orthonormal_up(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    return _orthonormal_ups(up[None], forward[None])[0]


def _orthonormal_ups(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Rows of ``up`` with their component along the unit ``forward`` removed, made unit."""
    v = up - np.einsum("ij,ij->i", up, forward)[:, None] * forward
    return v / np.linalg.norm(v, axis=1, keepdims=True)
