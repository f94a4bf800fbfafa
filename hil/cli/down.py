"""``hil down [NAME ...]``: stop systems and remove their sockets and memory files (idempotent).

Without a name every system of the run directory is stopped (or the default one's leftovers
removed). The supervisor is asked to stop (cards, drives, plant, then the bus); if it is gone,
the processes its state file lists are terminated directly.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("down", help="stop systems started by hil up", description=__doc__)
    parser.add_argument("names", nargs="*", metavar="NAME", help="system names (default: all running)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.host.launcher import down, running_systems
    from hil.host.system import DEFAULT_PROFILE

    names = args.names or running_systems() or [DEFAULT_PROFILE]
    for name in names:
        done = down(name)
        print(f"{name}: " + ("; ".join(done) if done else "nothing running"))
    return 0
