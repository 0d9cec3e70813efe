"""The progressive session's public names, where the README's Python API imports them
(``from app.session import Session, Settings``); they live in :mod:`app.interactive.session`."""
from .interactive.session import Session, SessionError, Settings, Snapshot

__all__ = ["Session", "SessionError", "Settings", "Snapshot"]
