"""``hil demo``: the seed 000 §5 experiment on the emulated SCARA, from nothing to plots, as a campaign.

Runs the quick subset of campaigns/seed000.toml (``hil campaign campaigns/seed000.toml --quick``): the
4-axis SCARA (hil/systems/scara.toml) in lock-step time, a 1 rad step of joints 1 and 2 with a 2 kg
payload at 1 ms, once with the PID the system file gives every axis and once with the adaptive
computed-torque law on joints 1 and 2 (its inertia estimates 30 % low, the example adaptation gains,
the update frozen while a D/A saturates), each run its own system and run directory, both at once on
the campaign's local pool. So the demo's figures and table are that campaign point's, run for run:
the same parameters, the same run ids, the same CAN-log hashes as the campaign's table.

Writes into the output directory: Fig. 7-10 style PNG plots (position tracking and position error of
links 1 and 2, both controllers), the step figures per joint and controller (step-metrics.md and
.csv, from the campaign's table), and the campaign itself in ``campaign/`` (results.csv/.parquet,
report.md, plots, and per run in ``campaign/runs/RUN_ID/`` its logged signals, MATLAB file and CSV,
and its CAN traffic, python-can .log). Every process it starts is stopped before it returns.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shutil
import time
import tomllib
from pathlib import Path
from typing import Any

SEED000 = Path(__file__).resolve().parents[2] / "campaigns" / "seed000.toml"
LABELS = {"pid": "PID", "adaptive": "adaptive computed torque"}
STEP_METRICS = ("rise_time", "overshoot", "settling_time", "max_error", "final_error", "rms_error")


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("demo", help="the seed 000 experiment: PID vs adaptive, 1 rad step, plots",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", nargs="?", choices=("seed000", "uniq"), default="seed000",
                        help="seed000 (default): the SCARA campaign; uniq: seed 002's Fig. 4-7 on the UNIQ arm "
                        "(into OUTPUT/uniq/)")
    parser.add_argument("--only", help="uniq: a comma-separated subset of its runs (default all)")
    parser.add_argument("--output", type=Path, default=Path("demo-output"),
                        help="output directory (default demo-output/)")
    parser.add_argument("--campaign", type=Path, default=SEED000,
                        help="the campaign file whose quick subset is the demo (default campaigns/seed000.toml)")
    parser.add_argument("--system", help="system file or profile instead of the campaign's (default: its scara)")
    parser.add_argument("--duration", type=float,
                        help="seconds of bus time after the step (default: the campaign's, 2)")
    parser.add_argument("--workers", type=int, default=2, help="runs at once (default 2: both)")
    parser.add_argument("--no-can-log", action="store_true", help="do not keep the CAN traffic")
    parser.set_defaults(func=run)


def system_name(controller: str) -> str:
    """A name of this process's own for ``controller``'s system (the campaign runs are named by
    hil.campaign.run.system_name: ``cRUNID-PID``)."""
    return f"demo-{controller}-{os.getpid()}"


def demo_campaign(args: argparse.Namespace) -> Any:
    """The campaign file's quick subset, with the command line's overrides, keeping every run's logs."""
    from hil.campaign.spec import CampaignError, parse_campaign

    path: Path = args.campaign
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CampaignError(f"campaign file {path}: {exc}") from None
    if args.system is not None:
        data.setdefault("campaign", {})["system"] = str(Path(args.system).resolve()) \
            if Path(args.system).exists() else args.system
    if args.duration is not None:  # checked with the file's own values, the error naming quick.fixed.duration
        data.setdefault("quick", {}).setdefault("fixed", {})["duration"] = args.duration
    campaign = parse_campaign(data, str(path), path.resolve().parent, quick=True)
    controllers = [str(r.params.get("controller")) for r in campaign.runs]
    if sorted(controllers) != sorted(LABELS):
        raise CampaignError(f"campaign file {path}: the demo needs a quick subset of one pid and one adaptive run, "
                            f"it has {controllers}")
    return dataclasses.replace(campaign, runs=tuple(dataclasses.replace(r, keep_logs=True) for r in campaign.runs))


