"""``pic view --record FILE.csv``: one row per snapshot the window showed.

Columns: ``window_frame`` (the window's frame counter), ``wall_s`` (seconds since the
window opened), ``session_frame`` (the snapshot's frame index: it restarts at 1 after any
change; a gap means the tracer produced frames faster than the window showed them),
``elapsed_s``, ``frame_ms``, ``trace_ms``, ``metric_ms``, ``ui_ms`` (the window frame that
showed it), ``rays_per_second``, ``quality``, ``predicted_quality``, ``converged``, then per
component C of D, ID, IG, IS, H: ``spp_C``, ``share_C`` (the measured share of the frame's
rays: the pie chart's slice), ``planned_C`` (the allocation's planned share of the frame's
seconds, empty when the policy does not allocate) and ``keep_C`` (the allocation's survival
probability of C at the first vertex), and the camera path: ``camera`` (orbit, fly or path),
``t`` (= ``wall_s``), the snapshot's ``eye_x``, ``eye_y``, ``eye_z``, ``look_x``, ``look_y``,
``look_z``, ``up_x``, ``up_y``, ``up_z`` and ``fov`` (vertical degrees): the columns of a
camera-path file (``tracer.camera_path``), so ``pic view --camera-path`` and ``pic bench
--camera-path`` replay a recorded flight. The first line is pic's signature, so a later run
may replace the file.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

from tracer.path_classes import COMPONENTS

from ..files.outputs import check_output_file, signature_line, write_output_file

BASE_COLUMNS = ("window_frame", "wall_s", "session_frame", "elapsed_s", "frame_ms", "trace_ms", "metric_ms",
                "ui_ms", "rays_per_second", "quality", "predicted_quality", "converged")
CAMERA_COLUMNS = ("camera", "t", "eye_x", "eye_y", "eye_z", "look_x", "look_y", "look_z", "up_x", "up_y", "up_z",
                  "fov")
COLUMNS = BASE_COLUMNS + tuple(f"{kind}_{c}" for kind in ("spp", "share", "planned", "keep") for c in COMPONENTS) \
    + CAMERA_COLUMNS


class Recorder:
    """Collects rows; :meth:`write` writes the CSV atomically (checked at creation)."""

    def __init__(self, path: Path, *, force: bool = False):
        self.path = Path(path)
        self.force = force
        check_output_file(self.path, flag="--record", force=force)
        self.rows: list[dict] = []

    def add(self, snap, *, window_frame: int, wall_s: float, ui_ms: float, camera: str = "") -> dict:
        alloc = snap.allocation
        planned = alloc.shares() if alloc is not None else {}
        keep = alloc.keep if alloc is not None else {}
        row = {
            "window_frame": window_frame, "wall_s": f"{wall_s:.4f}", "session_frame": snap.frame,
            "elapsed_s": f"{snap.elapsed:.4f}", "frame_ms": f"{1e3 * snap.frame_seconds:.3f}",
            "trace_ms": f"{1e3 * snap.trace_seconds:.3f}", "metric_ms": f"{snap.metric_ms:.3f}",
            "ui_ms": f"{ui_ms:.3f}", "rays_per_second": f"{snap.rays_per_second:.1f}",
            "quality": f"{snap.quality:.6f}", "predicted_quality": f"{snap.predicted_quality:.6f}",
            "converged": int(bool(snap.converged)),
        }
        for c in COMPONENTS:
            row[f"spp_{c}"] = f"{snap.spp.get(c, 0.0):.4f}" if c in snap.components else ""
            row[f"share_{c}"] = f"{float(snap.shares.get(c, 0.0)):.6f}"
            row[f"planned_{c}"] = f"{float(planned[c]):.6f}" if c in planned else ""
            row[f"keep_{c}"] = f"{float(keep[c]):.6f}" if c in keep else ""
        row["camera"] = camera
        row["t"] = row["wall_s"]
        for axis, e, t, u in zip("xyz", snap.view.eye, snap.view.look_at, snap.view.up):
            row[f"eye_{axis}"], row[f"look_{axis}"] = f"{float(e):.9g}", f"{float(t):.9g}"
            row[f"up_{axis}"] = f"{float(u):.9g}"
        row["fov"] = f"{float(snap.view.fov_deg):.9g}"
        self.rows.append(row)
        return row

    def write(self) -> Path:
        buf = io.StringIO()
        buf.write(signature_line("view") + "\n")
        w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
        w.writeheader()
        w.writerows(self.rows)
        return write_output_file(self.path, buf.getvalue(), flag="--record", force=self.force)


def read(path: Path) -> list[dict]:
    """The rows of a recorded CSV (skipping the signature line)."""
    with open(path, encoding="utf-8") as f:
        lines = [line for line in f if not line.startswith("#")]
    return list(csv.DictReader(lines))
