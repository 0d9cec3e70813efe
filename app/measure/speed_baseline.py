"""`pic speed --baseline REV`: this checkout's tracer against the tracer of a git revision,
both in one process and traced alternately, so that the drift of a shared machine (larger
between runs than the changes to be measured) hits both alike and a few percent can be told
apart.

The revision's ``tracer`` package is extracted (``git archive``) into the cache folder as
package ``tracer_baseline``, once per commit; its kernels compile into numba's cache there
on the first run.  Each pair of calls traces the same spp of the same estimator with both
trees (the order alternating), and the ratio of their paths/s is taken per pair: the
median of those ratios, with its quartiles, is the comparison (docs/speed.md, section 1,
has the method and what two copies of one tree give).
"""
from __future__ import annotations

import importlib
import io
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import UsageError

BASELINE_PACKAGE = "tracer_baseline"


def repository_root() -> Path:
    """The checkout this ``tracer`` package lives in."""
    import tracer

    return Path(tracer.__file__).resolve().parent.parent


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, check=False)
    except FileNotFoundError:
        raise UsageError("--baseline needs git on the PATH") from None


def resolve_revision(rev: str, root: Path | None = None) -> str:
    """The commit ``rev`` names in the checkout (40 hex digits); a clear error otherwise."""
    root = repository_root() if root is None else root
    done = _git(root, "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    if done.returncode != 0:
        where = _git(root, "rev-parse", "--show-toplevel")
        if where.returncode != 0:
            raise UsageError(f"--baseline {rev}: {root} is not a git checkout")
        raise UsageError(f"--baseline {rev}: no such commit in {root}")
    return done.stdout.decode().strip()


def extract_baseline(sha: str, cache: Path, root: Path | None = None) -> Path:
    """Folder holding package ``tracer_baseline``: the ``tracer`` folder of commit ``sha``
    (extracted once; later calls reuse it)."""
    root = repository_root() if root is None else root
    dest = cache / "baselines" / sha
    pkg = dest / BASELINE_PACKAGE
    if (pkg / "__init__.py").is_file():
        return dest
    archive = _git(root, "archive", "--format=tar", sha, "tracer")
    if archive.returncode != 0:
        raise UsageError(f"--baseline {sha[:12]}: git archive failed: {archive.stderr.decode().strip()}")
    staging = dest.with_name(dest.name + f".partial-{os.getpid()}")
    target = staging / BASELINE_PACKAGE
    try:
        with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
            for member in tar.getmembers():
                rel = Path(member.name).relative_to("tracer")
                if member.isdir():
                    (target / rel).mkdir(parents=True, exist_ok=True)
                elif member.isfile():
                    (target / rel).parent.mkdir(parents=True, exist_ok=True)
                    (target / rel).write_bytes(tar.extractfile(member).read())
        if not (target / "__init__.py").is_file():
            raise UsageError(f"--baseline {sha[:12]}: that commit has no tracer package")
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            staging.rename(dest)
        except OSError:  # another process extracted it first
            if not (pkg / "__init__.py").is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)  # gone after the rename; left by an error otherwise
    return dest


@dataclass
class BaselineRow:
    scene: str
    resolution: tuple[int, int]
    estimator: str
    pairs: int
    baseline_paths_per_s: float  # medians over the pairs
    paths_per_s: float
    ratio: float  # median over pairs of this tree's paths/s over the baseline's
    ratio_q25: float
    ratio_q75: float

    def as_dict(self) -> dict:
        return asdict(self)


def _runner(package: str, scene_path: Path, resolution, estimator: str, spp: int, sampler: str):
    """A function tracing ``spp`` passes (continuing the samples) with ``package``'s tracer;
    returns paths/s of the call."""
    T = importlib.import_module(package)
    cam_m = importlib.import_module(package + ".camera")
    est_m = importlib.import_module(package + ".estimators")
    film_m = importlib.import_module(package + ".film")
    int_m = importlib.import_module(package + ".integrator")
    ren_m = importlib.import_module(package + ".render")
    import numpy as np

    scene = T.load_scene(scene_path)
    view = scene.view(None).with_resolution(*resolution)
    cam = cam_m.camera_basis(view)
    est = est_m.make_estimator(estimator, est_m.scene_components(scene.lobes_present()))
    integ = int_m.Integrator(scene, sampler=sampler)
    film = film_m.Film.empty(est.records, view.width, view.height)
    pixels = np.arange(view.width * view.height)
    state = {"first": 0}

    def run() -> float:
        t0 = time.perf_counter()
        n = 0
        for pix, smp in ren_m.sample_batches(pixels, state["first"], spp, integ.batch):
            n += integ.trace(est, cam, pix, smp, film).paths
        state["first"] += spp
        return n / (time.perf_counter() - t0)

    run()  # warm: compile or load the kernels, fault the buffers in
    return run


def paired_summary(base: list[float], new: list[float]) -> tuple[float, float, float]:
    """(median, lower quartile, upper quartile) of new[i] / base[i]."""
    ratios = sorted(n / b for b, n in zip(base, new))
    q = statistics.quantiles(ratios, n=4, method="inclusive") if len(ratios) > 1 else [ratios[0]] * 3
    return statistics.median(ratios), q[0], q[2]


def compare(sha: str, folder: Path, scene_paths: list[Path], resolutions, estimators, *, spp: int,
            pairs: int, sampler: str, log=print) -> list[BaselineRow]:
    """The rows of ``pic speed --baseline``: per scene, resolution and estimator, ``pairs``
    alternating pairs of calls of both trees."""
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
    try:
        importlib.import_module(BASELINE_PACKAGE)
    except Exception as exc:  # noqa: BLE001 - an old tree that does not import is the user's answer
        raise UsageError(f"--baseline {sha[:12]}: its tracer package does not import here ({exc})") from None
    rows = []
    for path in scene_paths:
        for res in resolutions:
            for est in estimators:
                note = " (a baseline's first run compiles its kernels)" if not rows else ""
                log(f"  {path.stem} {res[0]}x{res[1]} {est}: warming both trees{note}")
                runs = {pkg: _runner(pkg, path, res, est, spp, sampler) for pkg in (BASELINE_PACKAGE, "tracer")}
                rates = {pkg: [] for pkg in runs}
                for i in range(pairs):
                    order = list(runs) if i % 2 == 0 else list(runs)[::-1]
                    for pkg in order:
                        rates[pkg].append(runs[pkg]())
                b, n = rates[BASELINE_PACKAGE], rates["tracer"]
                med, q25, q75 = paired_summary(b, n)
                rows.append(BaselineRow(path.stem, tuple(res), est, pairs, statistics.median(b),
                                        statistics.median(n), med, q25, q75))
    return rows


def format_rows(rows: list[BaselineRow], sha: str) -> str:
    lines = [f"baseline {sha[:12]} against this checkout, in one process (median of per-pair ratios)",
             f"{'scene':<16}{'res':>9}  {'estimator':<10}{'pairs':>6}{'base Mpaths/s':>15}{'this Mpaths/s':>15}"
             f"{'ratio':>8}{'q25':>8}{'q75':>8}", "-" * 95]
    for r in rows:
        lines.append(f"{r.scene:<16}{r.resolution[0]:>4}x{r.resolution[1]:<4}  {r.estimator:<10}{r.pairs:>6}"
                     f"{r.baseline_paths_per_s / 1e6:>15.3f}{r.paths_per_s / 1e6:>15.3f}{r.ratio:>8.3f}"
                     f"{r.ratio_q25:>8.3f}{r.ratio_q75:>8.3f}")
    return "\n".join(lines)
