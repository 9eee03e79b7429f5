"""The ``sgn`` command.

Each subcommand lives in the package it belongs to, as a module exposing
``add_arguments(parser: argparse.ArgumentParser) -> None`` and
``run(args: argparse.Namespace) -> int``. Modules are imported only when their
subcommand runs, so ``sgn --help`` stays fast and one broken optional dependency
does not take the whole command down.

Errors a user can fix (bad paths, bad configs, bad files) are raised as
``SGNUserError`` / ``ValueError`` / ``FileNotFoundError`` and printed as one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("sgn.engine.demo", "synthetic data -> train sgn_tiny -> evaluate -> predictions and renders"),
    "train": ("sgn.engine.train", "train a model from a config"),
    "eval": ("sgn.engine.evaluate", "SSC metrics of a checkpoint, or of .label predictions on disk"),
    "predict": ("sgn.engine.predict", "write benchmark .label files (and optional renders)"),
    "render": ("sgn.engine.render", "render a voxel volume (.label / .npy) to a PNG"),
    "make-synthetic": ("sgn.data.commands.make_synthetic", "write a synthetic dataset in the SemanticKITTI layout"),
    "prepare-labels": ("sgn.data.commands.prepare_labels", "write the preprocessed *_1_1.npy / *_1_2.npy labels"),
    "depth": ("sgn.data.commands.depth", "stereo depth maps and pseudo-lidar point clouds"),
    "convert-checkpoint": ("sgn.models.convert", "convert a reference-implementation checkpoint"),
}


class SGNUserError(Exception):
    """An error caused by the user's input; printed as one line, no traceback."""


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(prog="sgn", description="Sparse Guidance Network for semantic scene completion")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging and full tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser, sub


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, _ = build_parser()
    # Parse only the command name first; the subcommand's module defines the rest.
    verbose = "-v" in argv or "--verbose" in argv
    rest = [a for a in argv if a not in ("-v", "--verbose")]
    if not rest or rest[0] in ("-h", "--help") or rest[0] not in COMMANDS:
        if rest and rest[0] not in ("-h", "--help"):
            parser.print_usage(sys.stderr)
            print(f"sgn: error: unknown command {rest[0]!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name = rest[0]
    module_name, help_text = COMMANDS[name]
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    module = importlib.import_module(module_name)
    sub = argparse.ArgumentParser(prog=f"sgn {name}", description=help_text)
    module.add_arguments(sub)
    args = sub.parse_args(rest[1:])
    args.verbose = verbose
    try:
        return int(module.run(args) or 0)
    except (SGNUserError, ValueError, FileNotFoundError, KeyError, RuntimeError) as exc:
        if verbose:
            raise
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"sgn {name}: error: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"sgn {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
