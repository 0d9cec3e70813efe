"""One background thread for the viewer's slow jobs (loading a scene, creating a session), so
the window keeps drawing meanwhile.

Only the newest job matters: a job submitted while another waits replaces it (switching
scenes quickly loads only the last one asked for), and a result is handed back with the tag
it was submitted with. :meth:`Worker.close` joins the thread.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass


@dataclass
class Result:
    tag: object
    value: object = None
    error: BaseException | None = None


class Progress:
    """Which stage a slow job is in and since when, set by the job's thread and read by the
    window's (the status bar shows the stage and the seconds spent)."""

    def __init__(self, what: str):
        self.what = what
        self.started = time.monotonic()
        self._lock = threading.Lock()
        self._stage, self._since = "", self.started
        self.child = None  # a helper process the job waits for (subprocess.Popen)
        self.cancelled = False

    def cancel(self) -> None:
        """Ask the job to stop: its helper process is terminated, the job sees ``cancelled``."""
        self.cancelled = True
        child = self.child
        if child is not None and child.poll() is None:
            child.terminate()

    def stage(self, name: str) -> None:
        with self._lock:
            self._stage, self._since = name, time.monotonic()

    def current(self) -> tuple[str, float, float]:
        """(stage, seconds in it, seconds since the job began)."""
        now = time.monotonic()
        with self._lock:
            return self._stage, now - self._since, now - self.started

    def text(self) -> str:
        stage, in_stage, total = self.current()
        return f"{self.what}, {total:.0f} s: {stage} ({in_stage:.0f} s)" if stage else f"{self.what}, {total:.0f} s"


class Worker:
    def __init__(self, name: str = "pic-viewer-loader"):
        self._cond = threading.Condition()
        self._job = None  # (tag, fn) waiting
        self._busy = None  # tag of the job running
        self._done: list[Result] = []
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, tag, fn) -> None:
        """Run ``fn()`` in the thread; replaces a job that has not started yet."""
        with self._cond:
            if self._closed:
                raise RuntimeError("the worker is closed")
            self._job = (tag, fn)
            self._cond.notify_all()

    @property
    def idle(self) -> bool:
        with self._cond:
            return self._job is None and self._busy is None

    def pending(self) -> list:
        """Tags of the jobs waiting or running."""
        with self._cond:
            return [t for t in ((self._job or (None,))[0], self._busy) if t is not None]

    def poll(self) -> list[Result]:
        """Results finished since the last poll (oldest first)."""
        with self._cond:
            done, self._done = self._done, []
            return done

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._job is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                tag, fn = self._job
                self._job = None
                self._busy = tag
            try:
                result = Result(tag, fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the window
                result = Result(tag, error=exc)
            with self._cond:
                self._busy = None
                self._done.append(result)
                self._cond.notify_all()

    def close(self, timeout: float = 30.0) -> bool:
        """Drop a waiting job, let a running one finish, join the thread; True if it ended."""
        with self._cond:
            self._closed = True
            self._job = None
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()
