"""The viewer's cameras: pure math on a :class:`tracer.scene.View`, no window needed.

:class:`FlyCamera` (rooms): orientation is yaw and pitch about the view's own up vector (the
world up; the camera never rolls). Moving is frame-rate independent: a held key moves
``speed * dt`` per frame, so one second of holding moves ``speed`` scene units whatever the
frame rate. Looking is in radians per pixel of mouse drag (a drag is already frame-rate
independent). Keys (names as :data:`MOVES` spells them): W/S forward/back along the view
direction, A/D left/right, E/Q up/down along the world up. The scroll wheel multiplies the
speed by :data:`SCROLL_FACTOR` per step.

:class:`OrbitCamera` (a model), as Blender's viewport orbits: the eye stays on a sphere
around a target; a drag turns it about the target (right: the model turns right; down: the
eye rises, never over the pole), a right-button drag pans target and eye together in the
image plane, the wheel dollies towards the target (:data:`DOLLY_FACTOR` per step, never
through it), and the movement keys carry target and eye together like the fly camera's.

Both cameras are made from a View and give one back, so switching between them keeps the
picture: the orbit's target is the fly camera's look-at point, and the other way round.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MOVES = {  # key -> (axis, sign); axes: forward, right, up
    "W": ("forward", 1.0), "S": ("forward", -1.0),
    "D": ("right", 1.0), "A": ("right", -1.0),
    "E": ("up", 1.0), "Q": ("up", -1.0),
}
SCROLL_FACTOR = 1.25
MIN_SPEED_FRACTION, MAX_SPEED_FRACTION = 1e-3, 10.0  # of the scene's size, per second
DEFAULT_SPEED_FRACTION = 0.25  # scene sizes per second
MAX_PITCH = math.radians(89.0)
LOOK_RADIANS_PER_PIXEL = 0.004
MAX_STEP_SECONDS = 0.25  # a longer frame (a stall) moves as if it took this long
ORBIT_RADIANS_PER_PIXEL = 0.006
DOLLY_FACTOR = 1.15  # the distance to the target shrinks by this per scroll step up
MIN_DISTANCE_FRACTION, MAX_DISTANCE_FRACTION = 1e-3, 50.0  # of the scene's size
PAN_PER_PIXEL = 0.0015  # of the distance to the target, per pixel of drag
CAMERA_MODES = ("orbit", "fly")


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n <= 0.0:
        raise ValueError(f"cannot normalise {v}")
    return v / n


def scene_size(scene) -> float:
    """Diagonal of the scene's finite triangle corners (1 for an empty or degenerate scene)."""
    v = np.asarray(scene.tri_vertices, np.float64).reshape(-1, 3)
    v = v[np.all(np.isfinite(v), axis=1)]
    if v.size == 0:
        return 1.0
    d = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    return d if math.isfinite(d) and d > 0.0 else 1.0


def framing_view(scene, width: int = 512, height: int = 512):
    """A view of the whole scene for a mesh that comes without views: the shared
    ``tracer.framing.auto_view`` (the view ``auto`` every command uses)."""
    from tracer.framing import auto_view

    return auto_view(scene, width, height)


