"""``hil down [NAME ...] [--all]``: stop systems and remove their sockets and memory files (idempotent).

Without a name only the default system is stopped: the one ``hil up`` starts without arguments
(the shipped profile ``scara``); the other systems of the run directory are listed, not touched, so
a bare ``hil down`` never stops a system another terminal started under a name of its own (``hil
demo`` runs in a run directory of its own as well). ``--all`` stops every system of the run
directory. The supervisor is asked to stop (cards, drives, plant, then the bus); if it is gone,
the processes its state file lists are terminated directly.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("down", help="stop systems started by hil up", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", metavar="NAME", help="system names (default: the default system)")
    parser.add_argument("--system", action="append", default=[], metavar="NAME",
                        help="the same as NAME (the option every command takes; repeatable)")
    parser.add_argument("--all", action="store_true", help="every system of the run directory")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.bus.spec import DEFAULT_SYSTEM
    from hil.errors import ConfigError
    from hil.host.teardown import down, running_systems

    given = [*args.names, *args.system]
    if args.all and given:
        raise ConfigError("give system names or --all, not both")
    names = running_systems() if args.all else given or [DEFAULT_SYSTEM]
    for name in names:
        done = down(name)
        print(f"{name}: " + ("; ".join(done) if done else "nothing running"))
    if not args.all and not given and (others := [n for n in running_systems() if n not in names]):
        print(f"also up, not stopped: {', '.join(others)} (stop one with: hil down NAME; all with: hil down --all)")
    return 0
