"""hil status shows every timed node's loop figures for a running paced system (SYNC producer,
drive, card, plant): period, late/missed samples, loop time p99/max and its scheduling."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hil.host.processes import loop_path
from hil.realtime import PRIORITY, Role, rt_throttling

pytestmark = pytest.mark.slow

SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"
TIMED = ["plant", "drive1", "card1", "sync"]


def hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "COLUMNS": "200"})


def paced_one_axis(path: Path, name: str) -> Path:
    head, *axes = SCARA.read_text().split("[[axis]]")
    head = (head.replace('name = "scara"', f'name = "{name}"').replace('can = "hil:scara"', f'can = "hil:{name}"')
            .replace('time_mode = "lockstep"', 'time_mode = "paced"'))
    path.write_text("[[axis]]".join([head, axes[0]]))
    return path


def status(name: str) -> dict[str, Any]:
    st = hil("status", name, "--json")
    assert st.returncode in (0, 1), st.stderr  # 1: a problem is listed (a loaded machine), still JSON
    data: dict[str, Any] = json.loads(st.stdout)
    return data


@pytest.mark.timeout(300)
def test_status_shows_each_timed_nodes_loop_figures(run_dir: Path, tmp_path: Path) -> None:
    name = f"loops{os.getpid()}"
    system_file = paced_one_axis(tmp_path / "paced.toml", name)
    try:
        up = hil("up", str(system_file))
        assert up.returncode == 0, up.stderr + up.stdout
        # every timed node publishes once a second: wait until each has published samples
        deadline = time.monotonic() + 60
        while True:
            loops = {row["node"]: row for row in status(name)["loops"]}
            if set(TIMED) <= set(loops) and all(loops[n]["samples"] > 100 for n in TIMED):
                break
            assert time.monotonic() < deadline, loops
            time.sleep(0.2)
        for node in TIMED:
            row = loops[node]
            assert row["period"] == 0.001, row
            assert row["late"] >= 0 and row["missed"] >= 0
            assert row["loop_p99"] is not None and 0 < row["loop_p99"] <= row["loop_max"] < 1.0, row
            assert row["age"] < 3.0, row
            assert loop_path(name, node).exists()
        permitted = os.geteuid() == 0 and (rt_throttling() or 0) > 0
        if permitted:
            assert loops["sync"]["realtime"] == f"FIFO {PRIORITY[Role.SYNC]}, mlock, idle 0 us"
            assert loops["drive1"]["realtime"] == f"FIFO {PRIORITY[Role.DRIVE]}, mlock, idle 0 us"
        # the SYNC producer's samples are its SYNCs, about one per ms of the run so far
        assert loops["sync"]["samples"] >= loops["drive1"]["samples"] - 1500
        table = hil("status", name)
        assert "loops (late/missed since start" in table.stdout, table.stdout
        for node in TIMED:
            assert f"│ {node} " in table.stdout, table.stdout
    finally:
        down = hil("down", name)
    assert down.returncode == 0, down.stdout + down.stderr
    assert not list(run_dir.glob(f"{name}.*.loop.json"))
