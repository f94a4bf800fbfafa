"""``hil conformance``: run the protocol conformance suite against the nodes on a bus (docs/conformance.md).

    hil conformance --can hil:lab --node 1                     # an emulated drive
    hil conformance --can socketcan:can0 --node 3 --eds my.eds --dbc my.dbc   # a real one
    hil conformance --can hil:lab --node 1 --profile 301                     # CiA 301 only (no 402 group)
    hil conformance --can hil:lab --profile card --card-node 0x21 --card-drive 1
    hil conformance --can hil:lab --node 1 --report out/conformance.xml      # JUnit XML + .txt + .md
    hil conformance --system scara --profile card --card-drive 1             # a running system, by its name

Runs pytest in this process on the cases of :mod:`hil.conformance.checks` with the plugin
``hil.conformance.plugin``; prints per node the counts of passed, skipped and failed cases of each
group (the groups of CiA's conformance test tool, then CiA 402), and every case with its clause, the
reason of a skip, the message and frames of a failure. The exit status is 0 when no case failed
(skips included), 1 when any failed. With --json, stdout is one JSON document of the same verdicts,
counts and cases (pytest's own output goes to stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import can

from hil.bus.spec import open_bus, parse_bus_spec
from hil.canopen.protocol import NODE_IDS, FunctionCode
from hil.cli.common import DEFAULT_CAN, add_can_argument
from hil.conformance import CHECKS_DIR
from hil.conformance.options import DRIVE_PROFILES, add_cli_options, plugin_argv
from hil.conformance.tester import limit
from hil.errors import BusUnavailableError, ConfigError, HilError

SYNC_ID = int(FunctionCode.SYNC)


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("conformance", help="run the CANopen / CiA 402 / CSA12 conformance suite",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_can_argument(parser)
    parser.add_argument("--system", metavar="SYSTEM",
                        help="a running system's name, a profile or a .toml file: its bus, instead of --can")
    add_cli_options(parser)
    parser.add_argument("--report", type=Path, metavar="FILE",
                        help="write JUnit XML to FILE, the summary to FILE with the suffix .txt and the one-page "
                             "Markdown report with the suffix .md")
    parser.add_argument("-k", dest="keyword", metavar="EXPR", help="only the checks whose id matches (pytest -k)")
    parser.add_argument("--pytest-verbose", action="store_true", help="one pytest line per check")
    parser.add_argument("--json", action="store_true",
                        help="print the verdicts, counts and cases as one JSON document (pytest's output to stderr)")
    parser.set_defaults(func=run)


def pytest_args(args: argparse.Namespace) -> list[str]:
    """The pytest command line ``hil conformance`` runs."""
    argv = [str(CHECKS_DIR), "-p", "hil.conformance.plugin", "-p", "no:cacheprovider",
            "--rootdir", str(CHECKS_DIR), "-c", os.devnull, "-o", "junit_family=xunit1",
            "-o", "junit_suite_name=hil-conformance", *plugin_argv(args),
            "-q" if not args.pytest_verbose else "-v", "-rfE", "--tb=line"]
    if args.keyword is not None:
        argv += ["-k", args.keyword]
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        argv += ["--junitxml", str(args.report), "--hil-summary", str(args.report.with_suffix(".txt")),
                 "--hil-markdown", str(args.report.with_suffix(".md"))]
    return argv


def sync_on_bus(bus: can.BusABC, seconds: float = 0.3) -> str | None:
    """A SYNC frame someone else sends, seen within ``seconds`` (scaled by HIL_TIME_SCALE), or None."""
    deadline = time.monotonic() + limit(seconds)
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == SYNC_ID and not msg.is_extended_id and not msg.is_error_frame:
            return f"SYNC frames, e.g. at t={msg.timestamp:.3f}"
    return None


def run(args: argparse.Namespace) -> int:
    if args.system is not None:
        from hil.cli.common import system_can

        can_text = system_can(args.system)
        if args.can not in (DEFAULT_CAN, can_text):
            raise ConfigError(f"give the bus once: --system {args.system} (bus {can_text}) or --can {args.can}")
        args.can = can_text
    parse_bus_spec(args.can)  # a bad --can fails here, with the valid forms
    if args.profile in DRIVE_PROFILES and not args.nodes:
        raise ConfigError(f"--profile {args.profile} needs the drives under test: --node ID (repeatable)")
    if args.profile == "card" and args.card_drive is None and not args.nodes:
        raise ConfigError("--profile card needs the drive the card commands: --card-drive ID (or --node ID)")
    for node in [*args.nodes, *(n for n in (args.card_node, args.card_drive) if n is not None)]:
        if node not in NODE_IDS:
            raise ConfigError(f"node ids are {NODE_IDS.start}..{NODE_IDS.stop - 1}, got {node}")
    for path in (args.eds, args.dbc):
        if path is not None and not path.is_file():
            raise ConfigError(f"no such file: {path}")
    try:  # the bus must be there: one line, not one error per check
        bus = open_bus(args.can)
    except HilError:
        raise  # says what is wrong itself
    except can.CanError as exc:
        raise BusUnavailableError(f"cannot open --can {args.can}: {exc}") from None
    try:
        if args.profile in ("drive", "301") and (producer := sync_on_bus(bus)) is not None:
            raise ConfigError(
                f"another master produces SYNC on {args.can} ({producer}): the drive profile must be the only "
                "master of the drives under test; to check a running system use --profile card --card-drive ID")
    finally:
        bus.shutdown()
    import pytest  # only when the suite runs: every ``hil`` command loads this module to build its parser

    if not args.json:
        code = pytest.main(pytest_args(args))
        return 0 if code == pytest.ExitCode.OK else 1
    from hil.conformance.plugin import CONFIG_KEY
    from hil.conformance.report import json_report

    class Rows:
        """The plugin's rows, taken when pytest ends."""

        def __init__(self) -> None:
            self.rows: list[Any] = []

        def pytest_unconfigure(self, config: pytest.Config) -> None:
            cfg = config.stash.get(CONFIG_KEY, None)
            self.rows = list(cfg.rows) if cfg is not None else []

    rows = Rows()
    with contextlib.redirect_stdout(sys.stderr):  # one JSON document on stdout, nothing else
        code = pytest.main(pytest_args(args), plugins=[rows])
    print(json.dumps(json_report(args.can, rows.rows), indent=1))
    return 0 if code == pytest.ExitCode.OK else 1
