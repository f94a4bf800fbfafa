"""``hil conformance``: run the protocol conformance suite against the nodes on a bus (docs/conformance.md).

    hil conformance --can hil:lab --node 1                     # an emulated drive
    hil conformance --can socketcan:can0 --node 3 --eds my.eds --dbc my.dbc   # a real one
    hil conformance --can hil:lab --profile card --card-node 0x21 --card-drive 1
    hil conformance --can hil:lab --node 1 --report out/conformance.xml      # JUnit XML + out/conformance.txt

Runs pytest in this process on the checks of :mod:`hil.conformance.checks` with the plugin
``hil.conformance.plugin``; prints one line per node and check with its clause. The exit status is
0 when every check passed (or was skipped), 1 when any failed.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import can

from hil.bus.spec import open_bus, parse_bus_spec
from hil.cli.common import add_can_argument
from hil.errors import BusUnavailableError, ConfigError

PROFILES = ("drive", "card", "all")


def _int(text: str) -> int:
    return int(text, 0)


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("conformance", help="run the CANopen / CiA 402 / CSA12 conformance suite",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_can_argument(parser)
    parser.add_argument("--node", type=_int, action="append", default=[], metavar="ID",
                        help="node id of a drive under test (repeatable)")
    parser.add_argument("--profile", choices=PROFILES, default="drive", help="which checks (default drive)")
    parser.add_argument("--card-node", type=_int, metavar="ID", help="the card's own node id (its heartbeat)")
    parser.add_argument("--card-drive", type=_int, metavar="ID",
                        help="the drive the card commands (default: the first --node)")
    parser.add_argument("--sync-period", type=float, default=0.001, metavar="S", help="the card's SYNC period")
    parser.add_argument("--card-heartbeat", type=float, default=0.1, metavar="S", help="the card's heartbeat period")
    parser.add_argument("--period", type=float, default=0.01, metavar="S",
                        help="the suite's own SYNC period when it is the master (default 0.01)")
    parser.add_argument("--pdo-deadline", type=float, default=0.015, metavar="S",
                        help="latest TPDO after its SYNC (default 0.015)")
    parser.add_argument("--eds", type=Path, metavar="FILE", help="the device's EDS (default: hil's drive)")
    parser.add_argument("--dbc", type=Path, metavar="FILE", help="the frame layouts (default: hil's drive DBC)")
    parser.add_argument("--report", type=Path, metavar="FILE",
                        help="write JUnit XML to FILE and the summary to FILE with the suffix .txt")
    parser.add_argument("-k", dest="keyword", metavar="EXPR", help="only the checks whose id matches (pytest -k)")
    parser.add_argument("--pytest-verbose", action="store_true", help="one pytest line per check")
    parser.set_defaults(func=run)


def pytest_args(args: argparse.Namespace) -> list[str]:
    """The pytest command line ``hil conformance`` runs."""
    from hil.conformance import CHECKS_DIR

    argv = [str(CHECKS_DIR), "-p", "hil.conformance.plugin", "-p", "no:cacheprovider",
            "--rootdir", str(CHECKS_DIR), "-c", os.devnull, "-o", "junit_family=xunit1",
            "-o", "junit_suite_name=hil-conformance", "--hil-can", str(args.can), "--hil-profile", args.profile,
            "--hil-sync-period", repr(args.sync_period), "--hil-card-heartbeat", repr(args.card_heartbeat),
            "--hil-period", repr(args.period), "--hil-pdo-deadline", repr(args.pdo_deadline),
            "-q" if not args.pytest_verbose else "-v", "-rfE", "--tb=line"]
    for node in args.node:
        argv += ["--hil-node", str(node)]
    for option, value in (("--hil-card-node", args.card_node), ("--hil-card-drive", args.card_drive),
                          ("--hil-eds", args.eds), ("--hil-dbc", args.dbc), ("-k", args.keyword)):
        if value is not None:
            argv += [option, str(value)]
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        argv += ["--junitxml", str(args.report), "--hil-summary", str(args.report.with_suffix(".txt"))]
    return argv


def sync_on_bus(bus: can.BusABC, seconds: float = 0.3) -> str | None:
    """A SYNC frame someone else sends, seen within ``seconds`` (scaled by HIL_TIME_SCALE), or None."""
    from hil.conformance.tester import limit

    deadline = time.monotonic() + limit(seconds)
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == 0x080 and not msg.is_extended_id and not msg.is_error_frame:
            return f"SYNC frames, e.g. at t={msg.timestamp:.3f}"
    return None


def run(args: argparse.Namespace) -> int:
    parse_bus_spec(args.can)  # a bad --can fails here, with the valid forms
    if args.profile in ("drive", "all") and not args.node:
        raise ConfigError(f"--profile {args.profile} needs the drives under test: --node ID (repeatable)")
    if args.profile == "card" and args.card_drive is None and not args.node:
        raise ConfigError("--profile card needs the drive the card commands: --card-drive ID (or --node ID)")
    for node in [*args.node, *(n for n in (args.card_node, args.card_drive) if n is not None)]:
        if not 1 <= node <= 127:
            raise ConfigError(f"node ids are 1..127, got {node}")
    for path in (args.eds, args.dbc):
        if path is not None and not path.is_file():
            raise ConfigError(f"no such file: {path}")
    try:  # the bus must be there: one line, not one error per check
        bus = open_bus(args.can)
    except can.CanError as exc:
        raise BusUnavailableError(f"cannot open --can {args.can}: {exc}") from None
    try:
        if args.profile == "drive" and (producer := sync_on_bus(bus)) is not None:
            raise ConfigError(
                f"another master produces SYNC on {args.can} ({producer}): the drive profile must be the only "
                "master of the drives under test; to check a running system use --profile card --card-drive ID")
    finally:
        bus.shutdown()
    import pytest

    code = pytest.main(pytest_args(args))
    return 0 if code == pytest.ExitCode.OK else 1
