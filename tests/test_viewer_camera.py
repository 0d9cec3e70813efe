"""The viewer's fly camera (app.viewer.camera): pure math, no window."""
import math

import numpy as np
import pytest

from app.viewer.camera import (MAX_PITCH, MAX_STEP_SECONDS, SCROLL_FACTOR, FlyCamera, framing_view,
                               scene_size)
from tracer.camera import camera_basis
from tracer.scene import View

OFFICE_3 = View("3", np.array([1.0, 1.6, 1.2]), np.array([4.4, 0.9, 3.6]), np.array([0.0, 1.0, 0.0]), 62.0, 64, 64)


def hold(camera: FlyCamera, keys, seconds: float, hz: float) -> None:
    frames = round(seconds * hz)
    for _ in range(frames):
        camera.move(keys, 1.0 / hz)


@pytest.mark.parametrize("keys", [{"W"}, {"A"}, {"E"}, {"W", "D", "Q"}])
def test_holding_a_key_for_one_second_moves_the_same_at_30_and_120_hz(keys):
    slow, fast = FlyCamera.from_view(OFFICE_3, 10.0), FlyCamera.from_view(OFFICE_3, 10.0)
    hold(slow, keys, 1.0, 30.0)
    hold(fast, keys, 1.0, 120.0)
    np.testing.assert_allclose(slow.eye, fast.eye, rtol=0, atol=1e-12)
    # one key: exactly `speed` scene units in one second
    if len(keys) == 1:
        assert np.linalg.norm(slow.eye - OFFICE_3.eye) == pytest.approx(slow.speed, rel=1e-12)


def test_directions_match_the_tracers_camera_basis():
    cam = FlyCamera.from_view(OFFICE_3, 10.0)
    basis = camera_basis(OFFICE_3)
    np.testing.assert_allclose(cam.forward(), basis.forward, atol=1e-12)
    np.testing.assert_allclose(cam.right(), basis.right / np.linalg.norm(basis.right), atol=1e-12)
    start = cam.eye.copy()
    cam.move({"D"}, 0.1)  # D: towards the image's +x
    assert (cam.eye - start) @ basis.right > 0
    cam.eye = start.copy()
    cam.move({"E"}, 0.1)  # E: along the world up
    np.testing.assert_allclose(cam.eye - start, [0.0, 0.1 * cam.speed, 0.0], atol=1e-12)


def test_the_unmoved_camera_reproduces_the_view():
    cam = FlyCamera.from_view(OFFICE_3, 10.0)
    v = cam.view(OFFICE_3)
    np.testing.assert_allclose(v.eye, OFFICE_3.eye, atol=1e-12)
    np.testing.assert_allclose(v.look_at, OFFICE_3.look_at, atol=1e-12)
    assert (v.name, v.fov_deg, v.width, v.height) == ("3", 62.0, 64, 64)
    assert cam.view(OFFICE_3, 32, 16).width == 32


def test_opposite_keys_cancel_and_no_time_no_move():
    cam = FlyCamera.from_view(OFFICE_3, 10.0)
    assert not cam.move({"W", "S"}, 0.5)
    assert not cam.move({"W"}, 0.0)
    assert not cam.move({"W"}, float("nan"))
    assert not cam.move({"X", "space"}, 0.5)
    np.testing.assert_array_equal(cam.eye, OFFICE_3.eye)


def test_a_stall_moves_at_most_the_step_limit():
    cam = FlyCamera.from_view(OFFICE_3, 10.0)
    cam.move({"W"}, 5.0)
    assert np.linalg.norm(cam.eye - OFFICE_3.eye) == pytest.approx(cam.speed * MAX_STEP_SECONDS)


def test_mouse_look_turns_right_and_pitch_is_clamped():
    cam = FlyCamera.from_view(OFFICE_3, 10.0)
    right = cam.right()
    f0 = cam.forward()
    assert cam.look(40.0, 0.0)
    assert (cam.forward() - f0) @ right > 0  # a drag to the right turns right
    assert cam.look(0.0, 1e6)  # far down
    assert cam.pitch == pytest.approx(-MAX_PITCH)
    assert not cam.look(0.0, 0.0) and not cam.look(float("inf"), 0.0)
    v = cam.view(OFFICE_3)
    camera_basis(v)  # never parallel to up
    assert math.isclose(float(np.linalg.norm(cam.forward())), 1.0)


def test_looking_straight_down_or_up_is_a_valid_start():
    down = View("d", np.zeros(3), np.array([0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0]), 45.0, 8, 8)
    cam = FlyCamera.from_view(down)
    camera_basis(cam.view(down))
    assert cam.pitch == pytest.approx(-MAX_PITCH)


def test_scroll_scales_the_speed_within_limits():
    cam = FlyCamera.from_view(OFFICE_3, 10.0, speed=1.0)
    assert cam.scroll(2) == pytest.approx(SCROLL_FACTOR ** 2)
    assert cam.scroll(-1000) == pytest.approx(1e-3 * 10.0)
    assert cam.scroll(1000) == pytest.approx(10.0 * 10.0)
    assert cam.scroll(float("nan")) == pytest.approx(100.0)


