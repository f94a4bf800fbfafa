"""Fuzz campaign (issue 12): every parser reachable from outside, at >= 10^5 cases per target.

    .venv/bin/python bench/fuzz.py [--cases 100000] [--short] [--seed 1] [--targets bus,wire,sdo,...]

Targets (tests/fuzz/fuzz_targets.py, the same generators the suite runs a few hundred cases of):

* ``bus``: raw connections to a real ``hil bus serve`` (ring transport) and ``bus-relay`` (relay
  transport): garbage, truncated and oversize packets, HELLO/FILTERS/REQUEST with random JSON (deep
  nesting, non-finite and huge numbers, huge rule lists, wrong types); after every batch the server must
  be alive and carry a python-can client's frames;
* ``client``: ``can.Bus(interface="hil", ...)`` opened with random filters, names and segments, then a
  send: a typed error or a working bus, and the server serving after every batch;
* ``wire``: the decoding side of hil/bus/wire.py in process (headers, JSON payloads, frames, filters);
* ``sdo``: SDO requests to a real ``hil drive`` process, each full request answered, 0x1000 still
  readable after every batch;
* ``system``: mutated system files (loads_system, and load_system on a file of random bytes);
* ``memory``: random arguments to the memory API of a private global memory;
* ``image``: mutated firmware images (CRC fixed) through the card's ``validate_image``;
* ``cli``: random argument lists through the parser, ``hil status`` through main().

Per target it prints cases, cases/s, server crashes, untyped exceptions (anything that is not a
HilError), tracebacks found in node logs, and up to five reproducers (seed and case). The verdict line
says PASS only when every count is 0. ``--short`` runs 2,000 cases per target (a CI-like run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tests" / "fuzz"))
from hil.rundir import scratch_run_dir  # noqa: E402

os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-fuzz-")))

from fuzz_inputs import fuzz_cli, fuzz_image, fuzz_memory, fuzz_system  # noqa: E402
from fuzz_targets import (  # noqa: E402
    Report,
    drive_on_bus,
    fuzz_bus,
    fuzz_client,
    fuzz_sdo,
    fuzz_wire,
)
from support import start_bus_process, stop_process  # noqa: E402

SHORT_CASES = 2_000


def run_bus(transport: str) -> Callable[[int, int, Path], Report]:
    def run(cases: int, seed: int, run_dir: Path) -> Report:
        name = f"fuzzbus{transport}{os.getpid()}"
        server = start_bus_process(name, "--transport", transport, run_dir=run_dir)
        try:
            report = fuzz_bus(name, server, run_dir, cases, seed, batch=1000)
        finally:
            stop_process(server)
        report.target = "bus" if transport == "ring" else "bus-relay"
        return report
    return run


def run_client(cases: int, seed: int, run_dir: Path) -> Report:
    name = f"fuzzclient{os.getpid()}"
    server = start_bus_process(name, run_dir=run_dir)
    try:
        return fuzz_client(name, server, run_dir, cases, seed, batch=1000)
    finally:
        stop_process(server)


def run_sdo(cases: int, seed: int, run_dir: Path) -> Report:
    with drive_on_bus(run_dir, f"fuzzsdo{os.getpid()}") as (name, drive, log):
        return fuzz_sdo(name, drive, log, cases, seed, batch=1000)


TARGETS: dict[str, Callable[[int, int, Path], Report]] = {
    "bus": run_bus("ring"),
    "bus-relay": run_bus("relay"),
    "client": run_client,
    "wire": lambda cases, seed, _d: fuzz_wire(cases, seed),
    "sdo": run_sdo,
    "system": lambda cases, seed, d: fuzz_system(cases, seed, d),
    "memory": lambda cases, seed, _d: fuzz_memory(f"fuzzmem{os.getpid()}", cases, seed),
    "image": lambda cases, seed, _d: fuzz_image(cases, seed),
    "cli": lambda cases, seed, _d: fuzz_cli(cases, seed),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--cases", type=int, default=100_000, help="cases per target (default 100000)")
    ap.add_argument("--short", action="store_true", help=f"{SHORT_CASES} cases per target")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--targets", default=",".join(TARGETS), help=f"comma-separated, of {', '.join(TARGETS)}")
    args = ap.parse_args()
    cases = SHORT_CASES if args.short else args.cases
    names = [t for t in args.targets.split(",") if t]
    unknown = [t for t in names if t not in TARGETS]
    if unknown:
        ap.error(f"unknown targets {unknown}; choose from {', '.join(TARGETS)}")
    run_dir = Path(os.environ["HIL_RUN_DIR"])
    run_dir.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    print(f"Fuzz campaign: {cases} cases per target, seed {args.seed}, run dir {run_dir}, "
          f"load average {load[0]:.2f}", flush=True)
    reports = []
    for name in names:
        try:
            report = TARGETS[name](cases, args.seed, run_dir)
        except Exception as exc:  # a target that cannot even start is a finding, not the end of the run
            report = Report(name, crashes=1, examples=[f"target did not run: {type(exc).__name__}: {exc}"])
        reports.append(report)
        print(report.line(), flush=True)
        for example in report.examples:
            print(f"          {example}")
    failed = [r.target for r in reports if not r.clean or r.no_reply]
    print(f"verdict: {'PASS' if not failed else 'FAIL (' + ', '.join(failed) + ')'}: "
          "0 server crashes, 0 untyped exceptions, 0 tracebacks in node logs, every request answered")
    if not os.environ.get("HIL_FUZZ_KEEP"):
        shutil.rmtree(run_dir, ignore_errors=True)
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
