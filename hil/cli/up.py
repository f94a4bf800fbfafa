"""``hil up [SYSTEM]``: start a whole system from its system file and supervise it.

SYSTEM is a path to a .toml file or a shipped profile (scara, the default; uniq). The bus, the
global memory, the plant, and a drive and a card per axis start as their own processes (logs in
the run directory); the axes' algorithms are downloaded; a status table is printed. A detached
supervisor keeps watching: a crashed drive or card is reported and, per the file's restart
policy, restarted and its algorithm downloaded again. Stop with ``hil down``.

``--dry-run`` prints the effective system as TOML (after --name and the profile's resolution, every
default filled in) and starts nothing: ``hil up --dry-run > my.toml``, edit, ``hil up my.toml``.
The shipped profiles: ``hil systems list``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("up", help="start a system from its system file", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("system", nargs="?", help="system file (.toml) or profile name (default: scara)")
    parser.add_argument("--system", dest="system_option", metavar="SYSTEM",
                        help="the same as SYSTEM (the option every command takes)")
    parser.add_argument("--name", help="run it under another name (bus and memory)")
    parser.add_argument("--foreground", action="store_true", help="supervise in this process until Ctrl-C")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the effective system as TOML and start nothing")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.errors import ConfigError
    from hil.host.launcher import Launcher
    from hil.host.processes import log_path, state_path
    from hil.host.status import collect, render
    from hil.host.supervisor import run_supervisor
    from hil.host.system import load_system

    if args.system and args.system_option and args.system != args.system_option:
        raise ConfigError(f"give the system once: SYSTEM {args.system!r} or --system {args.system_option!r}")
    args.system = args.system or args.system_option
    system = load_system(args.system, args.name)
    if args.dry_run:
        from hil.cli.systems import system_toml

        print(system_toml(system), end="")
        return 0
    Launcher(system, with_cards=False).check_not_running()  # a clear error before anything starts
    from rich.console import Console

    from hil.host.traffic import warning

    console = Console()
    if (too_much := warning(system)) is not None:  # one line: the system's PDO set overloads its wire
        console.print(too_much, style="yellow", highlight=False)
    if args.foreground:
        return run_supervisor(system, ready=lambda launcher: console.print(render(collect(system.name))))
    sup_log = log_path(system.name, "supervisor")
    spec = args.system or "scara"
    if os.path.exists(spec):
        spec = os.path.abspath(spec)
    cmd = [sys.executable, "-m", "hil.host.supervisor", spec]
    if args.name:
        cmd += ["--name", args.name]
    with open(sup_log, "ab") as out:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + system.supervise.ready_timeout + 30
    with console.status(f"starting system {system.name} ..."):
        while True:
            code = proc.poll()
            if code is not None:
                tail = "\n".join(sup_log.read_text(errors="replace").splitlines()[-8:])
                raise ConfigError(f"system {system.name} did not start (supervisor exited {code}):\n{tail}")
            path = state_path(system.name)
            if path.exists():
                try:
                    snap = json.loads(path.read_text())
                except ValueError:
                    snap = {}
                if any(e.get("what") == "up" for e in snap.get("events", [])):
                    break
            if time.monotonic() > deadline:
                proc.terminate()
                raise ConfigError(f"system {system.name} did not start in time; see {sup_log}")
            time.sleep(0.1)
    console.print(render(collect(system.name)))
    console.print(f"system {system.name} is up (supervisor pid {proc.pid}); stop it with: hil down {system.name}")
    return 0
