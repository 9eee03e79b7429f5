"""``sgn configs``: list the packaged configs; ``sgn configs show NAME`` prints one,
``sgn configs path NAME`` says where it is (see :mod:`sgn.configs`)."""

from __future__ import annotations

import argparse

from sgn.errors import SGNUserError
from sgn.configs import describe, packaged_config_path, packaged_config_text, packaged_configs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", nargs="?", default="list", choices=["list", "show", "path"],
                        help="list (default): the packaged configs; show NAME: print one; path NAME: its file")
    parser.add_argument("name", nargs="?", default=None, help="config name for show / path")


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        if args.name is not None:
            raise SGNUserError(f"unexpected argument {args.name!r} (did you mean `sgn configs show {args.name}`?)")
        names = packaged_configs()
        width = max(len(n) for n in names)
        for n in names:
            print(f"{n:<{width}}  {describe(n)}".rstrip())
        print("\nuse one with --config NAME; `sgn configs show NAME` prints it")
        return 0
    if args.name is None:
        raise SGNUserError(f"`sgn configs {args.action}` needs a config name; "
                           f"choose from {', '.join(packaged_configs())}")
    if args.action == "show":
        print(packaged_config_text(args.name), end="")
    else:
        print(packaged_config_path(args.name))
    return 0
