"""The commands: hil up (detached supervisor), hil status, hil host ..., hil down — as a user types them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hil.host.launcher import Launcher, LaunchError, _alive
from hil.host.system import load_system
from hil.memory import GlobalMemory

pytestmark = pytest.mark.slow


def hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.timeout(300)
def test_up_status_host_down(run_dir: Path) -> None:
    name = f"cli{os.getpid()}"
    state = run_dir / f"{name}.system.json"
    try:
        up = hil("up", "scara", "--name", name)
        assert up.returncode == 0, up.stderr + up.stdout
        assert f"system {name} is up" in up.stdout and "card4" in up.stdout
        nodes = json.loads(state.read_text())["nodes"]
        pids = [n["pid"] for n in nodes]
        assert len(nodes) == 10 and all(_alive(p) for p in pids)  # bus, plant, 4 drives, 4 cards

        st = hil("status", name, "--json")
        assert st.returncode == 0, st.stdout + st.stderr
        status = json.loads(st.stdout)
        assert [c["algorithm"] for c in status["cards"]] == ["pid"] * 4  # downloaded by hil up
        assert status["bus"]["now_ns"] > 0 and status["frames_per_s"] > 1000

        with pytest.raises(LaunchError, match="already up"):
            Launcher(load_system("scara", name), with_cards=False).check_not_running()

        on = hil("host", "servo", "on", "--all", "--name", name)
        assert on.returncode == 0 and on.stdout.count(": on") == 4, on.stdout + on.stderr
        with GlobalMemory.open(name, side="tool") as mem:
            before = [mem.card(n).command.read() for n in range(4)]
        bad_move = hil("host", "move", "1=3.0", "--name", name)
        assert bad_move.returncode == 1
        assert bad_move.stderr.startswith("error: axis 1: target 3 is beyond the joint limits -2..2; refused")
        bad_model = hil("host", "download", "--axis", "2", "nosuchmodel", "--name", name)
        assert bad_model.returncode == 1 and "unknown firmware model 'nosuchmodel'" in bad_model.stderr
        with GlobalMemory.open(name, side="tool") as mem:
            after = [mem.card(n).command.read() for n in range(4)]
            assert mem.card(1).status.read().algorithm_crc != 0
        assert [tuple(b) for b in before] == [tuple(a) for a in after]  # nothing moved, nothing written

        move = hil("host", "move", "1=0.2", "2=-0.2", "--name", name)
        assert move.returncode == 0, move.stderr
        assert "moved axes 1, 2" in move.stdout
    finally:
        down = hil("down", name)
    assert down.returncode == 0 and "stopped system" in down.stdout, down.stdout + down.stderr
    assert not any(_alive(p) for p in pids)
    left = [p.name for p in run_dir.iterdir() if p.name.startswith(name) and not p.name.endswith(".log")]
    assert left == []
    assert "nothing running" in hil("down", name).stdout  # idempotent
