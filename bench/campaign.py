"""Campaign bench (issue 15): runs per hour with the local pool at 1 and at 2 workers, and the start-up part.

    .venv/bin/python bench/campaign.py [--runs 4] [--duration 0.5] [--system scara] [--workers 1 2] [--rounds 1]

A small campaign of ``--runs`` runs of the base system (default the 4-axis SCARA that
campaigns/seed000.toml uses): PID, the seed 000 §5 step held ``--duration`` s of bus time, the runs
told apart by their ``seed`` label only, so every run is the same lock-step run and must give the same
CAN-log hash (checked). It runs the campaign through :func:`hil.campaign.engine.run_campaign` (the
local process pool, each run its own child process and system, as ``hil campaign`` does) once per
worker count, into a fresh output directory each time.

Printed per worker count: the campaign's wall time and runs per hour (``runs / wall``); per run the
start-up overhead ``start_s`` (wall s from spawning the run's process to its first logged sample:
imports, the system's processes, firmware downloads, servo on, the settle time) against the run itself
(``wall_s - start_s``: the trajectory, the stop and the metrics); the scaling efficiency
``(runs/hour at N) / (N x runs/hour at 1)``; the machine's load average (``os.getloadavg()``) before
and after each. The figures depend on the load: on a machine others use, say so with them; a load that changes between
the worker counts makes the efficiency meaningless (136 % once here, the load falling from 43 to 27), so
``--rounds N`` measures the worker counts N times in turn (1, 2, 1, 2, ...) and reports the median.
The default finishes in about 1-3 minutes on a quiet 2-core machine, under 10 loaded.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from hil.rundir import scratch_run_dir  # noqa: E402

os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-bench-campaign-")))

import numpy as np  # noqa: E402

from hil.campaign.engine import run_campaign  # noqa: E402
from hil.campaign.run import STATUS_OK  # noqa: E402
from hil.campaign.spec import Campaign, parse_campaign  # noqa: E402


def bench_campaign(runs: int, duration: float, system: str) -> Campaign:
    data: dict[str, Any] = {
        "campaign": {"name": "bench", "system": system, "metrics": ["max_error.1", "final_error.1"], "timeout": 600},
        "fixed": {"controller": "pid", "trajectory": "step", "duration": duration, "settle": 0.02},
        "sweep": {"seed": list(range(runs))},
    }
    return parse_campaign(data, "bench/campaign.py", ROOT)


def load() -> str:
    return "/".join(f"{v:.2f}" for v in os.getloadavg())


def measure(campaign: Campaign, workers: int, out: Path) -> dict[str, Any]:
    before = load()
    t0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    run_campaign(campaign, out, workers=workers, on_row=lambda row, done, total: rows.append(row))
    wall = time.monotonic() - t0
    ok = [r for r in rows if r["status"] == STATUS_OK]
    for r in rows:
        if r["status"] != STATUS_OK:
            print(f"  run {r['run_id'][:8]} failed: {r['error'][:200]}")
    start = np.array([r["start_s"] for r in ok])
    run_wall = np.array([r["wall_s"] for r in ok])
    return {"workers": workers, "wall": wall, "runs": len(rows), "ok": len(ok), "per_hour": len(ok) / wall * 3600.0,
            "start": start, "run": run_wall - start, "emulated": np.array([r["emulated_s"] for r in ok]),
            "hashes": {r["can_hash"] for r in ok}, "load_before": before, "load_after": load()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=4, help="runs per worker count (default 4)")
    parser.add_argument("--duration", type=float, default=0.5, help="s of bus time after the step (default 0.5)")
    parser.add_argument("--system", default="scara", help="base system profile or file (default scara)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="pool sizes (default 1 2)")
    parser.add_argument("--rounds", type=int, default=1, help="measure the pool sizes this many times in turn")
    args = parser.parse_args()
    if not 1 <= args.runs <= 64 or not all(1 <= w <= 16 for w in args.workers) or not 0.01 <= args.duration <= 60 \
            or not 1 <= args.rounds <= 20:
        print("error: --runs 1..64, --workers 1..16 each, --duration 0.01..60, --rounds 1..20", file=sys.stderr)
        return 2
    campaign = bench_campaign(args.runs, args.duration, args.system)
    print(f"campaign bench: {args.runs} runs of {args.system}, PID, a step held {args.duration:g} s of bus time; "
          f"{os.cpu_count()} CPUs; load average (1/5/15 min) {load()}")
    results = []
    with tempfile.TemporaryDirectory(prefix="hil-bench-campaign-out-") as tmp:
        for n, workers in ((n, w) for n in range(args.rounds) for w in args.workers):
            res = measure(campaign, workers, Path(tmp) / f"w{workers}-{n}")
            results.append(res)
            s, r = res["start"], res["run"]
            share = float(np.mean(s / (s + r))) if len(s) else float("nan")
            print(f"workers {workers}: {res['ok']}/{res['runs']} runs ok in {res['wall']:.1f} s wall: "
                  f"{res['per_hour']:.0f} runs/hour; per run start-up (spawn to first sample) mean "
                  f"{np.mean(s):.1f} s (min {np.min(s):.1f}, max {np.max(s):.1f}), the run itself "
                  f"{np.mean(r):.1f} s for {np.mean(res['emulated']):.2f} s of bus time; start-up "
                  f"{100 * share:.0f} % of a run; load {res['load_before']} -> {res['load_after']}")
    rate = {w: float(np.median([r["per_hour"] for r in results if r["workers"] == w])) for w in args.workers}
    for workers, per_hour in rate.items():
        if workers != 1 and rate.get(1, 0.0) > 0:
            eff = per_hour / (workers * rate[1])
            print(f"scaling 1 -> {workers} workers (median of {args.rounds}): x{per_hour / rate[1]:.2f} runs/hour "
                  f"({rate[1]:.0f} -> {per_hour:.0f}), efficiency {100 * eff:.0f} %")
    hashes = set().union(*(r["hashes"] for r in results))
    print(f"CAN-log hashes of the {sum(r['ok'] for r in results)} identical runs: {len(hashes)} distinct "
          + ("(deterministic)" if len(hashes) == 1 else "(NOT deterministic)"))
    return 0 if len(hashes) == 1 and all(r["ok"] == r["runs"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
