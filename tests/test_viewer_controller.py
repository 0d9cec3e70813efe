"""The viewer's controller without a window, GL or imgui: actions and input as values in,
changes of the camera, the session and the UI state out.

The session is a stand-in that records what the controller asks of it (a real one is the
window tests' business), and the loader runs its jobs on the test's thread when told to,
keeping the Worker's contract (a job submitted while another waits replaces it).
"""
from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from app.interactive.session import Session, SessionError, Settings
from app.viewer import record, ui
from app.viewer.controller import Controller, InputState
from app.viewer.worker import Result
from tracer import load_scene

RES = (16, 16)


@pytest.fixture(scope="module")
def office():
    return load_scene("office", resolution=(64, 64))


@pytest.fixture(scope="module")
def base_snapshot():
    """A real snapshot, for the fields a recorder row and a screenshot read."""
    scene = load_scene("cornell-glossy")
    s = Session(scene, scene.view("main").with_resolution(*RES), Settings(policy="perceptual", fps=50))
    s.frame()
    return s.frame()


class FakeSession:
    """Records the controller's calls; its snapshots show the view it was last given."""

    def __init__(self, scene, view, settings, base):
        self.scene, self.view, self.settings, self.base = scene, view, settings, base
        self.calls: list[tuple] = []
        self.frame = 0
        self.failure: Exception | None = None

    def start(self):
        self.calls.append(("start",))
        return self

    def stop(self, timeout: float = 30.0) -> None:
        self.calls.append(("stop",))

    def pause(self) -> None:
        self.calls.append(("pause",))

    def resume(self) -> None:
        self.calls.append(("resume",))

    def update(self, **settings) -> None:
        self.calls.append(("update", settings))
        self.settings = replace(self.settings, **settings)

    def set_view(self, view) -> None:
        self.calls.append(("set_view", view))
        self.view, self.frame = view, 0

    def set_scene(self, scene, view) -> None:
        self.calls.append(("set_scene", scene, view))
        self.scene, self.view, self.frame = scene, view, 0

    def snapshot(self):
        if self.failure is not None:
            raise self.failure
        self.frame += 1
        return replace(self.base, view=self.view, frame=self.frame, settings=self.settings, converged=False)

    def kinds(self) -> list[str]:
        return [c[0] for c in self.calls]


class StepWorker:
    """The loader's contract on the test's thread: :meth:`run` does the job waiting."""

    def __init__(self):
        self.waiting = None
        self.done: list[Result] = []
        self.closed = False

    def submit(self, tag, fn) -> None:
        self.waiting = (tag, fn)

    def pending(self) -> list:
        return [self.waiting[0]] if self.waiting is not None else []

    def run(self) -> None:
        (tag, fn), self.waiting = self.waiting, None
        try:
            self.done.append(Result(tag, fn()))
        except BaseException as exc:  # noqa: BLE001 - handed to the controller, as the Worker does
            self.done.append(Result(tag, error=exc))

    def poll(self) -> list[Result]:
        done, self.done = self.done, []
        return done

    def close(self) -> None:
        self.closed, self.waiting = True, None


def settle(c: Controller) -> None:
    """Run the loader's jobs and hand their results to the controller until none is left."""
    while c.worker.waiting is not None:
        c.worker.run()
        c.poll()
    c.poll()


def make_controller(scene, base_snapshot, tmp_path, view="3", **kw):
    sessions: list[FakeSession] = []

    def make_session(scene, view, settings, progress, **options):
        progress.stage("creating the session")
        sessions.append(FakeSession(scene, view, settings, base_snapshot))
        return sessions[-1]

    kw.setdefault("settings", Settings(fps=20.0))
    c = Controller(scene, scene.view(view), kw.pop("settings"), render_size=RES, scenes=["cornell", "office"],
                   screenshot_dir=tmp_path / "shots", make_session=make_session, **kw)
    c.start(StepWorker())
    settle(c)
    c.sessions = sessions
    return c


