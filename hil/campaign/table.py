"""The results table of a campaign: one CSV row per run as it ends, and a Parquet copy (pyarrow).

    table = ResultsTable(out_dir, campaign)
    table.done()              # run ids already in the table (what a resumed campaign skips)
    table.append(row)         # written and flushed at once: a killed campaign loses no finished run
    table.finish()            # results.parquet from the CSV (the last row of each run id)

Columns: ``run_id``, ``index``, every parameter of the campaign, ``status`` (ok or failed),
``error``, every metric, ``can_hash``, ``can_frames``, ``code_hash`` (hil.campaign.run.code_hash),
``emulated_s``, ``start_s`` (wall s from spawning
the run to its first sample), ``wall_s``. A parameter value
that is a table (a fault) is its canonical JSON text.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from hil.campaign.run import STATUS_OK
from hil.campaign.spec import Campaign, CampaignError

CSV_NAME = "results.csv"
PARQUET_NAME = "results.parquet"
FIXED_HEAD = ("run_id", "index")
FIXED_TAIL = ("can_hash", "can_frames", "code_hash", "emulated_s", "start_s", "wall_s")


def columns(campaign: Campaign) -> list[str]:
    params = sorted({k for r in campaign.runs for k in r.params})
    return [*FIXED_HEAD, *params, "status", "error", *campaign.metrics, *FIXED_TAIL]


class ResultsTable:
    def __init__(self, out_dir: Path, campaign: Campaign) -> None:
        self.dir = out_dir
        self.csv = out_dir / CSV_NAME
        self.parquet = out_dir / PARQUET_NAME
        self.columns = columns(campaign)
        out_dir.mkdir(parents=True, exist_ok=True)
        if self.csv.exists() and self.csv.stat().st_size:
            with open(self.csv, newline="") as f:
                head = next(csv.reader(f), [])
            if head != self.columns:
                raise CampaignError(f"{self.csv} holds another campaign's table (columns differ): "
                                    "give another --output, or remove it")
        else:
            with open(self.csv, "w", newline="") as f:
                csv.writer(f).writerow(self.columns)

    def rows(self) -> list[dict[str, str]]:
        """The rows as written (text), the last of each run id."""
        with open(self.csv, newline="") as f:
            latest = {r["run_id"]: r for r in csv.DictReader(f) if r.get("run_id")}
        return list(latest.values())

    def done(self, retry_failed: bool = False) -> set[str]:
        return {r["run_id"] for r in self.rows() if not retry_failed or r["status"] == STATUS_OK}

    def append(self, row: dict[str, Any]) -> None:
        values = []
        for c in self.columns:
            v = row.get(c, "")
            values.append("" if isinstance(v, float) and math.isnan(v) else repr(v) if isinstance(v, float) else v)
        with open(self.csv, "a", newline="") as f:
            csv.writer(f).writerow(values)
            f.flush()

    def finish(self) -> Path:
        """Write the Parquet file (the last row of each run id, in run order)."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        text_columns = {"run_id": pa.string(), "status": pa.string(), "error": pa.string(), "can_hash": pa.string(),
                        "code_hash": pa.string()}
        table = pacsv.read_csv(self.csv, convert_options=pacsv.ConvertOptions(
            column_types=text_columns, strings_can_be_null=False))
        ids = table.column("run_id").to_pylist()
        last = {rid: i for i, rid in enumerate(ids)}
        keep = sorted(last.values(), key=lambda i: table.column("index")[i].as_py())
        pq.write_table(table.take(keep), self.parquet)
        return self.parquet
