"""Shared fixtures.

GL: one headless EGL context for the whole session, created here only (as
moderngl's own tests do). Tests take ``ctx``, which checks that no GL error is
pending before and after each test. Without EGL the GL tests skip with the
reason, or fail when PIC_REQUIRE_GL=1 (CI sets it, so a missing package is
never mistaken for a pass).
"""
from __future__ import annotations

import os

import pytest


def gl_required() -> bool:
    return os.environ.get("PIC_REQUIRE_GL", "") == "1"


@pytest.fixture(scope="session")
def gl_context():
    """The session's moderngl standalone EGL context (OpenGL >= 3.3 core)."""
    from app.viewer.composite import create_headless_context
    from app.errors import GLUnavailable

    try:
        context = create_headless_context()
    except GLUnavailable as exc:
        if gl_required():
            pytest.fail(f"PIC_REQUIRE_GL=1 but {exc}", pytrace=False)
        pytest.skip(f"{exc} (set PIC_REQUIRE_GL=1 to fail instead of skipping)")
    yield context
    context.release()


@pytest.fixture
def ctx(gl_context):
    """The session's GL context, with no GL error pending before or after the test."""
    error = gl_context.error
    assert error == "GL_NO_ERROR", f"GL error pending before the test: {error}"
    yield gl_context
    error = gl_context.error
    assert error == "GL_NO_ERROR", f"the test left a GL error: {error}"


# ---------------------------------------------------------------- a real window (Xvfb)

def _skip_or_fail(reason: str):
    if gl_required():
        pytest.fail(f"PIC_REQUIRE_GL=1 but {reason}", pytrace=False)
    pytest.skip(f"{reason} (set PIC_REQUIRE_GL=1 to fail instead of skipping)")


@pytest.fixture(scope="session")
def xvfb_display():
    """DISPLAY of an Xvfb server started for the test session (1280x800x24, no TCP) on a free
    display number (Xvfb picks it: -displayfd), stopped afterwards. WAYLAND_DISPLAY is unset
    meanwhile, so that glfw uses the X server. Skips (or, with PIC_REQUIRE_GL=1, fails) when
    Xvfb is not installed (apt-get install xvfb)."""
    import shutil
    import subprocess

    exe = shutil.which("Xvfb")
    if exe is None:
        _skip_or_fail("Xvfb is not installed (apt-get install xvfb)")
    def die_with_pytest():  # Linux: SIGTERM to Xvfb when this process ends, even by a crash
        try:
            import ctypes
            import signal

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(write_fd), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=die_with_pytest)
    os.close(write_fd)
    number = b""
    try:
        import select

        while not number.endswith(b"\n"):
            ready, _, _ = select.select([read_fd], [], [], 15.0)
            chunk = os.read(read_fd, 64) if ready else b""
            if not chunk:
                break
            number += chunk
    finally:
        os.close(read_fd)
    if not number.strip().isdigit():
        proc.kill()
        proc.wait()
        _skip_or_fail(f"Xvfb did not start (exit status {proc.poll()})")
    display = f":{number.strip().decode()}"
    saved = {k: os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY")}
    os.environ["DISPLAY"] = display
    os.environ.pop("WAYLAND_DISPLAY", None)
    try:
        yield display
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="session")
def gl_display(xvfb_display):
    """The Xvfb display, checked once to give glfw an OpenGL 3.3 core window (else skip, or
    fail with PIC_REQUIRE_GL=1)."""
    from app.errors import GLUnavailable
    from app.viewer.platform import open_window

    try:
        window = open_window(64, 64, "pic test probe", visible=False)
    except GLUnavailable as exc:
        _skip_or_fail(f"no OpenGL 3.3 window on {xvfb_display}: {exc}")
    import glfw

    glfw.destroy_window(window)
    glfw.terminate()
    return xvfb_display
