"""The ``fvitgrasp`` console script: one parser, one subcommand per module.

Each subcommand lives in ``fvitgrasp.cli.<name>`` and exposes ``register(subparsers)``,
which adds its parser and sets ``func`` to a handler taking the parsed namespace and
returning an exit code. Heavy imports (torch, pydrake) happen inside the handlers so that
``fvitgrasp --help`` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fvitgrasp import __version__

SUBCOMMAND_MODULES = ("dataset", "train", "evaluate", "predict", "benchmark", "simulate")


class UserError(Exception):
    """An error the user can act on: printed as one line, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fvitgrasp",
        description="Fast grasp detection from one RGB image (LITv2 / HiLo attention) "
        "and simulated bin picking in Drake.",
    )
    parser.add_argument("--version", action="version", version=f"fvitgrasp {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(f"fvitgrasp.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"fvitgrasp.cli.{name}":
                continue  # subcommand not built yet
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UserError, FileNotFoundError, ValueError) as exc:
        print(f"fvitgrasp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fvitgrasp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
