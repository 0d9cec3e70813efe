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
    from app.composite import GLUnavailable, create_headless_context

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
