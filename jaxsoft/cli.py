"""The `jaxsoft` command: parse arguments, call the library, report. No logic of its own."""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand name -> module in jaxsoft.commands defining `register(subparsers)`.
COMMANDS = ("simulate", "identify", "montecarlo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxsoft",
        description="Simulate, identify and Monte-Carlo planar extensible continuum robot arms.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"jaxsoft.commands.{name}")
        except ModuleNotFoundError as error:
            if error.name != f"jaxsoft.commands.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(args.run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        print(f"jaxsoft {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
