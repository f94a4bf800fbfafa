"""Entry point of the ``hil`` command.

Subcommands are the modules of this package that define ``add_subparser(subparsers)``; the
module sets ``func`` on its parser. Errors of hil's own tree print as one line unless --debug.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

import hil
import hil.cli
from hil.errors import HilError

NOT_SUBCOMMANDS = frozenset({"main", "common"})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description=hil.__doc__.splitlines()[0] if hil.__doc__ else None)
    parser.add_argument("--version", action="version", version=f"hil {hil.__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(hil.cli.__path__), key=lambda m: m.name):
        if info.name in NOT_SUBCOMMANDS:
            continue
        module = importlib.import_module(f"hil.cli.{info.name}")
        if hasattr(module, "add_subparser"):
            module.add_subparser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * args.verbose
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        result = args.func(args)
    except (HilError, OSError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
