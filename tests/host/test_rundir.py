"""Where the run directory is: $HIL_RUN_DIR, else $XDG_RUNTIME_DIR/hil, else in memory (/dev/shm) where the
machine has it, else /tmp; always private (0700)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from hil import rundir


def test_the_order_of_the_choices(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(rundir, "SHM", shm)
    monkeypatch.delenv(rundir.ENV_VAR, raising=False)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    assert rundir.run_dir() == shm / f"hil-{os.getuid()}"  # in memory: no filesystem journal under the mappings
    monkeypatch.setattr(rundir, "SHM", tmp_path / "no-such-dir")
    assert rundir.run_dir(create=False) == Path(f"/tmp/hil-{os.getuid()}")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    assert rundir.run_dir() == tmp_path / "xdg" / "hil"
    monkeypatch.setenv(rundir.ENV_VAR, str(tmp_path / "own"))
    made = rundir.run_dir()
    assert made == tmp_path / "own" and stat.S_IMODE(made.stat().st_mode) == 0o700


def test_a_scratch_directory_is_new_private_and_inside_the_run_directory(monkeypatch: pytest.MonkeyPatch,
                                                                         tmp_path: Path) -> None:
    monkeypatch.setenv(rundir.ENV_VAR, str(tmp_path / "run"))
    a, b = rundir.scratch_run_dir("t-"), rundir.scratch_run_dir("t-")
    assert a != b and a.parent == b.parent == tmp_path / "run" and a.name.startswith("t-")
    assert stat.S_IMODE(a.stat().st_mode) == 0o700
