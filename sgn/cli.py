"""The ``sgn`` command.

Each subcommand lives in the package it belongs to, as a module exposing
``add_arguments(parser: argparse.ArgumentParser) -> None`` and
``run(args: argparse.Namespace) -> int``. Modules are imported only when their
subcommand runs, so ``sgn --help`` stays fast and one broken optional dependency
does not take the whole command down.

Errors a user can fix (bad paths, bad configs, bad files, full or read-only disks) are
raised as ``SGNUserError`` (``sgn.errors``; its ``InputError`` for bad files and values) or
``OSError`` and printed as one line, ``sgn <command>: error: <file>: <what>``, also when they
were raised inside a data-loader worker process. Any other exception is a bug: its traceback
is printed, with a line asking to report it. The global options ``-v`` / ``--verbose`` (debug
logging) and ``--debug`` (the traceback of a user error too) come before the command.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import traceback
from typing import Sequence

from sgn.errors import SGNUserError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("sgn.engine.demo", "synthetic data -> train sgn_tiny -> evaluate -> predictions and renders"),
    "train": ("sgn.engine.train", "train a model from a config"),
    "eval": ("sgn.engine.evaluate", "SSC metrics of a checkpoint, or of .label predictions on disk"),
    "predict": ("sgn.engine.predict", "predict a split (benchmark .label files) or your own camera's images (--images)"),
    "render": ("sgn.engine.render.command", "render voxel volumes (.label / .npy): PNG, 3D viewer (HTML), PLY mesh, video"),
    "export": ("sgn.engine.export", "a trained model as an AOTInductor package (.pt2) for deployment"),
    "bench": ("sgn.engine.bench", "efficiency report of a config: parameters, FLOPs, latency per stage, memory"),
    "configs": ("sgn.engine.configs", "list the packaged configs; `show NAME` prints one"),
    "verify-data": ("sgn.data.commands.verify", "check a dataset tree before training: what is missing or broken, and the fix"),
    "make-synthetic": ("sgn.data.commands.make_synthetic", "write a synthetic dataset (SemanticKITTI layout, or NYUv2 rooms)"),
    "prepare-labels": ("sgn.data.commands.prepare_labels", "write the preprocessed *_1_1.npy / *_1_2.npy labels"),
    "class-weights": ("sgn.data.commands.class_weights", "per-class voxel counts of a split's labels and their CE weights"),
    "depth": ("sgn.data.commands.depth", "stereo depth maps and pseudo-lidar point clouds"),
    "convert-checkpoint": ("sgn.models.convert", "convert a reference-implementation checkpoint"),
}
# Commands whose module raises ValueError for its input files (rather than sgn.errors.InputError):
# the error types that count as the user's for that command alone.
VALUE_ERRORS_OF = {"convert-checkpoint": (ValueError,)}
GLOBAL_OPTIONS = ("-v", "--verbose", "--debug")


def version() -> str:
    """The package's version (``sgn.__version__``, which the wheel's metadata is built from)."""
    from sgn import __version__

    return __version__


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(prog="sgn", description="Sparse Guidance Network for semantic scene completion")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="debug logging and full tracebacks (before the command: sgn -v train ...)")
    parser.add_argument("--debug", action="store_true", help="full tracebacks instead of one-line errors "
                        "(before the command)")
    parser.add_argument("--version", action="version", version=f"sgn {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser, sub


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, _ = build_parser()
    # The global options, then the command name; the command's module defines the rest.
    n = 0
    while n < len(argv) and argv[n] in GLOBAL_OPTIONS + ("--version", "-h", "--help"):
        if argv[n] == "--version":
            print(f"sgn {version()}")
            return 0
        if argv[n] in ("-h", "--help"):
            parser.print_help()
            return 0
        n += 1
    verbose = any(a in ("-v", "--verbose") for a in argv[:n])
    debug = verbose or "--debug" in argv[:n]
    rest = argv[n:]
    if not rest:
        parser.print_help()
        return 0
    if rest[0] not in COMMANDS:
        parser.print_usage(sys.stderr)
        what = "option" if rest[0].startswith("-") else "command"
        print(f"sgn: error: unknown {what} {rest[0]!r}; choose a command from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    name = rest[0]
    misplaced = next((a for a in rest[1:] if a in GLOBAL_OPTIONS), None)
    if misplaced:
        print(f"sgn {name}: error: {misplaced} is a global option: put it before the command "
              f"(sgn {misplaced} {name} ...)", file=sys.stderr)
        return 2
    module_name, help_text = COMMANDS[name]
    # sgn's own INFO lines; other libraries' only from WARNING on (matplotlib's font cache notice,
    # say), everything with -v
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("sgn").setLevel(logging.DEBUG if verbose else logging.INFO)
    from sgn.malloc import keep_freed_memory

    keep_freed_memory()  # the CPU's memory-bound stages, 2-6x (sgn/malloc.py); SGN_CPU_MALLOC=system: off
    module = importlib.import_module(module_name)
    sub = CommandParser(prog=f"sgn {name}", description=help_text)
    module.add_arguments(sub)
    unknown = sub.unknown_option(rest[1:])
    if unknown:
        print(f"sgn {name}: error: {unknown}", file=sys.stderr)
        return 2
    args = sub.parse_args(rest[1:])
    args.verbose = verbose
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt as exc:
        # a command may say where it stopped and how to go on (train: the checkpoint, --resume)
        detail = str(exc.args[0]) if exc.args else "interrupted"
        print(f"sgn {name}: {detail}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`sgn configs | head`): end quietly, as shell tools do on SIGPIPE.
        # Point stdout at /dev/null so the interpreter's final flush cannot raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as exc:
        if debug:
            raise
        if not is_user_error(exc, name):
            traceback.print_exc()
            print(f"sgn {name}: unexpected {type(exc).__name__}: this is a bug in sgn; please report it with the "
                  "traceback above and the command that gave it", file=sys.stderr)
            return 1
        print(f"sgn {name}: error: {user_message(exc)}", file=sys.stderr)
        return 1


class CommandParser(argparse.ArgumentParser):
    """A command's parser that knows its option strings, so that a misspelt option is one line
    with the closest one ("did you mean"), found before argparse would report a required option
    as missing or print its usage."""

    def __init__(self, *args, **kwargs) -> None:
        self.option_names: list[str] = []
        self.shown_options: list[str] = []  # the ones to suggest (not the hidden old spellings)
        super().__init__(*args, **kwargs)  # adds -h / --help

    def _record(self, action: argparse.Action) -> argparse.Action:
        self.option_names.extend(action.option_strings)
        if action.help != argparse.SUPPRESS:
            self.shown_options.extend(action.option_strings)
        return action

    def add_argument(self, *args, **kwargs) -> argparse.Action:
        return self._record(super().add_argument(*args, **kwargs))

    def add_argument_group(self, *args, **kwargs):
        return self._recording(super().add_argument_group(*args, **kwargs))

    def add_mutually_exclusive_group(self, **kwargs):
        return self._recording(super().add_mutually_exclusive_group(**kwargs))

    def _recording(self, group):
        add = group.add_argument
        group.add_argument = lambda *args, **kwargs: self._record(add(*args, **kwargs))
        return group

    def unknown_option(self, argv: Sequence[str]) -> str | None:
        """The error for the first ``--option`` of ``argv`` the command does not have (argparse's
        unambiguous abbreviations count as known), or None."""
        import difflib

        for token in argv:
            if token == "--":  # the rest are positional
                return None
            if not token.startswith("--"):
                continue
            option = token.split("=", 1)[0]
            if option in self.option_names or (self.allow_abbrev and any(o.startswith(option)
                                                                        for o in self.option_names)):
                continue
            close = difflib.get_close_matches(option, self.shown_options, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]}?" if close else f"{self.prog} --help lists the options"
            return f"unknown option {option}; {hint}"
        return None


USER_ERRORS = (SGNUserError, OSError)


def is_user_error(exc: BaseException, command: str = "") -> bool:
    """Whether ``exc`` is the user's to fix (printed as one line) rather than a bug."""
    return isinstance(exc, USER_ERRORS + VALUE_ERRORS_OF.get(command, ()))


def user_message(exc: BaseException) -> str:
    """One line for a user error: its own first line (the one a data-loader worker raised, for
    errors re-raised by the loader), ``<file>: <reason>`` for an OSError."""
    text = str(exc)
    if text.startswith("Caught ") and "Original Traceback" in text:
        from sgn.errors import worker_error_message

        text = worker_error_message(text, type(exc).__name__) or text
    if isinstance(exc, OSError) and getattr(exc, "filename", None) is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
        if getattr(exc, "filename2", None) is not None:
            text += f" (-> {exc.filename2})"
    lines = text.strip().splitlines()
    return lines[0] if lines else type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