def _num(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def step_rows(rows: dict[str, dict[str, str]], joints: tuple[int, ...]) -> list[list[str]]:
    """The demo's table (header first) from the campaign's rows: per controller and joint its step figures."""
    table = [["controller", "joint", "rise time [s]", "overshoot [%]", "settling time (2 %) [s]", "max error [rad]",
              "final error [rad]", "rms error [rad]"]]
    formats = ("{:.3f}", "{:.2f}", "{:.3f}", "{:.4f}", "{:.5f}", "{:.4f}")
    for controller, row in rows.items():
        for joint in joints:
            cells = [controller, str(joint)]
            for metric, fmt in zip(STEP_METRICS, formats, strict=True):
                v = _num(row.get(f"{metric}.{joint}", ""))
                cells.append(fmt.format(v) if math.isfinite(v) else "never" if metric == "settling_time" else "")
            table.append(cells)
    return table


def signals(path: Path) -> dict[str, Any]:
    """The logged columns of a run (hil.host.logger.SignalLogger.save's MATLAB file)."""
    import numpy as np
    from scipy.io import loadmat

    mat = loadmat(path)
    names = [str(np.asarray(entry).ravel()[0]) for entry in mat["signals"].ravel()]  # a cell array of strings
    return {name: mat[name].ravel() for name in names}


def run(args: argparse.Namespace) -> int:
    if args.experiment == "uniq":
        return run_uniq(args)
    from rich.console import Console
    from rich.table import Table

    from hil.campaign.engine import progress_printer, run_campaign
    from hil.campaign.report import write_report
    from hil.campaign.run import STATUS_OK
    from hil.campaign.spec import CampaignError
    from hil.host.analysis import markdown_table, plot_step_figures
    from hil.host.experiment import STEP_JOINTS

    if not 1 <= args.workers <= 16:
        raise CampaignError(f"--workers must be 1..16, got {args.workers}")
    console = Console()
    out: Path = args.output
    campaign = demo_campaign(args)
    camp_out = out / "campaign"
    shutil.rmtree(camp_out, ignore_errors=True)  # a demo runs afresh (a campaign would resume)
    out.mkdir(parents=True, exist_ok=True)
    console.print(f"[bold]hil demo[/bold]: seed 000 §5, the quick subset of {args.campaign} "
                  f"({len(campaign.runs)} runs, {campaign.system.description or campaign.system.name}); "
                  f"output in {out}/")
    t0 = time.monotonic()
    progress, on_row = progress_printer(console, len(campaign.runs), 0)
    with progress:
        table = run_campaign(campaign, camp_out, workers=args.workers, on_row=on_row)
    write_report(campaign, table.rows(), camp_out)
    by_controller = {r["controller"]: r for r in table.rows()}
    failed = [r for r in by_controller.values() if r["status"] != STATUS_OK]
    for r in failed:
        console.print(f"[red]{r['controller']} run {r['run_id']} failed[/red]: {r['error'][:300]}; "
                      f"its node logs: {camp_out / 'runs' / r['run_id']}")
    if failed:
        return 1
    rows = {c: by_controller[c] for c in LABELS}
    cols = {c: signals(camp_out / "runs" / r["run_id"] / "signals.mat") for c, r in rows.items()}
    if args.no_can_log:
        for r in rows.values():
            (camp_out / "runs" / r["run_id"] / "can.log").unlink(missing_ok=True)
    payload = _num(rows["pid"].get("payload", "")) if "payload" in rows["pid"] else \
        (campaign.system.plant.payload if campaign.system.plant and campaign.system.plant.payload else 0.0)
    figures = plot_step_figures({LABELS[c]: v for c, v in cols.items()}, STEP_JOINTS, out,
                                t_step=float(cols["pid"]["t"][0]), payload=payload)
    metrics = step_rows(rows, STEP_JOINTS)
    (out / "step-metrics.md").write_text(markdown_table(metrics))
    (out / "step-metrics.csv").write_text("\n".join(",".join(r) for r in metrics) + "\n")
    shown = Table(title=f"1 rad step on joints 1 and 2, payload {payload:g} kg, "
                        f"{campaign.system.sample_period * 1e3:g} ms (campaign {campaign.name}, quick)")
    for col in metrics[0]:
        shown.add_column(col)
    for row in metrics[1:]:
        shown.add_row(*row)
    console.print(shown)
    for joint in STEP_JOINTS:
        ratio = {m: _num(rows["adaptive"][f"{m}.{joint}"]) / _num(rows["pid"][f"{m}.{joint}"])
                 for m in ("max_error", "final_error", "rms_error")}
        verdict = "smaller" if ratio["max_error"] < 1 and ratio["final_error"] < 1 else "NOT smaller"
        console.print(f"joint {joint}: adaptive error {verdict} than PID's (max after rise x{ratio['max_error']:.3f}, "
                      f"final x{ratio['final_error']:.3f}, rms x{ratio['rms_error']:.3f})")
    console.print(f"\nplots: {', '.join(str(p) for p in figures)}")
    console.print(f"table: {out / 'step-metrics.md'}, {out / 'step-metrics.csv'}; campaign: {table.csv}, "
                  f"{camp_out / 'report.md'}")
    for c, r in rows.items():
        console.print(f"{c}: run {r['run_id']}, CAN-log hash {r['can_hash'][:16]}; "
                      f"{_num(r['emulated_s']):.2f} s of bus time, {_num(r['wall_s']):.1f} s wall "
                      f"({_num(r['start_s']):.1f} s of it to the first sample)")
    console.print(f"done in {time.monotonic() - t0:.1f} s")
    return 0


def run_uniq(args: argparse.Namespace) -> int:
    """``hil demo uniq``: seed 002's experiments (hil/cli/uniq_demo.py) into OUTPUT/uniq/."""
    import json

    from hil.cli.uniq_demo import RUNS, run_all
    from hil.errors import ConfigError

    only = RUNS if not args.only else tuple(args.only.split(","))
    if unknown := [k for k in only if k not in RUNS]:
        raise ConfigError(f"--only: unknown runs {unknown}; choose among {', '.join(RUNS)}")
    out: Path = args.output / "uniq"
    started = time.monotonic()
    results = run_all(out, only)
    print(json.dumps(results, indent=2, sort_keys=True))
    print(f"hil demo uniq: {len(only)} runs in {time.monotonic() - started:.0f} s, output in {out}/")
    return 0
