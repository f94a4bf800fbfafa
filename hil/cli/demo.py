"""``hil demo``: the seed 000 §5 experiment on the emulated SCARA, from nothing to plots.

Starts the 4-axis SCARA system (hil/systems/scara.toml) in lock-step time, and runs a 1 rad step
on joints 1 and 2 with a 2 kg payload at 1 ms sampling twice: once with the PID the system file
gives every axis, once with the adaptive computed-torque controller on joints 1 and 2, each
downloaded by the host into the cards through the global memory. Writes into the output directory:
Fig. 7-10 style PNG plots (position tracking and position error of links 1 and 2, both
controllers), a table of rise time, overshoot, settling time, maximum and final error per joint and
controller (step-metrics.md and .csv), the logged signals of each run (MATLAB file and CSV) and the
CAN traffic of each run (python-can .log). Every process it starts is stopped before it returns.

Each run's system is named ``demo-CONTROLLER-PID`` and lives in a run directory of the demo's own
(``RUN_DIR/demo-PID-*``, removed at the end unless a run failed), so ``hil down`` in another
terminal never stops a demo, and two demos run side by side.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil.rundir import ENV_VAR, run_dir


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("demo", help="the seed 000 experiment: PID vs adaptive, 1 rad step, plots",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, default=Path("demo-output"),
                        help="output directory (default demo-output/)")
    parser.add_argument("--system", default="scara", help="system file or profile (default scara)")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds of bus time after the step (default 2)")
    parser.add_argument("--no-can-log", action="store_true", help="do not record the CAN traffic")
    parser.set_defaults(func=run)


def system_name(controller: str) -> str:
    """The name of this demo's system for ``controller``: its own, beside any other demo's."""
    return f"demo-{controller}-{os.getpid()}"


@contextlib.contextmanager
def own_run_dir() -> Iterator[Path]:
    """A run directory of this process's own, below the user's, for the nodes it starts (they inherit it)."""
    path = Path(tempfile.mkdtemp(prefix=f"demo-{os.getpid()}-", dir=run_dir()))
    old = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = str(path)
    ok = False
    try:
        yield path
        ok = True
    finally:
        if old is None:
            del os.environ[ENV_VAR]
        else:
            os.environ[ENV_VAR] = old
        if ok:
            shutil.rmtree(path, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from hil.host.analysis import markdown_table, metrics_table, plot_step_figures
    from hil.host.experiment import CONTROLLERS, STEP_JOINTS, StepRun, compare, run_step
    from hil.host.system import load_system

    console = Console()
    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    system = load_system(args.system)
    payload = system.plant.payload if system.plant and system.plant.payload is not None else 0.0
    console.print(f"[bold]hil demo[/bold]: seed 000 §5 on {system.description or system.name}; output in {out}/")
    runs: dict[str, StepRun] = {}
    t0 = time.monotonic()
    with Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(), console=console) as progress:
        task = progress.add_task("starting", total=len(CONTROLLERS) * 4)

        def say(text: str) -> None:
            progress.update(task, description=text, advance=1)

        with own_run_dir():
            for controller in CONTROLLERS:
                runs[controller] = run_step(system.renamed(system_name(controller)), controller, out,
                                            duration=args.duration, record=not args.no_can_log, progress=say)
                say(f"{controller}: done in {runs[controller].wall_seconds:.1f} s")
    labels = {"pid": "PID", "adaptive": "adaptive computed torque"}
    figures = plot_step_figures({labels[c]: r.columns for c, r in runs.items()}, STEP_JOINTS, out,
                                t_step=runs["pid"].t_step, payload=payload)
    rows = metrics_table({c: r.metrics for c, r in runs.items()})
    (out / "step-metrics.md").write_text(markdown_table(rows))
    (out / "step-metrics.csv").write_text("\n".join(",".join(r) for r in rows) + "\n")
    table = Table(title=f"1 rad step on joints 1 and 2, payload {payload:g} kg, {system.sample_period * 1e3:g} ms")
    for col in rows[0]:
        table.add_column(col)
    for row in rows[1:]:
        table.add_row(*row)
    console.print(table)
    ratios = compare(runs)
    for joint, ratio in ratios.items():
        verdict = "smaller" if ratio["max"] < 1 and ratio["final"] < 1 else "NOT smaller"
        console.print(f"joint {joint}: adaptive error {verdict} than PID's (max after rise x{ratio['max']:.3f}, "
                      f"final x{ratio['final']:.3f}, rms x{ratio['rms']:.3f})")
    console.print(f"\nplots: {', '.join(str(p) for p in figures)}")
    console.print(f"table: {out / 'step-metrics.md'}, {out / 'step-metrics.csv'}")
    for c, r in runs.items():
        console.print(f"{c}: signals {r.mat}, {r.csv}" + (f"; CAN {r.can_log}" if r.can_log else "")
                      + f"; {r.emulated_seconds:.2f} s of bus time in {r.wall_seconds:.1f} s wall")
    console.print(f"done in {time.monotonic() - t0:.1f} s")
    return 0
