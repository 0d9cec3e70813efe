"""Reading the metric's input files: every failure one MetricInputError naming the file."""
from __future__ import annotations

import csv
import io
import json
import tomllib
from pathlib import Path
from typing import Callable

from .errors import MetricInputError


def read_file(path, kind: str, parse: Callable[[str], object]):
    """``parse`` of the UTF-8 text of ``path``, a ``kind`` file ("JSON", "TOML", "CSV").  A
    missing file, a folder, an unreadable or undecodable file and a parse error are each a
    one-line :class:`MetricInputError` that names the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MetricInputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise MetricInputError(f"{path}: is a directory, not a {kind} file") from None
    except OSError as exc:
        raise MetricInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise MetricInputError(f"{path}: not valid {kind}: {exc}") from None
    try:
        return parse(text)
    except (ValueError, csv.Error) as exc:  # JSONDecodeError and TOMLDecodeError are ValueErrors
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MetricInputError(f"{path}: not valid {kind}: {first}") from None


def read_json(path):
    return read_file(path, "JSON", json.loads)


def read_toml(path) -> dict:
    return read_file(path, "TOML", tomllib.loads)


def read_csv_rows(path) -> list[list[str]]:
    return read_file(path, "CSV", lambda text: list(csv.reader(io.StringIO(text, newline=""), strict=True)))
