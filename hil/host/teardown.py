"""Stopping a system from any process (``hil down``) and removing what it leaves in the run directory.

    from hil.host.teardown import down
    down("scara")          # ask its supervisor to stop it, else kill what its state file lists

A system is found by its state file, ``run_dir()/NAME.system.json``; only the processes it lists
that are still hil processes are signalled, and only the files of that system are removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from typing import Any

from hil.bus.spec import parse_bus_spec
from hil.errors import ConfigError
from hil.host.processes import alive, bus_files, is_hil_process, state_path
from hil.host.system import System
from hil.rundir import run_dir


def remove_files(system: System) -> None:
    """Remove the memory, the bus files, the state file and the loop figures of ``system``."""
    from hil.memory import remove

    remove(system.memory)
    if system.bus.emulated:
        for path in bus_files(system.bus.name):
            path.unlink(missing_ok=True)
    state_path(system.name).unlink(missing_ok=True)
    for tmp in run_dir().glob(f".{system.name}.system.json.*.tmp"):
        tmp.unlink(missing_ok=True)
    remove_loop_files(system.name)


def remove_loop_files(name: str) -> list[str]:
    """Remove the loop figures a system's nodes left (a killed node cannot remove its own)."""
    gone = []
    for path in [*run_dir().glob(f"{name}.*.loop.json"), *run_dir().glob(f".{name}.*.loop.json.*.tmp")]:
        path.unlink(missing_ok=True)
        gone.append(path.name)
    return gone


def running_systems() -> list[str]:
    """The systems that have a state file in the run directory (up, or left behind by a killed supervisor)."""
    return sorted(p.name[: -len(".system.json")] for p in run_dir().glob("*.system.json"))


def read_state(name: str) -> dict[str, Any]:
    """The state file of system ``name`` (empty when there is none or it cannot be read)."""
    path = state_path(name)
    with contextlib.suppress(OSError, ValueError):
        state = json.loads(path.read_text())
        if isinstance(state, dict):
            return state
    return {}


def bus_name_of(state: dict[str, Any], name: str) -> str:
    """The emulated bus's name a state file names (the system's own name when it does not say)."""
    try:
        return parse_bus_spec(str(state.get("bus", f"hil:{name}"))).channel
    except ConfigError:
        return name


def _wait_gone(pids: list[int], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.02)


def down(name: str, timeout: float = 15.0) -> list[str]:
    """Stop system ``name`` from any process: ask its supervisor, else kill what its state file lists.

    Returns what was done (one line each); idempotent (nothing running: an empty list).
    """
    from hil.memory import memory_path, remove

    done: list[str] = []
    path = state_path(name)
    state = read_state(name)
    sup = int(state.get("supervisor_pid") or 0)
    if sup and sup != os.getpid() and alive(sup) and is_hil_process(sup):
        os.kill(sup, signal.SIGTERM)
        _wait_gone([sup], timeout)
        if alive(sup):
            os.kill(sup, signal.SIGKILL)
            done.append(f"supervisor {sup} did not stop in {timeout:g} s: killed")
        else:
            done.append(f"stopped system {name} (supervisor {sup})")
    pids = [int(n["pid"]) for n in state.get("nodes", []) if n.get("pid")]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        live = [p for p in pids if alive(p) and is_hil_process(p)]
        for pid in live:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
            done.append(f"sent {sig.name} to {pid}")
        _wait_gone(live, 3.0)
    memory = str(state.get("memory", name))
    if memory_path(memory).exists():
        remove(memory)
        done.append(f"removed memory {memory}")
    for leftover in [*bus_files(bus_name_of(state, name)), path]:
        if leftover.exists():
            leftover.unlink(missing_ok=True)
            done.append(f"removed {leftover.name}")
    done += [f"removed {gone}" for gone in remove_loop_files(name)]
    return done