@dataclass
class FlyCamera:
    """Eye, yaw and pitch about ``up``; ``focus`` is the look-at distance kept from the view.

    ``axis_a`` / ``axis_b`` span the horizontal plane: yaw 0 looks along ``axis_a``, and
    yaw grows towards ``axis_b`` (the initial right vector), so a drag to the right turns
    right.
    """

    eye: np.ndarray  # (3,) float64
    yaw: float
    pitch: float
    up: np.ndarray  # (3,) unit world up
    axis_a: np.ndarray  # (3,) unit, horizontal
    axis_b: np.ndarray  # (3,) unit, horizontal, = axis_a x up
    focus: float
    fov_deg: float
    speed: float  # scene units per second
    size: float = 1.0  # the scene's size (speed limits)

    @classmethod
    def from_view(cls, view, size: float = 1.0, speed: float | None = None) -> "FlyCamera":
        eye = np.asarray(view.eye, np.float64).copy()
        up = _unit(view.up)
        offset = np.asarray(view.look_at, np.float64) - eye
        focus = float(np.linalg.norm(offset))
        forward = _unit(offset)
        horizontal = forward - float(forward @ up) * up
        if float(np.linalg.norm(horizontal)) < 1e-9:  # looking straight along up: any horizontal
            trial = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
            horizontal = trial - float(trial @ up) * up
        axis_a = _unit(horizontal)
        axis_b = _unit(np.cross(axis_a, up))
        pitch = math.asin(max(-1.0, min(1.0, float(forward @ up))))
        size = float(size) if math.isfinite(size) and size > 0 else 1.0
        cam = cls(eye, 0.0, pitch, up, axis_a, axis_b, focus, float(view.fov_deg),
                  DEFAULT_SPEED_FRACTION * size if speed is None else float(speed), size)
        cam.pitch = max(-MAX_PITCH, min(MAX_PITCH, cam.pitch))
        return cam

    # -- basis
    def forward(self) -> np.ndarray:
        cp = math.cos(self.pitch)
        return (cp * math.cos(self.yaw) * self.axis_a + cp * math.sin(self.yaw) * self.axis_b
                + math.sin(self.pitch) * self.up)

    def right(self) -> np.ndarray:
        return math.cos(self.yaw) * self.axis_b - math.sin(self.yaw) * self.axis_a

    def view(self, base, width: int | None = None, height: int | None = None):
        """The camera as a View named like ``base`` (resolution ``width`` x ``height``,
        default the base's)."""
        from tracer.scene import View

        return View(base.name, self.eye.copy(), self.eye + self.focus * self.forward(), self.up.copy(),
                    self.fov_deg, int(width or base.width), int(height or base.height))

    # -- input
    def move(self, held, dt: float) -> bool:
        """Move for ``dt`` seconds with the keys ``held`` (names of :data:`MOVES`); True if the
        eye moved. Opposite keys cancel."""
        dt = min(max(float(dt), 0.0), MAX_STEP_SECONDS) if math.isfinite(dt) else 0.0
        amount = {"forward": 0.0, "right": 0.0, "up": 0.0}
        for key in held:
            if key in MOVES:
                axis, sign = MOVES[key]
                amount[axis] += sign
        if dt <= 0.0 or not any(amount.values()):
            return False
        step = (amount["forward"] * self.forward() + amount["right"] * self.right()
                + amount["up"] * self.up)
        self.eye = self.eye + (self.speed * dt) * step
        return True

    def look(self, dx: float, dy: float) -> bool:
        """Turn by a mouse drag of (dx, dy) pixels (x right, y down); True if it turned."""
        if not (math.isfinite(dx) and math.isfinite(dy)) or (dx == 0.0 and dy == 0.0):
            return False
        self.yaw = (self.yaw + LOOK_RADIANS_PER_PIXEL * dx) % (2.0 * math.pi)
        self.pitch = max(-MAX_PITCH, min(MAX_PITCH, self.pitch - LOOK_RADIANS_PER_PIXEL * dy))
        return True

    def scroll(self, steps: float) -> float:
        """Change the speed by :data:`SCROLL_FACTOR` per scroll step; returns the new speed."""
        if math.isfinite(steps):
            lo, hi = MIN_SPEED_FRACTION * self.size, MAX_SPEED_FRACTION * self.size
            self.speed = min(max(self.speed * SCROLL_FACTOR ** float(steps), lo), hi)
        return self.speed


