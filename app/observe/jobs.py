"""Render and judgement jobs of ``pic observe``: pure functions, an on-disk cache, and executors.

A *render job* (:class:`RenderSpec`: scene, view, variant, role = a subject or the reference,
spp, resolution, seed) loads its scene by name inside the process that runs it, applies the
variant and returns the five component images and the G-buffer arrays the observer and the
indicators need (:func:`render_job`).  A *judgement job* (:func:`judge_job`) builds one
subject's nine stimuli and scores them against the reference.  Both are pure: the same
arguments give the same bytes in any process (the tracer is deterministic per seed, whatever
the thread count), so results are cached on disk under a hash of everything that affects them
(:func:`render_key`, :func:`judgement_key`) and any executor gives the same output.

Executors: :class:`SerialExecutor` runs the jobs in this process one at a time (no threads,
no extra processes; the default), :class:`DaskExecutor` runs them on a ``dask.distributed``
cluster (``LocalCluster(n_workers=N, threads_per_worker=1)`` or an existing scheduler), each
task with ``retries`` so that a failed or lost worker's job is run again.  The client writes
every finished job to the cache as soon as its result arrives, so an interrupted run resumes
where it stopped and the workers need no shared file system.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import time
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from tracer.path_classes import COMPONENTS

from ..files.outputs import atomic_write, cache_dir, installed_version, pic_version

GBUFFER_FIELDS = ("rho_d", "rho_hg", "rho_lg", "rho_s", "material_id")
JOB_VERSION = 1  # bump when what a job returns changes
RETRIES = 3  # dask retries of a failed task (a lost worker's tasks are rescheduled anyway)
ROOT = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------------------- seeds and specs
def job_seed(seed: int, scene: str, view: str, variant: int, subject) -> int:
    """The render (or judgement-noise) seed of one job: a hash of (seed, scene, view, variant,
    subject), subject an int 1..K or a label such as "reference"; in [0, 2^31)."""
    text = json.dumps([int(seed), str(scene), str(view), int(variant), subject])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF


@dataclass(frozen=True)
class RenderSpec:
    """Everything a render job needs; the scene is named (a shipped name or an absolute path),
    never shipped."""

    scene_source: str
    scene_name: str
    view: str
    variant: int
    variant_seed: int
    role: str  # "reference" or "subject-<k>"
    spp: int
    res: tuple[int, int]
    seed: int

    @property
    def label(self) -> str:
        text = f"{self.scene_name}-{self.view}-v{self.variant}-{self.role}-{self.res[0]}x{self.res[1]}-{self.spp}spp"
        return re.sub(r"[^A-Za-z0-9._-]", "_", text)


# ---------------------------------------------------------------------------- code and scene hashes
def _hash_files(paths) -> str:
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(str(Path(p).relative_to(ROOT)).encode())
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=None)
def tracer_source_hash() -> str:
    """Hash of the tracer's Python sources (every render depends on them)."""
    return _hash_files((ROOT / "tracer").rglob("*.py"))


@lru_cache(maxsize=None)
def judge_source_hash() -> str:
    """Hash of the code between a render and its scores: stimuli, equalisation, the observer."""
    files = [ROOT / "metric" / "stimuli.py", ROOT / "metric" / "equalize.py", ROOT / "metric" / "model.py",
             ROOT / "metric" / "indicators.py", Path(__file__).with_name("observer.py")]
    return _hash_files(files)


@lru_cache(maxsize=None)
def flip_version() -> str:
    """flip-evaluator's version (every judgement depends on it)."""
    return installed_version("flip-evaluator")


def file_digest(path) -> str:
    """sha256 (24 hex) of a scene file's bytes ("" when the scene has no file)."""
    if path is None:
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:24]


def render_key(spec: RenderSpec, scene) -> str:
    """Cache key of a render job: the scene as rendered (geometry, materials of the variant,
    lights, textures, environment: ``app.measure.bench.scene_digest`` at the job's view,
    resolution and spp), the scene file's bytes, the seed, the tracer's source hash and pic's version."""
    from ..measure.bench import scene_digest

    view = scene.view(spec.view).with_resolution(*spec.res)
    meta = {"job": "render", "v": JOB_VERSION,
            "scene": scene_digest(scene, view, spp=spec.spp, max_bounces=4, classification="pure"),
            "scene_file": file_digest(getattr(scene, "path", None)), "variant": [spec.variant, spec.variant_seed],
            "seed": spec.seed, "tracer": tracer_source_hash(), "pic": pic_version()}
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:32]


