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

SUBCOMMAND_MODULES = ("dataset", "train", "evaluate", "predict", "benchmark", "simulate", "compare")


EXAMPLES = """\
examples:
  fvitgrasp dataset stats CORNELL_ROOT
  fvitgrasp dataset show CORNELL_ROOT --index 3 --out scene.png
  fvitgrasp train --dataset CORNELL_ROOT --model fvit_grasp_s --out runs/s
  fvitgrasp evaluate runs/s/best.safetensors --dataset CORNELL_ROOT --out report.json
  fvitgrasp predict runs/s/best.safetensors image.png --out prediction.png
  fvitgrasp benchmark --models fvit_grasp_s,resnet50 --device cpu --batch-sizes 1,8
  fvitgrasp simulate --object 006_mustard_bottle --seed 3 --out out/episode
  fvitgrasp simulate --method hybrid --object 006_mustard_bottle --seed 3 --out out/hybrid
  fvitgrasp compare --trials 60 --seed 100 --out out/compare

'fvitgrasp COMMAND --help' describes each command.
"""


class UserError(Exception):
    """An error the user can act on: printed as one line, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fvitgrasp",
        description="Fast grasp detection from one RGB image (LITv2 / HiLo attention) "
        "and simulated bin picking in Drake.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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


def one_line(exc: BaseException) -> str:
    """The message of ``exc``; for an error re-raised from a DataLoader worker (whose message
    embeds the worker's traceback) only the original error's last line: file and cause."""
    text = str(exc)
    marker = "Original Traceback (most recent call last):"
    if marker in text:
        last = [line for line in text.split(marker, 1)[1].splitlines() if line.strip()][-1]
        head, sep, rest = last.partition(": ")
        text = rest if sep and " " not in head else last
    return text


def main(argv: list[str] | None = None) -> int:
    from fvitgrasp.atomic import FolderBusy

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (UserError, FileNotFoundError, ValueError, FolderBusy) as exc:
        print(f"fvitgrasp {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except OSError as exc:  # a disk full, a permission lost mid-run: the path and the cause
        where = f" {exc.filename}:" if exc.filename else ""
        print(f"fvitgrasp {args.command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fvitgrasp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