@dataclass
class OrbitCamera:
    """The eye at ``distance`` from ``target``, looking at it along the direction that yaw and
    pitch give about ``up`` (the same convention as :class:`FlyCamera`: ``axis_a`` / ``axis_b``
    span the horizontal plane)."""

    target: np.ndarray  # (3,) float64
    distance: float
    yaw: float
    pitch: float
    up: np.ndarray
    axis_a: np.ndarray
    axis_b: np.ndarray
    fov_deg: float
    speed: float  # of the movement keys, scene units per second
    size: float = 1.0

    @classmethod
    def from_view(cls, view, size: float = 1.0, speed: float | None = None) -> "OrbitCamera":
        fly = FlyCamera.from_view(view, size, speed)
        target = np.asarray(view.look_at, np.float64).copy()
        distance = max(fly.focus, MIN_DISTANCE_FRACTION * fly.size)
        return cls(target, distance, fly.yaw, fly.pitch, fly.up, fly.axis_a, fly.axis_b, fly.fov_deg, fly.speed,
                   fly.size)

    def _fly(self) -> FlyCamera:
        return FlyCamera(self.eye(), self.yaw, self.pitch, self.up, self.axis_a, self.axis_b, self.distance,
                         self.fov_deg, self.speed, self.size)

    def forward(self) -> np.ndarray:
        return self._fly().forward()

    def right(self) -> np.ndarray:
        return self._fly().right()

    def eye(self) -> np.ndarray:
        cp = math.cos(self.pitch)
        forward = (cp * math.cos(self.yaw) * self.axis_a + cp * math.sin(self.yaw) * self.axis_b
                   + math.sin(self.pitch) * self.up)
        return self.target - self.distance * forward

    def view(self, base, width: int | None = None, height: int | None = None):
        from tracer.scene import View

        return View(base.name, self.eye(), self.target.copy(), self.up.copy(), self.fov_deg,
                    int(width or base.width), int(height or base.height))

    # -- input
    def orbit(self, dx: float, dy: float) -> bool:
        """Turn about the target by a drag of (dx, dy) pixels (x right, y down); True if it turned."""
        if not (math.isfinite(dx) and math.isfinite(dy)) or (dx == 0.0 and dy == 0.0):
            return False
        self.yaw = (self.yaw + ORBIT_RADIANS_PER_PIXEL * dx) % (2.0 * math.pi)
        self.pitch = max(-MAX_PITCH, min(MAX_PITCH, self.pitch - ORBIT_RADIANS_PER_PIXEL * dy))
        return True

    look = orbit  # a drag: what the fly camera calls looking

    def dolly(self, steps: float) -> bool:
        """Towards the target (steps > 0, the wheel up) or away; True if the distance changed."""
        if not math.isfinite(steps) or steps == 0.0:
            return False
        lo, hi = MIN_DISTANCE_FRACTION * self.size, MAX_DISTANCE_FRACTION * self.size
        steps = min(max(float(steps), -1000.0), 1000.0)  # beyond this the limits hold anyway
        new = min(max(self.distance / DOLLY_FACTOR ** steps, lo), hi)
        changed = new != self.distance
        self.distance = new
        return changed

    def pan(self, dx: float, dy: float) -> bool:
        """Carry target and eye in the image plane with a drag of (dx, dy) pixels."""
        if not (math.isfinite(dx) and math.isfinite(dy)) or (dx == 0.0 and dy == 0.0):
            return False
        fly = self._fly()
        image_up = np.cross(fly.right(), fly.forward())
        self.target = self.target + PAN_PER_PIXEL * self.distance * (-dx * fly.right() + dy * image_up)
        return True

    def move(self, held, dt: float) -> bool:
        """The movement keys carry target and eye together (as the fly camera moves)."""
        fly = self._fly()
        if not fly.move(held, dt):
            return False
        self.target = self.target + (fly.eye - self.eye())
        return True


def camera_from_view(mode: str, view, size: float = 1.0, speed: float | None = None):
    """A camera of ``mode`` (:data:`CAMERA_MODES`) that shows ``view``."""
    if mode == "orbit":
        return OrbitCamera.from_view(view, size, speed)
    if mode == "fly":
        return FlyCamera.from_view(view, size, speed)
    raise ValueError(f"unknown camera mode {mode!r}; expected {' or '.join(CAMERA_MODES)}")
