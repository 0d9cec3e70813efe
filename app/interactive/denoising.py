"""A session's denoiser thread (``Settings.denoise``): the latest snapshot of a still camera
denoised by component (``app.denoise``) beside the tracer, never in its way.

**When.**  A snapshot is denoised once its view has been still for ``STILL_SECONDS`` (the
view of a moving camera changes at every window redraw: nothing waits for the denoiser
then), and again whenever a newer snapshot of that view is published, at most once every
``MIN_INTERVAL`` seconds and never more than a third of the time (after a denoise of c
seconds the next of that view starts no sooner than 2c later; a new view's first denoise
does not wait for that): on two cores the denoiser takes one core at most a third of the
time while refreshing, the tracer the rest.

**What.**  The result (``DenoisedFrame``: each component and gold, the frame it came from,
what it cost) is attached to the session's current snapshot if that still shows the same
view, and to each later snapshot of that view until a newer one is made: it may lag the
raw films by a frame or two (``Snapshot.denoised.frame`` says which).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

# A moving camera's views last a window redraw (tens of ms): a view this old is a stop.
STILL_SECONDS = 0.15
MIN_INTERVAL = 0.25
DENOISE_THREADS = 1  # OIDN's threads beside the tracer's


@dataclass(frozen=True)
class DenoisedFrame:
    """A snapshot's components denoised: ``images`` per component and ``gold`` ((H, W, 3)
    float32), ``frame`` the snapshot's frame, ``seconds`` what it took."""

    view: object
    frame: int
    images: dict
    seconds: float
    quality: str


class LiveDenoiser:
    """Denoises offered snapshots on its own thread; ``on_result(DenoisedFrame)`` is called
    from that thread."""

    def __init__(self, quality: str, on_result):
        from ..denoise.oidn_filter import OIDN

        self.quality = quality
        self._on_result = on_result
        self._oidn = OIDN()
        self._oidn.set_threads(DENOISE_THREADS)
        self._cv = threading.Condition()
        self._latest = None  # (snapshot, scene)
        self._since = {}  # view id -> perf_counter when first offered
        self._done_frame = (None, -1)  # (view, frame) last denoised
        self._next_ok = 0.0  # the next denoise of the same view, no sooner
        self._stop = False
        self._busy = False
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="pic-denoiser", daemon=True)
        self._thread.start()

    def offer(self, snap, scene) -> None:
        """The latest snapshot (and its scene); never blocks on a denoise in progress."""
        with self._cv:
            key = id(snap.view)
            if key not in self._since:
                self._since = {key: time.perf_counter()}  # only the current view's clock matters

            self._latest = (snap, scene)
            self._cv.notify_all()

    def idle(self) -> bool:
        """Nothing to denoise: the latest snapshot is denoised (or none was offered)."""
        with self._cv:
            if self._busy:
                return False
            if self._latest is None:
                return True
            snap = self._latest[0]
            return self._done_frame[0] is snap.view and self._done_frame[1] >= snap.frame

    def close(self, timeout: float = 10.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout)

    def _ready(self, now: float):
        """The snapshot to denoise now, or (None, seconds to wait)."""
        if self._latest is None:
            return None, 0.5
        snap, scene = self._latest
        if self._done_frame[0] is snap.view and self._done_frame[1] >= snap.frame:
            return None, 0.5
        still = now - self._since.get(id(snap.view), now)
        again = self._done_frame[0] is snap.view  # the rate limit is for refreshing a view's denoise
        wait = max(STILL_SECONDS - still, (self._next_ok - now) if again else 0.0)
        if wait > 0:
            return None, wait
        return (snap, scene), 0.0

    def _run(self) -> None:
        from tracer.camera import camera_basis

        from ..denoise import denoise_components

        while True:
            with self._cv:
                while True:
                    if self._stop:
                        return
                    job, wait = self._ready(time.perf_counter())
                    if job is not None:
                        self._busy = True
                        break
                    self._cv.wait(wait)
            snap, scene = job
            t0 = time.perf_counter()
            try:
                means = {c: snap.mean[c] for c in snap.components}
                dn = denoise_components(means, scene, camera_basis(snap.view), snap.gbuffer, self.quality,
                                        oidn=self._oidn)
                result = DenoisedFrame(snap.view, snap.frame, dn.images, time.perf_counter() - t0, self.quality)
            except BaseException as exc:  # noqa: BLE001 - reported by the session, the tracer goes on
                with self._cv:
                    self.error = exc
                    self._busy = False
                    self._done_frame = (snap.view, snap.frame)
                return
            seconds = time.perf_counter() - t0
            with self._cv:
                self._done_frame = (snap.view, snap.frame)
                self._next_ok = time.perf_counter() + max(MIN_INTERVAL - seconds, 2.0 * seconds)
            self._on_result(result)
            with self._cv:
                self._busy = False
                self._cv.notify_all()
