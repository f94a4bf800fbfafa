"""Supervision gaps (issue 12), without a whole system: the launcher's nodes are stand-in processes
that only sleep, so each failure is made exactly, by killing one of them.

* no futile restarts: once the bus server is gone, no drive, card or SYNC producer is restarted;
* ``poll()`` never waits for a card's re-attach: a second failure meanwhile is seen at the next poll;
* ``hil status`` names a dead supervisor, and a bus client the lock-step clock is stalled on.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest

from hil.host.launcher import Launcher
from hil.host.processes import NodeState, state_path
from hil.host.status import collect, stalled_clients
from hil.host.supervisor import Reattach, reattach_in_thread
from hil.host.system import load_system
from hil.memory import GlobalMemory, SystemState

SLEEPER = [sys.executable, "-c", "import time; time.sleep(600)"]


@pytest.fixture
def launcher(request: pytest.FixtureRequest) -> Iterator[Launcher]:
    """A 1-axis system whose nodes sleep, marked up (its memory created, no bus process of its own)."""
    base = load_system("scara", name=f"sup{os.getpid()}-{request.node.name[-12:].strip('[]_')}")
    supervise = dataclasses.replace(base.supervise, ready_timeout=300.0)
    system = dataclasses.replace(base, axes=base.axes[:1], supervise=supervise)
    launcher = Launcher(system, with_cards=True)
    launcher.memory = GlobalMemory.create(system.memory, axes=1, sample_period=system.sample_period,
                                          card_layout=system.layout)
    for node in launcher.nodes:
        node.argv = list(SLEEPER)
        launcher.spawn(node)
    launcher.state = SystemState.RUNNING
    try:
        yield launcher
    finally:
        launcher.stop()


def kill(launcher: Launcher, name: str) -> None:
    proc = launcher.node(name).proc
    assert proc is not None
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


def events(launcher: Launcher, node: str) -> list[str]:
    return [e.what for e in launcher.events if e.node == node]


def test_nothing_is_restarted_once_the_bus_is_gone(launcher: Launcher) -> None:
    kill(launcher, "bus")
    kill(launcher, "drive1")
    kill(launcher, "card1")
    assert launcher.poll() == []
    assert launcher.state is SystemState.FAULT
    for name in ("drive1", "card1"):
        node = launcher.node(name)
        assert node.restarts == 0 and node.state is NodeState.EXITED, (name, node)
        assert any("the bus is gone" in e for e in events(launcher, name)), events(launcher, name)
    assert launcher.node("sync").state is NodeState.RUNNING  # alive: left alone


def test_poll_goes_on_while_a_card_is_re_attached(launcher: Launcher) -> None:
    launcher.on_restart = reattach_in_thread(launcher)
    kill(launcher, "card1")
    assert [n.name for n in launcher.poll()] == ["card1"]
    # the restarted card (a sleeper) never writes a status: its re-attach waits, the supervision does not
    helpers = [t for t in launcher.helpers if isinstance(t, Reattach)]
    assert len(helpers) == 1 and helpers[0].is_alive()
    assert not any("re-attach" in e for e in events(launcher, "card1"))
    kill(launcher, "drive1")
    assert [n.name for n in launcher.poll()] == ["drive1"]  # the second failure, at the next poll
    assert any("SIGKILL" in e for e in events(launcher, "drive1"))
    assert helpers[0].is_alive()
    launcher.stop()  # stop() ends the waiting re-attach
    assert not helpers[0].is_alive()


def test_status_names_a_dead_supervisor(run_dir: object) -> None:
    name = f"deadsup{os.getpid()}"
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(timeout=30)
    path = state_path(name)
    path.write_text(json.dumps({"name": name, "state": "running", "supervisor_pid": gone.pid, "nodes": [],
                                "bus": f"hil:{name}", "memory": name}))
    try:
        st = collect(name, probe=0.0)
    finally:
        path.unlink()
    assert any(f"the supervisor (pid {gone.pid}) is not running" in p for p in st.problems), st.problems


def test_status_names_a_client_the_clock_is_stalled_on() -> None:
    info = {"clients": [{"name": "card2-4242", "id": 7, "stalled_s": 2.6}, {"name": "drive1-17", "id": 3},
                        {"name": "sync-99", "id": 5, "stalled_s": 0.4}]}
    problems = stalled_clients(info)
    assert len(problems) == 1 and "card2-4242" in problems[0] and "2.6 s" in problems[0], problems
    assert stalled_clients(None) == [] and stalled_clients({"clients": []}) == []
