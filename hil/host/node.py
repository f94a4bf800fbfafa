"""Run one ``hil`` subcommand as a system node without loading every other subcommand.

    python -m hil.host.node drive --axis 1 --can hil:scara,timed=true
    python -m hil.host.node plant --model scara --rotor-inertia 6e-5,6e-5,6e-5,6e-5 --can ...

``hil up`` starts each node this way: the arguments are exactly those of ``hil SUBCOMMAND ...``
(the same module's ``add_subparser``), but only that subcommand's module is imported, so a drive
or the bus does not pay for importing the firmware models and scipy (``hil --help`` imports every
subcommand: about 2 s of CPU per process on the development machine, times ten processes).

**Real-time scheduling** (hil.realtime) in paced mode: the timed nodes (``sync``, ``drive``,
``card``, ``plant``) apply it themselves once their bus tells them the time mode; the bus server
``bus serve --mode paced`` gets it here, before it starts. ``--no-realtime`` before the subcommand
(or ``HIL_REALTIME=0``) turns it off for the node, whatever the subcommand.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from hil import realtime
from hil.errors import HilError


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    words = [a for a in argv if not a.startswith("-")]  # the node's own flags take no value
    if not words:
        print("usage: python -m hil.host.node [--no-realtime] SUBCOMMAND [ARGS...]", file=sys.stderr)
        return 2
    module = importlib.import_module(f"hil.cli.{words[0]}")
    parser = argparse.ArgumentParser(prog="hil")
    parser.add_argument("--debug", action="store_true")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    parser.add_argument("--no-realtime", dest="node_no_realtime", action="store_true",
                        help=f"no real-time scheduling for this node (sets {realtime.ENV}=0)")
    sub = parser.add_subparsers(metavar="COMMAND", required=True)
    module.add_subparser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if args.node_no_realtime:
        os.environ[realtime.ENV] = "0"  # the subcommand's own apply_realtime() then does nothing
    if words[:2] == ["bus", "serve"] and getattr(args, "mode", None) == "paced":
        realtime.apply_realtime(realtime.Role.BUS)  # the wire of a paced system: its latency adds to every frame
    try:
        return int(args.func(args) or 0)
    except (HilError, OSError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
