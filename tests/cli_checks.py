"""Checks of what the command line leaves behind: a user error is exit status 2 and one line on
stderr naming the problem, never a traceback; "nothing changed" compares the files of a folder."""
from __future__ import annotations

from pathlib import Path


def one_line_error(capsys) -> str:
    """The stderr captured so far, checked to be one line with no traceback."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err, err
    return err


def pic_refuses(capsys, argv, *fragments) -> str:
    """Run ``pic argv``: exit status 2 and :func:`one_line_error` holding every fragment; returns it."""
    from app.cli import main

    assert main(argv) == 2
    err = one_line_error(capsys)
    for fragment in fragments:
        assert fragment in err, err
    return err


def file_tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (its path relative to it, with /) with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
