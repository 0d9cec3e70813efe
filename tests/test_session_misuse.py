"""The session under misuse.  An invalid view is refused when it is set and the
session keeps its view and its tracer; a failed change leaves the session as it was; start()
and stop() from many threads never run two tracers on one session."""
import random
import threading
import time

import numpy as np
import pytest

import app.interactive.frame_controller as frame_module
import app.interactive.session as session_module
from app.interactive.session import Session, Settings
from tracer import load_scene
from tracer.errors import SceneError
from tracer.scene import View

RES = (8, 8)


@pytest.fixture(scope="module")
def scene():
    return load_scene("cornell")


def view_of(scene, name="main", **changes):
    v = scene.view(None).with_resolution(*RES)
    fields = dict(name=name, eye=v.eye, look_at=v.look_at, up=v.up, fov_deg=v.fov_deg, width=v.width,
                  height=v.height)
    fields.update(changes)
    return View(**fields)


def bad_views(scene):
    v = view_of(scene)
    return {
        "eye = look_at": view_of(scene, "bad", look_at=v.eye),
        "up parallel": view_of(scene, "bad", up=np.asarray(v.look_at, float) - np.asarray(v.eye, float)),
        "fov 0": view_of(scene, "bad", fov_deg=0.0),
        "fov nan": view_of(scene, "bad", fov_deg=float("nan")),
        "eye nan": view_of(scene, "bad", eye=np.array([np.nan, 0.0, 0.0])),
        "empty": view_of(scene, "bad", width=0),
        "half pixels": view_of(scene, "bad", width=8.5),
        "too many pixels": view_of(scene, "bad", width=100000, height=100000),
        "not a view": "main",
    }


@pytest.mark.parametrize("which", ["eye = look_at", "up parallel", "fov 0", "fov nan", "eye nan", "empty",
                                   "half pixels", "too many pixels", "not a view"])
def test_an_invalid_view_is_refused_when_set_and_the_thread_keeps_running(scene, which):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=50))
    s.start()
    try:
        deadline = time.monotonic() + 60
        while s.snapshot() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        with pytest.raises(SceneError):
            s.set_view(bad_views(scene)[which])
        time.sleep(0.3)  # the old code's tracer died about 0.1 s after the command
        snap = s.snapshot()  # no SessionError: the tracer is alive
        assert s.running and snap.view.name == "main"
        frame = snap.frame
        deadline = time.monotonic() + 30
        while s.snapshot().frame == frame and time.monotonic() < deadline:
            time.sleep(0.02)
        assert s.snapshot().frame > frame  # still refining the old view
    finally:
        s.stop()


def test_set_scene_checks_its_view(scene):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=50))
    with pytest.raises(SceneError):
        s.set_scene(scene, bad_views(scene)["eye = look_at"])
    with pytest.raises(SceneError):
        s.set_scene("cornell", view_of(scene))
    assert s.step(0.05).view.name == "main"


def test_a_failed_step_leaves_the_session_on_its_old_view(scene, monkeypatch):
    """A change that fails when it is applied (here: films that cannot be made for the view)
    raises from step(); the next step() renders and labels the old view."""
    real = frame_module.ViewFilms

    def films(scene_, view, *a, **kw):
        if view.name == "doomed":
            raise MemoryError("no memory for the films of view doomed")
        return real(scene_, view, *a, **kw)

    monkeypatch.setattr(frame_module, "ViewFilms", films)
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=50))
    first = s.step(0.1)
    s.set_view(view_of(scene, "doomed"))  # a valid view: only applying it fails
    with pytest.raises(MemoryError):
        s.step(0.1)
    assert s.view.name == "main"
    again = s.step(0.1)
    assert again.view.name == "main" and again.view is first.view
    assert again.frame > first.frame and again.spp["D"] > first.spp["D"]  # refinement went on


def test_a_failed_settings_change_keeps_the_old_settings(scene, monkeypatch):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=50))
    s.step(0.05)
    real = frame_module.ImportanceModel

    def model(name, *a, **kw):
        if name == "paper":
            raise RuntimeError("the model cannot be built")
        return real(name, *a, **kw)

    monkeypatch.setattr(frame_module, "ImportanceModel", model)
    s.update(policy="perceptual", importance="paper")
    with pytest.raises(RuntimeError):
        s.step(0.05)
    assert s.settings.policy == "balanced"
    assert s.step(0.05).settings.policy == "balanced"


def test_start_and_stop_from_many_threads_run_one_tracer_at_a_time(scene, monkeypatch):
    """Several threads hammer start(), stop() and step(); the tracers (entries into the thread's
    run function and into step()) are counted: never more than one at once."""
    lock = threading.Lock()
    active = {"now": 0, "most": 0, "runs": 0}
    real_run, real_frame = Session._run, Session._frame

    def enter():
        with lock:
            active["now"] += 1
            active["runs"] += 1
            active["most"] = max(active["most"], active["now"])

    def leave():
        with lock:
            active["now"] -= 1

    def counted_run(self):
        enter()
        try:
            real_run(self)
        finally:
            leave()

    frames_at_once = {"now": 0, "most": 0}

    def counted_frame(self, *a, **kw):
        with lock:
            frames_at_once["now"] += 1
            frames_at_once["most"] = max(frames_at_once["most"], frames_at_once["now"])
        try:
            return real_frame(self, *a, **kw)
        finally:
            with lock:
                frames_at_once["now"] -= 1

    monkeypatch.setattr(Session, "_run", counted_run)
    monkeypatch.setattr(Session, "_frame", counted_frame)
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=200))
    s.step(0.02)  # kernels loaded before the threads start
    errors = []

    def hammer(seed):
        rng = random.Random(seed)
        try:
            for _ in range(60):
                r = rng.random()
                if r < 0.45:
                    s.start()
                elif r < 0.9:
                    s.stop()
                else:
                    try:
                        s.step(0.005)
                    except session_module.SessionError:
                        pass  # the thread runs: step() refuses, as documented
                time.sleep(rng.random() * 0.004)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    s.stop()
    assert not errors, errors
    assert active["runs"] > 10  # the test did start and stop the thread many times
    assert active["most"] == 1, active
    assert frames_at_once["most"] == 1, frames_at_once
    assert not s.running
    assert not [t for t in threading.enumerate() if t.name == "pic-session"]


def test_start_after_stop_from_another_thread_leaves_the_session_running(scene):
    s = Session(scene, view_of(scene), Settings(policy="balanced", fps=100))
    for _ in range(20):
        t = threading.Thread(target=s.stop)
        s.start()
        t.start()
        s.start()
        t.join()
        s.start()
        assert s.running  # whatever the order, the last start() wins
        assert len([t for t in threading.enumerate() if t.name == "pic-session" and t.is_alive()]) == 1
    s.stop()
    assert not s.running
