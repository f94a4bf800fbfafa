"""Running a campaign on an existing engine: a local process pool, or a Dask distributed cluster.

    table = run_campaign(campaign, Path("out"))                                    # local pool
    table = run_campaign(campaign, Path("out"), scheduler="tcp://127.0.0.1:8786")   # Dask

Both are a :class:`concurrent.futures.Executor` (``ProcessPoolExecutor``, Dask's
``Client.get_executor()``): the same :func:`hil.campaign.run.run_isolated` is submitted for every
run not yet in the table, and each row is written as its run ends, in the order runs end (the table
is keyed by run id, not by order). The local pool's default size is the machine's CPU count halved
(at least 1): one lock-step run keeps more than one core busy (docs/campaigns.md). Progress: a rich
bar with runs done, failed and the time left at the rate so far.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.campaign.run import STATUS_OK, row_for, run_isolated
from hil.campaign.spec import Campaign, CampaignError, RunSpec
from hil.campaign.table import ResultsTable


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1) // 2)


@contextmanager
def executor(workers: int | None = None, scheduler: str | None = None) -> Iterator[cf.Executor]:
    """The local pool, or an executor on the Dask cluster whose scheduler is at ``scheduler``."""
    if scheduler is None:
        with cf.ProcessPoolExecutor(max_workers=workers or default_workers()) as pool:
            yield pool
        return
    try:
        from distributed import Client
    except ImportError:
        raise CampaignError("--scheduler needs dask[distributed] (pip install 'dask[distributed]')") from None
    try:
        client = Client(scheduler, timeout=30, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise CampaignError(f"no Dask scheduler at {scheduler}: {exc}") from None
    try:
        with client.get_executor(pure=False) as ex:
            yield ex
    finally:
        client.close()


def pending(campaign: Campaign, table: ResultsTable, retry_failed: bool = False) -> list[RunSpec]:
    done = table.done(retry_failed)
    return [r for r in campaign.runs if r.run_id not in done]


def run_campaign(campaign: Campaign, out_dir: Path, *, workers: int | None = None, scheduler: str | None = None,
                 retry_failed: bool = False, on_row: Callable[[dict[str, Any], int, int], None] | None = None
                 ) -> ResultsTable:
    """Run every run not yet in ``out_dir``'s table; ``on_row(row, done, total)`` after each."""
    table = ResultsTable(out_dir, campaign)
    todo = pending(campaign, table, retry_failed)
    total = len(todo)
    if todo:
        with executor(workers, scheduler) as ex:
            futures = {ex.submit(run_isolated, spec, str(out_dir.resolve())): spec for spec in todo}
            try:
                for n, future in enumerate(cf.as_completed(futures), start=1):
                    spec = futures[future]
                    try:
                        row = future.result()
                    except Exception as exc:  # the engine lost the task (a worker died): recorded, not fatal
                        row = row_for(spec, None, f"engine: {type(exc).__name__}: {exc}", float("nan"))
                    table.append(row)
                    if on_row is not None:
                        on_row(row, n, total)
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
    table.finish()
    return table


def progress_printer(console: Any, total_runs: int, skipped: int) -> tuple[Any, Callable[..., None]]:
    """A rich Progress and the ``on_row`` that advances it (runs done, failed, time left)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        TimeRemainingColumn(), console=console)
    task = progress.add_task(f"runs ({skipped} already in the table)", total=total_runs - skipped)
    failed = 0

    def on_row(row: dict[str, Any], done: int, total: int) -> None:
        nonlocal failed
        if row["status"] != STATUS_OK:
            failed += 1
            progress.console.print(f"[red]run {row['run_id']} failed[/red]: {row['error'][:200]}")
        progress.update(task, completed=done, description=f"runs, {failed} failed")
    return progress, on_row