def judgement_key(reference_key: str, subject_key: str, observer: str, ppd: float, exposure: str) -> str:
    meta = {"job": "judge", "v": JOB_VERSION, "reference": reference_key, "subject": subject_key,
            "observer": observer, "ppd": float(ppd), "exposure": exposure, "code": judge_source_hash(), "flip": flip_version(),
            "pic": pic_version()}
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:32]


# ---------------------------------------------------------------------------- the jobs
_SCENES: dict[str, object] = {}  # scene source -> loaded Scene, per process
_MAX_SCENES = 4


def remember_scene(source: str, scene) -> None:
    """Let jobs run in this process reuse a scene already loaded here (the serial executor)."""
    if source not in _SCENES and len(_SCENES) >= _MAX_SCENES:
        _SCENES.pop(next(iter(_SCENES)))
    _SCENES[source] = scene


def worker_scene(source: str, variant: int, variant_seed: int):
    """The scene of a job, loaded by name in the process that runs it (kept for the next job)."""
    from tracer import load_scene

    from .variants import variant_scene

    scene = _SCENES.get(source)
    if scene is None:
        scene = load_scene(source)
        remember_scene(source, scene)
    return variant_scene(scene, variant, variant_seed)[0]


def render_job(spec: RenderSpec) -> dict:
    """Render D, ID, IG, IS, H of one job: float32 (H, W, 3) images, the G-buffer's lobe
    reflectances (float32) and material ids, and the seconds it took."""
    from tracer.render import render

    scene = worker_scene(spec.scene_source, spec.variant, spec.variant_seed)
    t0 = time.perf_counter()
    result = render(scene, spec.view, spp=spec.spp, components=COMPONENTS, seed=spec.seed,
                    resolution=tuple(spec.res))
    out = {c: np.ascontiguousarray(result.image(c), dtype=np.float32) for c in COMPONENTS}
    gb = result.gbuffer
    for name in GBUFFER_FIELDS[:4]:
        out[name] = np.ascontiguousarray(getattr(gb, name), dtype=np.float32)
    out["material_id"] = np.ascontiguousarray(gb.material_id, dtype=np.int32)
    out["seconds"] = float(time.perf_counter() - t0)
    return out


def gold_of(data: dict) -> np.ndarray:
    """gold = D + ID + IG + IS + H of a render job's result (float64)."""
    return sum(np.asarray(data[c], dtype=np.float64) for c in COMPONENTS)


def judge_job(reference: dict, subject: dict, observer: str, ppd: float, exposure: str) -> dict:
    """Score one subject's nine stimuli against the reference's gold (``observer.judge_stimuli``)."""
    from .observer import judge_stimuli

    t0 = time.perf_counter()
    out = judge_stimuli({c: subject[c] for c in COMPONENTS}, subject["rho_d"], gold_of(reference),
                        observer=observer, ppd=ppd, exposure=exposure)
    out["seconds"] = float(time.perf_counter() - t0)
    return out


def warm_worker() -> float:
    """Compile (or load from numba's cache) every kernel in this process; returns seconds."""
    from ..kernels import warm

    return warm()


# ---------------------------------------------------------------------------- the cache
def default_cache_dir() -> Path:
    """$PIC_CACHE_DIR/observe, else $XDG_CACHE_HOME/pic/observe, else ~/.cache/pic/observe
    (beside ``pic bench``'s references)."""
    return cache_dir("observe")