def test_framing_view_of_a_mesh_without_views():
    from tracer.scene_file import load_scene

    scene = load_scene("cornell")
    v = framing_view(scene, 32, 32)
    camera_basis(v)
    lo = scene.tri_vertices.reshape(-1, 3).min(axis=0)
    hi = scene.tri_vertices.reshape(-1, 3).max(axis=0)
    np.testing.assert_allclose(v.look_at, 0.5 * (lo + hi))
    assert scene_size(scene) == pytest.approx(float(np.linalg.norm(hi - lo)))


# ---------------------------------------------------------------- the orbit camera

MODEL_VIEW = View("auto", np.array([2.0, 1.5, 4.0]), np.array([0.2, 0.4, -0.3]), np.array([0.0, 1.0, 0.0]), 40.0,
                  64, 48)


def test_the_orbit_camera_reproduces_the_view_and_converts_to_fly_and_back():
    from app.viewer.camera import OrbitCamera, camera_from_view

    orbit = OrbitCamera.from_view(MODEL_VIEW, 5.0)
    v = orbit.view(MODEL_VIEW)
    np.testing.assert_allclose(v.eye, MODEL_VIEW.eye, atol=1e-12)
    np.testing.assert_allclose(v.look_at, MODEL_VIEW.look_at, atol=1e-12)
    orbit.orbit(40.0, -25.0)
    fly = camera_from_view("fly", orbit.view(MODEL_VIEW), 5.0)
    back = camera_from_view("orbit", fly.view(MODEL_VIEW), 5.0)
    np.testing.assert_allclose(back.view(MODEL_VIEW).eye, orbit.eye(), atol=1e-9)
    np.testing.assert_allclose(back.target, orbit.target, atol=1e-9)
    with pytest.raises(ValueError, match="camera mode"):
        camera_from_view("walk", MODEL_VIEW)


def test_a_drag_orbits_around_the_target_at_a_constant_distance():
    from app.viewer.camera import MAX_PITCH, OrbitCamera

    cam = OrbitCamera.from_view(MODEL_VIEW, 5.0)
    target, distance = cam.target.copy(), np.linalg.norm(MODEL_VIEW.eye - MODEL_VIEW.look_at)
    right, eye = cam.right(), cam.eye()
    assert cam.orbit(30.0, 0.0)  # a drag to the right: the eye goes left, the model turns right
    assert (cam.eye() - eye) @ right < 0
    np.testing.assert_array_equal(cam.target, target)
    assert np.linalg.norm(cam.eye() - target) == pytest.approx(distance, rel=1e-12)
    height = cam.eye()[1]
    assert cam.orbit(0.0, 20.0)  # a drag down: the eye rises (looks down on the model)
    assert cam.eye()[1] > height
    assert cam.orbit(0.0, 1e6) and cam.pitch == pytest.approx(-MAX_PITCH)  # never over the pole
    camera_basis(cam.view(MODEL_VIEW))
    assert not cam.orbit(0.0, 0.0) and not cam.orbit(float("nan"), 1.0)
    # the view always looks at the target
    v = cam.view(MODEL_VIEW)
    np.testing.assert_allclose(v.look_at, target)


def test_the_wheel_dollies_towards_the_target_and_never_through_it():
    from app.viewer.camera import DOLLY_FACTOR, MIN_DISTANCE_FRACTION, OrbitCamera

    cam = OrbitCamera.from_view(MODEL_VIEW, 5.0)
    d0, direction = cam.distance, cam.forward()
    assert cam.dolly(2.0)
    assert cam.distance == pytest.approx(d0 / DOLLY_FACTOR ** 2)
    np.testing.assert_allclose(cam.forward(), direction, atol=1e-12)  # along the same line of sight
    cam.dolly(1e4)
    assert cam.distance == pytest.approx(MIN_DISTANCE_FRACTION * 5.0) and not cam.dolly(1.0)
    assert not cam.dolly(float("nan")) and not cam.dolly(0.0)


def test_pan_and_keys_carry_target_and_eye_together():
    from app.viewer.camera import OrbitCamera

    cam = OrbitCamera.from_view(MODEL_VIEW, 5.0)
    eye, target = cam.eye(), cam.target.copy()
    assert cam.pan(10.0, -5.0)
    step = cam.target - target
    np.testing.assert_allclose(cam.eye() - eye, step, atol=1e-12)
    assert abs(step @ cam.forward()) < 1e-12 and np.linalg.norm(step) > 0  # in the image plane
    eye, target = cam.eye(), cam.target.copy()
    assert cam.move({"W"}, 0.2)
    np.testing.assert_allclose(cam.eye() - eye, cam.target - target, atol=1e-12)
    assert np.linalg.norm(cam.target - target) == pytest.approx(0.2 * cam.speed)
