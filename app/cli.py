"""The `pic` console script: discovers subcommands in ``app.commands``."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import commands


class UsageError(ValueError):
    """Bad command-line input detected by the app layer itself."""


def user_errors() -> tuple[type[BaseException], ...]:
    """Exception types whose message is meant for the user (one line, exit 2)."""
    types: list[type[BaseException]] = [UsageError]
    for mod, name in (("tracer.errors", "SceneError"), ("metric.errors", "MetricInputError")):
        try:
            types.append(getattr(importlib.import_module(mod), name))
        except (ImportError, AttributeError):
            pass
    return tuple(types)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pic", description="Perceptual component renderer.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except user_errors() as exc:
        print(f"pic {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pic {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
