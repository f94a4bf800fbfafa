"""``hil monitor [SYSTEM]``: a live view of a running system (docs/host.md, "Monitor").

Per axis setpoint, position, error, D/A, the drive's CiA 402 state, faults, samples, overruns; per
node process, restarts, late and missed samples, NMT state and heartbeat age; the bus clock,
emulated/wall ratio, frames/s and load; every identifier with its last frame decoded with the
generated DBC. When the system stops the screen says so in one line and waits for it to come back;
q quits. --json prints one JSON object per refresh instead (for plotting tools).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

DEFAULT_INTERVAL = 0.5  # wall s between refreshes


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("monitor", help="a live view of a running system", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", nargs="?", metavar="SYSTEM",
                        help="system name (default: the only one running, else scara)")
    parser.add_argument("--system", metavar="SYSTEM", help="the same as SYSTEM (the option every command takes)")
    parser.add_argument("--interval", type=float, default=DEFAULT_INTERVAL,
                        help=f"wall seconds between refreshes (default {DEFAULT_INTERVAL:g})")
    parser.add_argument("--json", action="store_true", help="print one JSON object per refresh instead of the screen")
    parser.add_argument("--count", type=int, default=0, metavar="N",
                        help="with --json: stop after N refreshes (default 0: until Ctrl-C)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.cli.common import system_name
    from hil.errors import ConfigError
    from hil.monitor.model import Monitor

    if not (math.isfinite(args.interval) and args.interval > 0):
        raise ConfigError(f"--interval must be a finite number of seconds > 0, got {args.interval:g}")
    if args.count < 0:
        raise ConfigError(f"--count must be >= 0, got {args.count}")
    monitor = Monitor(system_name(args.name, args.system))
    if args.json:
        try:
            n = 0
            while True:
                print(json.dumps(monitor.sample().to_json()), flush=True)
                n += 1
                if args.count and n >= args.count:
                    return 0
                time.sleep(args.interval)
        finally:
            monitor.close()
    from hil.monitor.app import MonitorApp

    MonitorApp(monitor, args.interval).run()
    return 0
