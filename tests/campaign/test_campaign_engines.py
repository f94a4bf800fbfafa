"""Campaigns on their engines, with real lock-step systems (1 axis, 0.3 s each, 2 runs).

The same campaign file gives the same metrics and CAN-log hashes on the local process pool and on a
Dask LocalCluster (loopback, threads in this process); running it again skips the runs in the
table, and a run lost from the table (a campaign killed before it was written) is the only one
run again, with the same result; a run that fails is a row with its error, and the campaign ends.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import pytest

from hil.campaign.engine import run_campaign
from hil.campaign.spec import load_campaign

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent
METRICS = ("max_error.1", "final_error.1", "rms(error1)", "absmax(dac1, 0.1)")


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local")
    run_campaign(load_campaign(HERE / "tiny.toml"), out, workers=2)
    return out


def rows_by_id(out: Path) -> dict[str, dict[str, str]]:
    import csv

    with open(out / "results.csv", newline="") as f:
        return {r["run_id"]: r for r in csv.DictReader(f)}


@pytest.mark.timeout(900)
def test_the_local_pool_fills_the_table(local: Path) -> None:
    import pyarrow.parquet as pq

    rows = rows_by_id(local)
    assert len(rows) == 2 and all(r["status"] == "ok" and r["error"] == "" for r in rows.values()), rows
    by_payload = {float(r["payload"]): r for r in rows.values()}
    assert set(by_payload) == {0.0, 5.0}
    for r in rows.values():
        assert len(r["can_hash"]) == 64 and int(r["can_frames"]) > 300 and float(r["wall_s"]) > 0
        assert all(math.isfinite(float(r[m])) for m in METRICS), r
    # the payload shows: more D/A effort for the same step
    assert float(by_payload[5.0]["absmax(dac1, 0.1)"]) > float(by_payload[0.0]["absmax(dac1, 0.1)"])
    table = pq.read_table(local / "results.parquet")
    assert table.num_rows == 2 and set(table.column("run_id").to_pylist()) == set(rows)


@pytest.mark.timeout(900)
def test_dask_gives_the_same_metrics_and_log_hashes(local: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        run_campaign(load_campaign(HERE / "tiny.toml"), tmp_path, scheduler=cluster.scheduler_address)
    a, b = rows_by_id(local), rows_by_id(tmp_path)
    assert set(a) == set(b)
    for rid in a:
        assert b[rid]["status"] == "ok", b[rid]
        assert a[rid]["can_hash"] == b[rid]["can_hash"], rid
        for m in METRICS:
            assert a[rid][m] == b[rid][m], (rid, m)


@pytest.mark.timeout(900)
def test_a_restarted_campaign_skips_the_runs_in_its_table(local: Path, tmp_path: Path) -> None:
    shutil.copy(local / "results.csv", tmp_path / "results.csv")
    seen: list[dict[str, Any]] = []
    run_campaign(load_campaign(HERE / "tiny.toml"), tmp_path, workers=2, on_row=lambda r, *_: seen.append(r))
    assert seen == []  # everything was done
    lines = (tmp_path / "results.csv").read_text().splitlines(keepends=True)
    lost = lines[-1].split(",")[0]
    (tmp_path / "results.csv").write_text("".join(lines[:-1]))  # killed before its row was written
    run_campaign(load_campaign(HERE / "tiny.toml"), tmp_path, workers=2, on_row=lambda r, *_: seen.append(r))
    assert [r["run_id"] for r in seen] == [lost]
    assert rows_by_id(tmp_path)[lost]["can_hash"] == rows_by_id(local)[lost]["can_hash"]


@pytest.mark.timeout(300)
def test_a_failed_run_is_a_row_with_its_error(tmp_path: Path) -> None:
    (tmp_path / "one_axis.toml").write_text((HERE / "one_axis.toml").read_text())
    (tmp_path / "bad.toml").write_text('[campaign]\nsystem = "one_axis.toml"\nmetrics = ["max_error.1"]\n'
                                       '[sweep]\n"firmware.2.kp" = [1.0, 2.0]\n')
    run_campaign(load_campaign(tmp_path / "bad.toml"), tmp_path / "out", workers=2)
    rows = rows_by_id(tmp_path / "out")
    assert len(rows) == 2
    for r in rows.values():
        assert r["status"] == "failed" and "axis 2 runs no firmware" in r["error"] and r["max_error.1"] == "", r
    assert (tmp_path / "out" / "results.parquet").exists()


@pytest.mark.timeout(900)
def test_ctrl_c_stops_the_campaign_and_a_restart_runs_only_the_rest(tmp_path: Path, run_dir: Path) -> None:
    """Ctrl-C (SIGINT to the campaign's process group) after its first row; the restart runs the other run."""
    import os
    import signal
    import subprocess
    import sys

    from support import wait_for

    out = tmp_path / "out"
    argv = [sys.executable, "-m", "hil.cli.main", "campaign", str(HERE / "tiny.toml"), "--output", str(out),
            "--workers", "1"]
    # SIGINT at its default (a suite started in the background ignores it, and children inherit that)
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        wait_for(lambda: (out / "results.csv").exists() and len(rows_by_id(out)) == 1, 600, "the first row")
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    assert proc.returncode != 0 and len(rows_by_id(out)) == 1
    wait_for(lambda: not list(run_dir.glob("campaign-*")), 60, "the interrupted run's directory to go")
    first = next(iter(rows_by_id(out)))
    seen: list[dict[str, Any]] = []
    run_campaign(load_campaign(HERE / "tiny.toml"), out, workers=1, on_row=lambda r, *_: seen.append(r))
    assert len(seen) == 1 and seen[0]["run_id"] != first and seen[0]["status"] == "ok"
    assert len(rows_by_id(out)) == 2
