"""The app's own error types, and which exceptions are meant for the user.

Every room of app/ raises these (the CLI, the session, the viewer, the measurements, the
observer); ``app.cli.main`` turns any of :func:`user_errors` into one line and exit status 2.
"""
from __future__ import annotations


class UsageError(ValueError):
    """Bad command-line input detected by the app layer itself."""


class GLUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created (message: one line, with the fix)."""


def user_errors() -> tuple[type[BaseException], ...]:
    """Exception types whose message is meant for the user (one line, exit 2)."""
    from metric.errors import MetricInputError
    from tracer.errors import SceneError

    return (UsageError, GLUnavailable, SceneError, MetricInputError)
