"""The commands: hil up (detached supervisor), hil status, hil host ..., hil down — as a user types them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from scipy.io import loadmat

from hil.host.launcher import Launcher, LaunchError
from hil.host.processes import alive
from hil.host.system import load_system
from hil.memory import GlobalMemory

pytestmark = pytest.mark.slow


def hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"


def two_axis_scara(path: Path, name: str) -> Path:
    """scara.toml with joints 1 and 2 only (the plant brakes 3 and 4): fewer processes, a quicker test."""
    head, *axes = SCARA.read_text().split("[[axis]]")
    path.write_text("[[axis]]".join([head.replace('name = "scara"', f'name = "{name}"')
                                     .replace('can = "hil:scara"', f'can = "hil:{name}"'), *axes[:2]]))
    return path


@pytest.mark.timeout(300)
def test_up_status_host_down(run_dir: Path, tmp_path: Path) -> None:
    name = f"cli{os.getpid()}"
    system_file = two_axis_scara(tmp_path / "two.toml", name)
    state = run_dir / f"{name}.system.json"
    pids: list[int] = []
    try:
        up = hil("up", str(system_file))
        assert up.returncode == 0, up.stderr + up.stdout
        assert f"system {name} is up" in up.stdout and "card2" in up.stdout
        nodes = json.loads(state.read_text())["nodes"]
        pids = [n["pid"] for n in nodes]
        assert len(nodes) == 7 and all(alive(p) for p in pids)  # bus, plant, 2 drives, 2 cards, sync

        st = hil("status", name, "--json")
        assert st.returncode == 0, st.stdout + st.stderr
        status = json.loads(st.stdout)
        assert [c["algorithm"] for c in status["cards"]] == ["pid"] * 2  # downloaded by hil up
        assert status["bus"]["now_ns"] > 0 and status["frames_per_s"] > 1000

        with pytest.raises(LaunchError, match="already up"):
            Launcher(load_system(system_file), with_cards=False).check_not_running()

        on = hil("host", "servo", "on", "--all", "--system", str(system_file))
        assert on.returncode == 0 and on.stdout.count(": on") == 2, on.stdout + on.stderr
        with GlobalMemory.open(name, side="tool") as mem:
            before = [mem.card(n).command.read() for n in range(2)]
        bad_move = hil("host", "move", "1=3.0", "--system", str(system_file))
        assert bad_move.returncode == 1
        assert bad_move.stderr.startswith("error: axis 1: target 3 is beyond the joint limits -2..2; refused")
        bad_model = hil("host", "download", "--axis", "2", "nosuchmodel", "--system", str(system_file))
        assert bad_model.returncode == 1 and "unknown firmware model 'nosuchmodel'" in bad_model.stderr
        with GlobalMemory.open(name, side="tool") as mem:
            after = [mem.card(n).command.read() for n in range(2)]
            before_crc = mem.card(1).status.read().algorithm_crc
            assert before_crc != 0
        assert [tuple(b) for b in before] == [tuple(a) for a in after]  # nothing moved, nothing written

        move = hil("host", "move", "1=0.2", "2=-0.2", "--system", str(system_file))
        assert move.returncode == 0, move.stderr
        assert "moved axes 1, 2" in move.stdout

        mat, can_log = tmp_path / "hold.mat", tmp_path / "hold.log"
        logged = hil("host", "log", "--duration", "0.2", "--signals", "position1,error2,card0.status.cycles_used",
                     "--output", str(mat), "--can-log", str(can_log), "--system", str(system_file))
        assert logged.returncode == 0, logged.stderr
        cols = loadmat(mat)
        assert cols["position1"].shape == (200, 1) and abs(float(cols["position1"][-1, 0]) - 0.2) < 0.01
        assert (tmp_path / "hold.csv").read_text().startswith("t,k,position1,error2,card0.status.cycles_used\n")
        syncs = [line for line in can_log.read_text().splitlines() if " 080#" in line]
        assert 195 <= len(syncs) <= 205  # every SYNC of the 0.2 s

        # the supervisor of hil up restarts a killed card and downloads its algorithm again
        card2 = next(n for n in nodes if n["name"] == "card2")
        os.kill(card2["pid"], signal.SIGKILL)
        deadline = time.monotonic() + 90
        while True:
            snap = json.loads(state.read_text())
            events = [e["what"] for e in snap["events"] if e["node"] == "card2"]
            if any("re-attached" in e for e in events):
                break
            assert time.monotonic() < deadline, events
            time.sleep(0.1)
        assert any("SIGKILL" in e for e in events) and any("restarted as pid" in e for e in events), events
        new = next(n for n in snap["nodes"] if n["name"] == "card2")
        assert new["restarts"] == 1 and new["pid"] != card2["pid"] and alive(new["pid"])
        pids.append(new["pid"])
        with GlobalMemory.open(name, side="tool") as mem:
            deadline = time.monotonic() + 30
            while not (mem.card(1).status.read().drive_state & 0x4):  # its drive reset and enabled again
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert mem.card(1).status.read().algorithm_crc == before_crc
    finally:
        down = hil("down", name)
    assert down.returncode == 0 and "stopped system" in down.stdout, down.stdout + down.stderr
    assert not any(alive(p) for p in pids)
    left = [p.name for p in run_dir.iterdir() if p.name.startswith(name) and not p.name.endswith(".log")]
    assert left == []
    assert "nothing running" in hil("down", name).stdout  # idempotent
