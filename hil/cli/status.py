"""``hil status [NAME]``: every node's state, faults, sample counters, overruns, the bus load, and per timed
node its loop figures (period, late/missed samples, loop time p99/max)."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("status", help="the state of a running system", description=__doc__)
    parser.add_argument("name", nargs="?", help="system name (default: the only one running, else scara)")
    parser.add_argument("--system", metavar="SYSTEM", help="the same as NAME (the option every command takes)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--probe", type=float, default=0.05, help="wall seconds between the two readings")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.cli.common import system_name
    from hil.host.status import collect, render

    name = system_name(args.name, args.system)
    st = collect(name, probe=args.probe)
    if args.json:
        print(json.dumps(asdict(st), indent=1, default=str))
    else:
        from rich.console import Console

        Console().print(render(st))
    return 1 if st.problems else 0
