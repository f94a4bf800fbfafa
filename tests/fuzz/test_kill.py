"""A SIGKILL per process kind in a running system (issue 12): each death is seen and handled.

Already elsewhere: a killed card (tests/host/test_host_supervise.py, tests/host/test_host_cli.py), a
killed bus server seen by its clients (tests/bus/test_bus_robust.py), the supervisor's rules with
stand-in processes (tests/host/test_host_supervision.py). Here, in a real lock-step system of two axes:
a killed drive, plant, SYNC producer and bus server, and a killed ``hil up`` supervisor seen by
``hil status``. Every wait is on a condition, in bus time where the system has a clock.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from support import pid_alive, wait_for

from hil.host.session import Host
from hil.host.system import System, load_system
from hil.servo_drive.alarms import Alarm

pytestmark = pytest.mark.slow

HIL = [sys.executable, "-m", "hil.cli.main"]


def two_axes(tag: str) -> System:
    base = load_system("scara", name=f"k{tag}{os.getpid()}")
    return dataclasses.replace(base, axes=base.axes[:2])


@pytest.fixture
def host(request: pytest.FixtureRequest) -> Iterator[Host]:
    """A 2-axis lock-step system under supervision, servos on."""
    with Host.up(two_axes(request.node.name[5:9])) as h:
        h.servo_on(timeout=5.0)
        h.run(0.05)
        yield h
    assert h.launcher is not None
    assert not any(pid_alive(n.pid) for n in h.launcher.nodes if n.pid), "a node outlived the system"


def sigkill(host: Host, node: str) -> int:
    assert host.launcher is not None
    pid = host.launcher.node(node).pid
    assert pid is not None and pid_alive(pid)
    os.kill(pid, signal.SIGKILL)
    wait_for(lambda: not pid_alive(pid), 10, f"{node} (pid {pid}) dying")
    return pid


def events(host: Host, node: str) -> list[str]:
    assert host.launcher is not None
    return [e.what for e in host.launcher.events if e.node == node]


def restarted(host: Host, node: str, old_pid: int) -> bool:
    assert host.launcher is not None
    n = host.launcher.node(node)
    return n.restarts >= 1 and n.pid not in (None, old_pid) and pid_alive(n.pid or 0)


def test_killed_drive_is_restarted_then_a_killed_plant_faults_the_drives_by_emcy(host: Host) -> None:
    """One system, two deaths in turn (a system start costs more than both checks)."""
    # a drive: its card sees it gone, the other axis runs on, the supervisor restarts it, the axis comes back
    old = sigkill(host, "drive1")
    host.run_until(lambda: not host.servo_is_on(1), 1.0, "the card of axis 1 seeing its drive gone")
    assert host.servo_is_on(2) and not host.drive_faulted(2), "the other axis stopped"
    host.run_until(lambda: restarted(host, "drive1", old), 10.0, "drive1 restarted", wall_timeout=60.0)
    assert any("SIGKILL" in e for e in events(host, "drive1")), events(host, "drive1")
    host.reset([1])
    host.servo_on([1], timeout=5.0)
    assert host.servo_is_on(1) and host.servo_is_on(2)

    # the plant: every drive's feedback freezes, each trips its encoder alarm and says so by EMCY
    t_kill = host.instant
    sigkill(host, "plant")
    host.run_until(lambda: all(host.drive_faulted(a) for a in (1, 2)), 1.0, "both drives in FAULT")
    for axis in (1, 2):
        node = host.system.axis(axis).drive_node
        alarms = [e for e in host.nodes[node].emcys if e.time > t_kill]
        assert any(e.alarm == Alarm.ENCODER.number for e in alarms), (axis, alarms)
    assert any("SIGKILL" in e for e in events(host, "plant")), events(host, "plant")


def test_killed_sync_producer_is_restarted_and_sync_resumes(host: Host) -> None:
    system = host.system
    old = sigkill(host, "sync")
    host.run_until(lambda: restarted(host, "sync", old), 10.0, "the SYNC producer restarted", wall_timeout=60.0)
    # the clock runs on while the new process starts (the drives see SYNC lost, as they would): SYNC
    # resumes once it has joined the bus
    assert host.launcher is not None
    host.run_until(lambda: "sync" in host.launcher.joined(), 30.0, "the SYNC producer rejoined", wall_timeout=60.0)
    with can.Bus(interface="hil", channel=system.bus.name, client_name="kill-sync-listener",
                 can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}]) as listener:
        seen: list[float] = []

        def syncs() -> bool:
            while (msg := listener.recv(timeout=0)) is not None:
                seen.append(msg.timestamp)
            return len(seen) >= 10

        host.run_until(syncs, 1.0, "10 SYNCs after the restart")
    assert any("SIGKILL" in e for e in events(host, "sync")), events(host, "sync")


def test_killed_bus_server_stops_the_system_without_futile_restarts() -> None:
    system = two_axes("bus")
    with Host.up(system) as host:
        assert host.launcher is not None
        launcher = host.launcher
        host.servo_on(timeout=5.0)
        bus_pid = launcher.node("bus").pid
        assert bus_pid is not None
        os.kill(bus_pid, signal.SIGKILL)
        wait_for(lambda: all(not pid_alive(n.pid or 0) for n in launcher.nodes), 30,
                 "every node ending after the bus server's death")
        assert all(n.restarts == 0 for n in launcher.nodes), [(n.name, n.restarts) for n in launcher.nodes]
        with pytest.raises(can.CanError):
            host.run(0.01)
    run_dir = Path(os.environ["HIL_RUN_DIR"])
    for leftover in (f"{system.bus.name}.bus", f"{system.bus.name}.bus.json"):  # a SIGKILLed server's files
        (run_dir / leftover).unlink(missing_ok=True)
    for path in run_dir.glob(f"{system.bus.name}*.shm"):
        path.unlink(missing_ok=True)


def one_axis_file(tmp_path: Path) -> Path:
    """The shipped SCARA profile cut to its first axis (a lighter system for ``hil up``)."""
    text = (Path(__file__).resolve().parents[2] / "hil" / "systems" / "scara.toml").read_text()
    second = text.index("\n[[axis]]", text.index("\n[[axis]]") + 1)
    path = tmp_path / "one_axis.toml"
    path.write_text(text[:second] + "\n")
    return path


def test_killed_supervisor_shows_in_hil_status(tmp_path: Path) -> None:
    name = f"ksup{os.getpid()}"
    up = subprocess.run([*HIL, "up", str(one_axis_file(tmp_path)), "--name", name], capture_output=True, text=True,
                        timeout=120)
    try:
        assert up.returncode == 0, up.stderr
        state = json.loads((Path(os.environ["HIL_RUN_DIR"]) / f"{name}.system.json").read_text())
        pid = int(state["supervisor_pid"])
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: not pid_alive(pid), 10, "the supervisor dying")
        out = subprocess.run([*HIL, "status", name, "--json"], capture_output=True, text=True, timeout=60)
        problems = json.loads(out.stdout).get("problems", [])
        assert any("supervisor" in p and str(pid) in p for p in problems), (out.stdout[-2000:], out.stderr)
    finally:
        down = subprocess.run([*HIL, "down", name], capture_output=True, text=True, timeout=120)
        assert down.returncode == 0, down.stderr