class JobCache:
    """Finished jobs on disk: ``renders/<label>-<key>.npz`` and ``judgements/<key>.json``,
    each written atomically (a temporary sibling renamed into place).  ``root=None``: no cache."""

    def __init__(self, root: Path | None):
        self.root = None if root is None else Path(root)

    def _render_path(self, spec: RenderSpec, key: str) -> Path:
        return self.root / "renders" / f"{spec.label}-{key}.npz"

    def _judgement_path(self, key: str) -> Path:
        return self.root / "judgements" / f"{key}.json"

    def load_render(self, spec: RenderSpec, key: str) -> dict | None:
        if self.root is None:
            return None
        path = self._render_path(spec, key)
        if not path.is_file():
            return None
        try:
            with np.load(path) as z:
                out = {c: z[c] for c in COMPONENTS + GBUFFER_FIELDS}
                out["seconds"] = float(z["seconds"])
            return out
        except (OSError, KeyError, ValueError, EOFError):
            return None  # unreadable entry: the job runs again and replaces it

    def save_render(self, spec: RenderSpec, key: str, data: dict) -> None:
        if self.root is None:
            return
        path = self._render_path(spec, key)
        self._write(path, lambda f: np.savez_compressed(f, **data))

    def load_judgement(self, key: str) -> dict | None:
        if self.root is None:
            return None
        try:
            return json.loads(self._judgement_path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def save_judgement(self, key: str, data: dict) -> None:
        if self.root is None:
            return
        text = json.dumps(data).encode()  # key order kept (image order matters to the rankings)
        self._write(self._judgement_path(key), lambda f: f.write(text))

    def _write(self, path: Path, write) -> None:
        def to_file(tmp):
            with open(tmp, "wb") as f:
                write(f)

        try:
            atomic_write(path, to_file)
        except OSError:
            pass  # a cache that cannot be written only costs a rerun


# ---------------------------------------------------------------------------- executors
class _Lazy:
    """A job of the serial executor: run when its result is first asked for (its arguments
    that are jobs first), then its arguments are dropped."""

    def __init__(self, fn, args, key):
        self.fn, self.args, self.key = fn, args, key
        self._done = False
        self._value = None

    def result(self):
        if not self._done:
            args = [a.result() if isinstance(a, _Lazy) else a for a in self.args]
            self._value = self.fn(*args)
            self._done = True
            self.args = None
        return self._value


class _Value(_Lazy):
    def __init__(self, value):
        super().__init__(None, (), None)
        self._value, self._done = value, True


class SerialExecutor:
    """Runs the jobs in this process, one at a time, in the order they were submitted."""

    description = "in-process (serial)"
    workers = 1

    def warm(self) -> None:
        warm_worker()

    def scatter(self, value):
        return _Value(value)

    def submit(self, fn, *args, key: str):
        return _Lazy(fn, args, key)

    def as_completed(self, futures: list):
        """Run the jobs in order; takes ``futures`` over (it is emptied), so that a finished
        job is freed as soon as the caller and the jobs that depend on it are done with it."""
        pending = deque(futures)
        futures.clear()
        while pending:
            f = pending.popleft()
            f.result()
            yield f
            del f

    def close(self) -> None:
        pass


class DaskExecutor:
    """Runs the jobs on a dask.distributed cluster: a LocalCluster of ``workers`` processes
    (one thread each; numba's threads split the cores between them), or the scheduler at
    ``scheduler`` (an address such as tcp://host:8786)."""

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None):
        import logging

        from distributed import Client, LocalCluster

        from ..errors import UsageError

        self.cluster = None
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise UsageError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            self.description = f"dask scheduler {scheduler}"
        else:
            threads = str(max(1, (os.cpu_count() or 1) // int(workers)))
            env = {"NUMBA_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
            self.cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR, env=env)
            self.client = Client(self.cluster)
            self.description = f"dask LocalCluster, {workers} worker processes"
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def warm(self) -> None:
        from tracer.render import kernels_cached

        if self.cluster is not None and kernels_cached() is False:
            warm_worker()  # compile once here, so the workers load numba's cache instead of racing
        self.client.run(warm_worker)

    def scatter(self, value):
        return self.client.scatter([value])[0]

    def submit(self, fn, *args, key: str):
        return self.client.submit(fn, *args, key=key, retries=RETRIES)

    def as_completed(self, futures: list):
        """Futures as they finish; takes ``futures`` over (it is emptied), so that each one is
        released (and its data freed on the workers) once the caller is done with it."""
        from distributed import as_completed

        pending = as_completed(futures)
        futures.clear()
        for f in pending:
            yield f
            del f

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

