"""Two systems side by side, each under a name and in a run directory of its own (as two ``hil demo``
runs are), and a bare ``hil down`` that stops only the default system: neither of them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hil.cli.demo import system_name
from hil.host.processes import alive

pytestmark = pytest.mark.slow

SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"


def hil(*args: str, run: Path, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "HIL_RUN_DIR": str(run)})


def one_axis(path: Path) -> Path:
    head, *axes = SCARA.read_text().split("[[axis]]")
    path.write_text("[[axis]]".join([head, axes[0]]))
    return path


def supervisor_alive(run: Path, name: str) -> bool:
    state = json.loads((run / f"{name}.system.json").read_text())
    return alive(int(state["supervisor_pid"])) and all(alive(int(n["pid"])) for n in state["nodes"])


@pytest.mark.timeout(400)
def test_two_systems_up_at_once_and_a_bare_down_stops_neither(run_dir: Path, tmp_path: Path) -> None:
    system_file = one_axis(tmp_path / "one.toml")
    runs = [Path(tempfile.mkdtemp(prefix="own-", dir=run_dir)) for _ in range(2)]
    names = [system_name("a"), system_name("b")]
    assert names[0] != names[1]
    pairs = list(zip(runs, names, strict=True))
    try:
        ups = [subprocess.Popen([sys.executable, "-m", "hil.cli.main", "up", str(system_file), "--name", name],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, "HIL_RUN_DIR": str(run)}) for run, name in pairs]
        for up, name in zip(ups, names, strict=True):
            out, _ = up.communicate(timeout=300)
            assert up.returncode == 0 and f"system {name} is up" in out, out
        assert all(supervisor_alive(run, name) for run, name in pairs)  # both up at once

        bare = hil("down", run=run_dir)  # the test's own run directory: its default system only
        assert bare.returncode == 0 and bare.stdout.startswith("scara: nothing running"), bare.stdout
        every = hil("down", "--all", run=run_dir)
        assert every.returncode == 0 and every.stdout == "", every.stdout
        beside = hil("down", run=runs[0])  # in the first system's directory: not the default, only listed
        assert f"also up, not stopped: {names[0]}" in beside.stdout, beside.stdout
        assert all(supervisor_alive(run, name) for run, name in pairs)

        for run, name in pairs:
            st = hil("status", name, "--json", run=run)
            assert json.loads(st.stdout)["state"] == "running", st.stdout + st.stderr
    finally:
        downs = [hil("down", name, run=run) for run, name in pairs]
        for run in runs:
            shutil.rmtree(run, ignore_errors=True)
    assert all(d.returncode == 0 and "stopped system" in d.stdout for d in downs), [d.stdout for d in downs]
