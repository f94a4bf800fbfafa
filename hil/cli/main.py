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
import tomllib
from collections.abc import Sequence

import hil
import hil.cli
from hil.errors import HilError

NOT_SUBCOMMANDS = frozenset({"main", "common"})


def subcommand_names() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(hil.cli.__path__) if m.name not in NOT_SUBCOMMANDS)


def plain(text: str | None) -> str | None:
    """A module docstring as help text: without its reST markup (````code````)."""
    return None if text is None else text.replace("``", "")


def _says_default(action: argparse.Action) -> None:
    """An option's help names its default (argparse fills in %(default)s) unless it says it already."""
    default = action.default
    if (not action.option_strings or action.help == argparse.SUPPRESS or default is None or default is False
            or default == argparse.SUPPRESS or default == [] or isinstance(action, argparse._CountAction)
            or "default" in (action.help or "")):
        return
    action.help = f"{action.help} (default %(default)s)" if action.help else "default %(default)s"


def _plain_help(parser: argparse.ArgumentParser) -> None:
    """Every (sub)command's description without reST markup (the docstrings serve the API docs too), every
    option's help with its default."""
    parser.description = plain(parser.description)
    for action in parser._actions:
        action.help = plain(action.help) if isinstance(action.help, str) else action.help
        _says_default(action)
        if isinstance(action, argparse._SubParsersAction):
            for sub in set(action.choices.values()):
                _plain_help(sub)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``only``, just that subcommand's module is imported (a node process then
    does not pay for importing every other subcommand's dependencies)."""
    parser = argparse.ArgumentParser(prog="hil", description=hil.__doc__.splitlines()[0] if hil.__doc__ else None)
    parser.add_argument("--version", action="version", version=f"hil {hil.__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    for name in [only] if only else subcommand_names():
        module = importlib.import_module(f"hil.cli.{name}")
        if hasattr(module, "add_subparser"):
            module.add_subparser(subparsers)
    _plain_help(parser)
    return parser


def _named_subcommand(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line, if it is one (else the full parser is built)."""
    words = [a for a in argv if not a.startswith("-")]
    if not words or "-h" in argv[: argv.index(words[0])] or "--help" in argv[: argv.index(words[0])]:
        return None
    return words[0] if words[0] in subcommand_names() else None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_named_subcommand(argv))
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
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, SyntaxError) as exc:  # a file a command read: not valid
        if args.debug:
            raise
        print(f"error: {type(exc).__name__}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
