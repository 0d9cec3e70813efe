"""The `pic` console script: discovers subcommands in ``app.cli.commands``."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from ..errors import user_errors
from ..files.outputs import pic_version
from . import commands


class HelpFormatter(argparse.HelpFormatter):
    """Shows each flag's default (unless it has none or the help text already says it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "default" in text or d is None or d is False or d is argparse.SUPPRESS \
                or not action.option_strings or isinstance(d, list):
            return text
        return f"{text} [default: %(default)s]"


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="pic", description="Perceptual component renderer: renders global illumination "
                    "by light-transport components (D, ID, IG, IS, H) and allocates samples with a "
                    "perceptual metric. `pic COMMAND --help` for each command.")
    parser.add_argument("--version", action="version", version=f"pic {pic_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .scene_args import join_negative_vectors

    parser = build_parser()
    args = parser.parse_args(join_negative_vectors(sys.argv[1:] if argv is None else list(argv)))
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