def show_next(c: Controller):
    snap = c.new_snapshot()
    assert snap is not None
    c.show(snap)
    return snap


def held(*keys, taken=False, **kw) -> InputState:
    return InputState(keys_down=frozenset(keys), keys_pressed=frozenset(keys), keyboard_taken=taken, **kw)


# ---------------------------------------------------------------- the session's lifecycle

def test_the_session_starts_on_the_render_view_and_its_first_snapshot_ends_the_start(office, base_snapshot,
                                                                                     tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    (session,) = c.sessions
    assert c.session is session and session.kinds() == ["start"]
    assert (session.view.width, session.view.height) == RES
    np.testing.assert_allclose(session.view.eye, office.views["3"].eye)
    assert c.state.startup is not None and "the first frame" in ui.status_text(c.state, c.shown)
    snap = show_next(c)
    assert c.shown is snap and c.shown_count == 1 and c.state.startup is None
    assert c.new_snapshot() is not None  # the session's next one
    assert c.title == "pic view - office"


def test_a_view_action_sends_the_new_view_to_the_running_session(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    c.handle_input(held("W"), 0.2)  # leave view 3
    assert c.state.moved
    c.apply(ui.Action("view", "1"))
    assert c.session is session and len(c.sessions) == 1  # the same session, refined again from the new view
    kind, view = session.calls[-1]
    assert kind == "set_view" and (view.width, view.height) == RES
    np.testing.assert_allclose(view.eye, office.views["1"].eye)
    np.testing.assert_allclose(c.render_view().eye, office.views["1"].eye)
    assert c.state.view == "1" and not c.state.moved
    assert show_next(c).view is view
    c.apply(ui.Action("view", "no such view"))  # a name the scene lacks changes nothing
    assert session.calls[-1] == ("set_view", view) and c.state.view == "1"


def test_a_scene_action_switches_the_session_and_its_first_snapshot_commits_it(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    show_next(c)
    c.apply(ui.Action("scene", ("cornell", None)))
    assert c.state.loading == "cornell"
    settle(c)
    kind, scene, view = session.calls[-1]
    assert kind == "set_scene" and scene.name == "cornell" and (view.width, view.height) == c.render_size
    assert c.render_size == (256, 256)  # 16x16 is not offered for cornell: the default size
    assert c.scene is scene and c.label == "cornell" and c.title == "pic view - cornell"
    assert c.state.scene == "cornell" and c.state.views == ["main"] and c.state.view == "main"
    assert c.state.loading is None and c.state.error is None and c.switching
    show_next(c)
    assert not c.switching and c.good[0] is scene


def test_only_the_last_of_quick_scene_requests_is_loaded(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    c.request_scene("cornell")
    c.worker.run()  # cornell has loaded ...
    c.request_scene("cornell-glossy")  # ... while a newer request waits
    c.poll()
    assert c.scene.name == "office" and c.state.loading == "cornell-glossy"
    settle(c)
    assert c.scene.name == "cornell-glossy"
    assert [call[1].name for call in c.session.calls if call[0] == "set_scene"] == ["cornell-glossy"]


def test_a_failed_scene_load_keeps_the_old_scene_and_shows_the_error(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\n[materials.x]\nrho_d = -1\n')
    for source in (str(tmp_path / "missing.toml"), str(bad)):
        c.apply(ui.Action("scene", (source, None)))
        settle(c)
        assert "could not load" in c.state.error and source in c.state.error
        assert "\n" not in c.state.error
        assert c.scene.name == "office" and c.label == "office" and c.state.scene == "office"
        assert c.state.loading is None and not c.switching
        assert "set_scene" not in session.kinds() and c.session is session
    c.apply(ui.Action("dismiss_error"))
    assert c.state.error is None


def test_a_failing_tracer_is_restarted_on_the_last_scene_shown_then_given_up(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    show_next(c)
    for attempt in range(1, 5):
        old = c.session
        old.failure = SessionError("injected failure")
        assert c.new_snapshot() is None
        assert old.kinds()[-1] == "stop" and c.session is None
        settle(c)
        if attempt <= 3:
            assert c.session is c.sessions[-1] and c.session is not old and c.session.kinds() == ["start"]
            assert "injected failure" in c.state.error and "restarted on office" in c.state.error
            assert c.session.scene is c.good[0]
    assert c.session is None and len(c.sessions) == 4  # the fourth failure in a row: not restarted
    assert "failed repeatedly" in c.state.error


def test_closing_stops_the_session_and_the_loader(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    assert c.close() is None
    assert session.kinds()[-1] == "stop" and c.session is None and c.worker.closed
    assert c.close() is None  # idempotent
    failing = make_controller(office, base_snapshot, tmp_path)

    def died(timeout: float = 30.0) -> None:
        raise SessionError("it had died")

    failing.session.stop = died
    assert failing.close() == "SessionError: it had died"  # one line, as pic view prints it


# ---------------------------------------------------------------- input

def test_keys_typed_into_a_text_field_are_never_a_camera_move_or_a_hotkey(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    eye = c.camera.eye.copy()
    calls = len(session.calls)
    for _ in range(5):
        assert not c.handle_input(held("W", "A", "R", "P", "Space", "Tab", "Escape", "O", taken=True), 0.1)
    np.testing.assert_array_equal(c.camera.eye, eye)
    assert len(session.calls) == calls and not c.state.moved
    assert not (c.screenshot_requested or c.quit_requested or c.state.paused) and c.show_ui
    assert c.camera_mode == "fly"
    # the same keys with the keyboard free: W moves forward and the view is sent
    forward = c.camera.forward()
    assert c.handle_input(held("W"), 0.1)
    step = c.camera.eye - eye
    assert step @ forward > 0 and c.state.moved
    assert session.calls[-1][0] == "set_view"
    np.testing.assert_allclose(session.calls[-1][1].eye, c.camera.eye)


def test_hotkeys(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    c.handle_input(held("W"), 0.2)
    c.handle_input(held("R"), 0.0)  # reset to the named view
    np.testing.assert_allclose(c.camera.eye, office.views["3"].eye)
    assert not c.state.moved
    c.handle_input(held("Space"), 0.0)
    assert c.state.paused and session.kinds()[-1] == "pause"
    c.handle_input(held("Space"), 0.0)
    assert not c.state.paused and session.kinds()[-1] == "resume"
    c.handle_input(held("Tab"), 0.0)
    assert not c.show_ui
    c.handle_input(held("P"), 0.0)
    assert c.screenshot_requested
    c.handle_input(held("Escape"), 0.0)
    assert c.quit_requested
    # held but not pressed in this frame: no hotkey
    c.handle_input(InputState(keys_down=frozenset({"Tab"})), 0.0)
    assert not c.show_ui


def test_a_drag_over_the_image_looks_one_over_a_panel_does_nothing_and_the_wheel_sets_the_speed(office,
                                                                                                base_snapshot,
                                                                                                tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    yaw = c.camera.yaw
    c.handle_input(InputState(mouse_down=(True, False), mouse_clicked=(True, False)), 0.0)  # press
    c.handle_input(InputState(mouse_down=(True, False), mouse_delta=(50.0, 0.0)), 0.0)
    assert c.camera.yaw == pytest.approx(yaw + 50 * 0.004)
    c.handle_input(InputState(mouse_delta=(50.0, 0.0)), 0.0)  # released: no more looking
    assert c.camera.yaw == pytest.approx(yaw + 50 * 0.004)
    look = c.render_view().look_at.copy()
    c.handle_input(InputState(mouse_down=(True, False), mouse_clicked=(True, False), mouse_taken=True), 0.0)
    c.handle_input(InputState(mouse_down=(True, False), mouse_delta=(30.0, 20.0), mouse_taken=True), 0.0)
    np.testing.assert_array_equal(c.render_view().look_at, look)  # a drag that began on a panel is imgui's
    speed = c.camera.speed
    c.handle_input(InputState(wheel=2.0, mouse_taken=True), 0.0)
    assert c.camera.speed == speed
    c.handle_input(InputState(wheel=2.0), 0.0)
    assert c.camera.speed == pytest.approx(speed * 1.25 ** 2) and c.state.camera_speed == c.camera.speed


def test_orbit_and_fly_switch_from_where_the_camera_is(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    assert c.camera_mode == "fly" and c.state.camera_mode == "fly"
    c.handle_input(held("W"), 0.3)
    before = c.render_view()
    c.apply(ui.Action("camera_mode", "orbit"))
    assert c.camera_mode == "orbit" and c.state.camera_mode == "orbit"
    after = c.render_view()
    np.testing.assert_allclose(after.eye, before.eye, atol=1e-9)
    direction = [(v.look_at - v.eye) / np.linalg.norm(v.look_at - v.eye) for v in (before, after)]
    np.testing.assert_allclose(direction[1], direction[0], atol=1e-9)
    # a left drag orbits about the target: the distance to it stays
    target = c.camera.target.copy()
    distance = np.linalg.norm(c.camera.eye() - target)
    c.handle_input(InputState(mouse_down=(True, False), mouse_clicked=(True, False)), 0.0)
    c.handle_input(InputState(mouse_down=(True, False), mouse_delta=(60.0, 0.0)), 0.0)
    assert not np.allclose(c.camera.eye(), after.eye)
    np.testing.assert_allclose(c.camera.target, target)
    assert np.linalg.norm(c.camera.eye() - target) == pytest.approx(distance, rel=1e-9)
    np.testing.assert_allclose(c.session.calls[-1][1].eye, c.camera.eye())
    eye = c.camera.eye()
    c.handle_input(held("O"), 0.0)  # O: fly again, from there
    assert c.camera_mode == "fly" and c.state.camera_mode == "fly"
    np.testing.assert_allclose(c.camera.eye, eye, atol=1e-12)


def test_a_bare_mesh_orbits_on_a_ground_plane_and_the_ground_toggles(base_snapshot, tmp_path):
    from app.viewer.ground import has_ground

    obj = tmp_path / "model.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
                   "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 4 8 7 3\nf 1 5 8 4\nf 2 3 7 6\n")
    model = load_scene(obj, resolution=(32, 32))
    c = make_controller(model, base_snapshot, tmp_path, view="auto")
    assert c.camera_mode == "orbit" and c.state.ground and has_ground(c.scene) and not has_ground(c.model)
    assert has_ground(c.session.scene)
    show_next(c)
    c.apply(ui.Action("ground", False))
    assert c.state.loading is not None
    settle(c)
    kind, scene, _ = c.session.calls[-1]
    assert kind == "set_scene" and not has_ground(scene) and c.scene is scene and not c.state.ground
    assert c.camera_mode == "orbit"  # the camera stays


# ---------------------------------------------------------------- settings

def test_settings_reach_the_session_whole_and_a_refused_one_changes_nothing(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    session = c.session
    c.apply(ui.Action("settings", {"policy": "full"}))
    c.apply(ui.Action("settings", {"mode": "quality"}))
    kind, sent = session.calls[-1]
    assert kind == "update" and sent["policy"] == "full" and sent["mode"] == "quality"  # every field, each time
    assert c.settings.policy == "full" and c.state.policy == "full" and c.state.mode == "quality"
    updates = len(session.calls)
    c.apply(ui.Action("importance", str(tmp_path / "none.toml")))
    assert "no such parameter file" in c.state.error and "\n" not in c.state.error
    assert c.settings.importance == "auto" and c.state.importance == "auto" and len(session.calls) == updates
    c.apply(ui.Action("settings", {"fps": -1.0}))  # refused by Settings.validate
    assert c.settings.fps == 20.0 and len(session.calls) == updates and c.state.error
    c.apply(ui.Action("auto_exposure", False))
    c.apply(ui.Action("exposure", 2.5))
    assert c.settings.exposure == 2.5 and c.exposure_stops() == 2.5
    c.apply(ui.Action("auto_exposure", True))
    assert c.settings.exposure is None and session.calls[-1][1]["exposure"] is None
    for kind, value in (("preset", "D"), ("tonemap", "aces"), ("path", "x.obj"), ("pie_source", "planned")):
        c.apply(ui.Action(kind, value))
        assert getattr(c.state, kind) == value


def test_manual_exposure_starts_from_the_automatic_one(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    snap = show_next(c)
    c.apply(ui.Action("auto_exposure", False))
    assert c.state.exposure == pytest.approx(np.log2(snap.exposure_scale))
    assert c.settings.exposure == pytest.approx(np.log2(snap.exposure_scale))


# ---------------------------------------------------------------- recording and screenshots

def test_each_frame_that_showed_a_snapshot_is_one_recorded_row(office, base_snapshot, tmp_path):
    rec = record.Recorder(tmp_path / "record.csv")
    c = make_controller(office, base_snapshot, tmp_path, recorder=rec)
    c.frame_drawn(None, window_frame=1, wall_s=0.1, ui_ms=30.0)  # nothing shown yet: no row
    assert rec.rows == [] and c.state.ui_frame_ms == 30.0
    snap = show_next(c)
    c.frame_drawn(snap, window_frame=2, wall_s=0.2, ui_ms=12.5)
    c.frame_drawn(None, window_frame=3, wall_s=0.3, ui_ms=11.0)
    c.apply(ui.Action("camera_mode", "orbit"))
    moved = show_next(c)
    c.frame_drawn(moved, window_frame=4, wall_s=0.4, ui_ms=10.0)
    rec.write()
    rows = record.read(rec.path)
    assert [r["window_frame"] for r in rows] == ["2", "4"] and [r["camera"] for r in rows] == ["fly", "orbit"]
    assert rows[0]["session_frame"] == str(snap.frame) and rows[0]["ui_ms"] == "12.500"
    assert float(rows[0]["eye_x"]) == pytest.approx(float(snap.view.eye[0]), rel=1e-5)


def test_a_screenshot_is_requested_then_written_where_the_controller_says(office, base_snapshot, tmp_path):
    c = make_controller(office, base_snapshot, tmp_path)
    rgb = np.full((20, 30, 3), 100, np.uint8)
    c.apply(ui.Action("screenshot"))
    assert c.screenshot_requested
    c.save_screenshot(rgb)  # nothing shown yet
    assert not c.screenshot_requested and c.last_screenshot is None and "no frame" in c.state.message
    show_next(c)
    c.apply(ui.Action("screenshot"))
    c.save_screenshot(rgb)
    out = c.last_screenshot
    assert out.parent == tmp_path / "shots" and out.name.startswith("office-3-")
    assert (out / "window.png").is_file() and (out / "gold.exr").is_file()
    assert c.state.message == f"screenshot: {out}/" and not c.screenshot_requested


def test_the_controller_needs_no_gl_glfw_or_imgui(tmp_path):
    code = """
import sys
from app.interactive.session import Settings
from app.viewer.controller import Controller, InputState
from app.viewer import ui
from tracer import load_scene
scene = load_scene("cornell", resolution=(16, 16))
c = Controller(scene, scene.view("main"), Settings(), scenes=[], screenshot_dir=sys.argv[1])
c.handle_input(InputState(keys_down=frozenset({"W"})), 0.1)
c.apply(ui.Action("preset", "D"))
print(sorted(m for m in ("glfw", "moderngl", "imgui_bundle", "glcontext") if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
