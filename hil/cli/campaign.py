"""``hil campaign FILE.toml``: many deterministic lock-step runs of one system, one table, plots.

A campaign file names a base system, the parameters to fix, sweep or sample and the metrics
(docs/campaigns.md). Every run is its own lock-step system in its own run directory; the table
(OUTPUT/results.csv, results.parquet) gets one row per run with its parameters, metrics, CAN-log
hash and wall time, failed runs included with their error. Run it again with the same --output
and it skips the runs already in the table. --scheduler runs the same campaign on a Dask cluster.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("campaign", help="many deterministic runs: sweep parameters, table, plots",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", type=Path, help="campaign file (.toml)")
    parser.add_argument("--output", type=Path, help="output directory (default campaign-output/NAME)")
    parser.add_argument("--quick", action="store_true", help="the file's [quick] subset")
    parser.add_argument("--workers", type=int, help="local pool size (default: the CPU count halved)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler, e.g. tcp://HOST:8786")
    parser.add_argument("--retry-failed", action="store_true", help="run the failed runs in the table again")
    parser.add_argument("--list", action="store_true", help="list the runs and exit")
    parser.add_argument("--report-only", action="store_true", help="write plots and summary from the table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from hil.campaign.engine import pending, progress_printer, run_campaign
    from hil.campaign.report import write_report
    from hil.campaign.spec import CampaignError, load_campaign
    from hil.campaign.table import ResultsTable

    if args.workers is not None and not 1 <= args.workers <= 256:
        raise CampaignError(f"--workers must be 1..256, got {args.workers}")
    console = Console()
    campaign = load_campaign(args.file, quick=args.quick)
    out: Path = args.output or Path("campaign-output") / campaign.name
    if args.list:
        for r in campaign.runs:
            console.print(f"{r.run_id}  " + ", ".join(f"{k}={v}" for k, v in r.params.items()))
        console.print(f"{len(campaign.runs)} runs")
        return 0
    table = ResultsTable(out, campaign)
    if not args.report_only:
        todo = pending(campaign, table, args.retry_failed)
        engine = f"Dask at {args.scheduler}" if args.scheduler else "the local pool"
        console.print(f"[bold]hil campaign[/bold] {campaign.name}: {len(campaign.runs)} runs, {len(todo)} to run "
                      f"on {engine}; table in {out}/")
        t0 = time.monotonic()
        progress, on_row = progress_printer(console, len(campaign.runs), len(campaign.runs) - len(todo))
        with progress:
            table = run_campaign(campaign, out, workers=args.workers, scheduler=args.scheduler,
                                 retry_failed=args.retry_failed, on_row=on_row)
        console.print(f"runs done in {time.monotonic() - t0:.1f} s")
    else:
        table.finish()
    paths = write_report(campaign, table.rows(), out)
    rows = table.rows()
    failed = sum(1 for r in rows if r["status"] != "ok")
    console.print(f"table: {table.csv}, {table.parquet}; summary: {paths[0]}; {len(paths) - 1} plots in "
                  f"{out / 'plots'}; {failed} failed")
    return 0
