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


def system_name(name: str | None, system: str | None) -> str:
    """The running system a command names: NAME or --system (a name, profile or file), else the only one up,
    else the default system."""
    from hil.cli.common import load_named_system
    from hil.errors import ConfigError
    from hil.host.system import DEFAULT_PROFILE, profile_names
    from hil.host.teardown import read_state, running_systems

    if name and system and name != system:
        raise ConfigError(f"give the system once: SYSTEM {name!r} or --system {system!r}")
    given = name or system
    if given is None:
        names = running_systems()
        if len(names) > 1:
            raise ConfigError(f"several systems are up ({', '.join(names)}): name one")
        return names[0] if names else DEFAULT_PROFILE
    if read_state(given) or not (given in profile_names() or given.endswith(".toml") or "/" in given):
        return given  # a system's name: up, or to wait for
    return load_named_system(given).name


def run(args: argparse.Namespace) -> int:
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
