"""``hil up uniq``: the seed 002 system from hil/systems/uniq.toml, every node its own process (bus, plant,
three amplifiers, three UNIQ cards, the VME cage's six support modules, SYNC): status shows each card's
sensor structure and each module alive, lock-step runs are bit-identical, a killed support module is
restarted, and a killed amplifier brakes its axis while its card reports it."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can
import pytest
from support import unique_name, wait_for

from hil.host.launcher import Launcher
from hil.host.processes import log_path
from hil.host.status import collect
from hil.host.system import RestartPolicy, System, load_system
from hil.memory import DriveMode, UniqFault
from hil.uniq.params import TORQUE_LSB
from hil.vme.split import RECORD, ModuleKind

AXES = (1, 2, 3)
VME_NODES = {f"vme-{k.value}" for k in ModuleKind}
HASHED_UNTIL = 0.06  # s of bus time whose frames the determinism test hashes (every segment)


def uniq_system(prefix: str, restart: RestartPolicy = RestartPolicy.NEVER) -> System:
    base = load_system("uniq", name=unique_name(prefix))
    return dataclasses.replace(base, supervise=dataclasses.replace(base.supervise, restart=restart,
                                                                   ready_timeout=120.0))


@contextmanager
def launched(system: System, release: bool = True) -> Iterator[Launcher]:
    launcher = Launcher(system, with_cards=True)
    try:
        launcher.start(release=release)
        yield launcher
    finally:
        launcher.stop()


@pytest.mark.slow
def test_hil_up_uniq_starts_amplifiers_and_uniq_cards_and_status_shows_them_alive() -> None:
    name = unique_name("uqup")
    hil = [sys.executable, "-m", "hil.cli.main"]
    up = subprocess.run([*hil, "up", "uniq", "--name", name], capture_output=True, text=True, timeout=180)
    try:
        assert up.returncode == 0, up.stdout + up.stderr

        def status() -> dict[str, Any] | None:
            """hil status once every timed node has published its loop figures (once a wall second)."""
            out = subprocess.run([*hil, "status", "--system", name, "--json"], capture_output=True, text=True,
                                 timeout=60)
            assert out.returncode in (0, 1), out.stderr
            st: dict[str, Any] = json.loads(out.stdout)
            return st if len(st["loops"]) == 2 + 2 * len(AXES) + len(VME_NODES) else None  # plant, amps, cards,
            # the support modules, sync

        def module_seqs(st: dict[str, Any]) -> dict[str, int]:
            return {m: seq for r in st["loops"] if r["node"] in VME_NODES for m, seq in r["modules"].items()}

        st = wait_for(status, 120, "every node's loop figures in hil status")
        modules = module_seqs(st)
        # the support modules alive: every module's sequence number advancing (figures published once a second)
        later = wait_for(lambda: (s := status()) is not None and all(
            module_seqs(s)[m] > seq for m, seq in modules.items()) and s, 120, "the VME cage's modules advancing")
    finally:
        down = subprocess.run([*hil, "down", name], capture_output=True, text=True, timeout=60)
    assert down.returncode == 0, down.stdout + down.stderr
    nodes = {n["name"]: n for n in st["nodes"]}
    want = {"bus", "plant", "sync"} | VME_NODES | {f"amp{a}" for a in AXES} | {f"uniq{a}" for a in AXES}
    assert set(nodes) == want and all(n["alive"] for n in nodes.values()), nodes
    assert not any(n.startswith(("drive", "card")) for n in nodes)  # no seed 000 node in the seed 002 system
    rows = {r["axis"]: r for r in st["uniq"]}
    assert set(rows) == set(AXES) and not st["cards"]
    for r in rows.values():  # the sensor structure advancing between the two reads, no fault, the bus at 80 V
        assert r["seq_moved"] > 0 and not r["stale"] and r["faults"] == [] and abs(r["bus_voltage"] - 80) < 1, r
        assert r["amplifier"] == "on", r
    loops = {r["node"]: r for r in st["loops"]}
    for a in AXES:
        assert loops[f"amp{a}"]["period"] == loops[f"uniq{a}"]["period"] == 125e-6 and loops[f"amp{a}"]["samples"] > 0
    assert not st["problems"], st["problems"]  # and so hil status's exit status was 0
    assert set(modules) == {"io", "observer", "trajectory", "controller", "logger", "storage"}, modules
    assert later  # (and the cage holds the hanging arm: no card reports a fault, checked above)
    # the MMI's monitoring (§4.3): desired positions (the plant's initial pose, held), actual ones, gains
    cage = loops["vme-controller"]["cage"]
    assert cage["axes"] == list(AXES) and cage["mode"] == "current" and cage["kp"] == [2000.0] * 3, cage
    assert all(abs(d - a) < 0.01 for d, a in zip(cage["desired"], cage["actual"], strict=True)), cage
    assert abs(cage["desired"][1] + 1.5707963) <= 1e-6, cage  # one count of the trajectory's record (micro rad)
    # the computed load: the wire carries SYNC alone (the cards and amplifiers are on the amp segment)
    assert st["computed_load"] is not None and [f["name"] for f in st["computed_load"]["frames"]] == ["SYNC"]


def hashed_run(system: System) -> tuple[str, int]:
    """Run the system with a dual-port torque on every axis; the hash of every frame of every segment
    (the CAN wire, amp, mech) up to HASHED_UNTIL of bus time, and how many there were."""
    digest = hashlib.sha256()
    frames = 0
    with launched(system, release=False) as launcher:
        for a, torque in zip(AXES, (30.0, -60.0, 45.0), strict=True):
            launcher.memory.card(a - 1).dpram.write(torque_command=round(torque / TORQUE_LSB),
                                                    drive_mode=DriveMode.CURRENT)
        with can.Bus(interface="hil", channel=system.bus.name, extra_segments="amp+mech") as listener:
            launcher.release()
            while True:
                msg = listener.recv(timeout=60.0)
                assert msg is not None, "no frame for 60 s"
                if msg.timestamp >= HASHED_UNTIL:
                    break
                segment = msg.channel if msg.channel in ("amp", "mech") else "can"  # the wire is named as the bus
                digest.update(f"{round(msg.timestamp * 1e9)} {segment} {msg.arbitration_id:x} "
                              f"{bytes(msg.data).hex()}\n".encode())
                frames += 1
    return digest.hexdigest(), frames


@pytest.mark.slow
def test_lockstep_runs_of_the_uniq_system_are_bit_identical() -> None:
    first, n1 = hashed_run(uniq_system("uqa"))
    second, n2 = hashed_run(uniq_system("uqb"))
    # 3 axes x (sensed + command) x 8 kHz, the shaft and torque frames of 1 ms, SYNC: thousands of frames
    assert n1 == n2 and n1 > 2000 and first == second, (n1, n2)


@pytest.mark.slow
def test_a_killed_support_module_is_restarted_and_its_record_advances_again() -> None:
    system = uniq_system("uqm", RestartPolicy.ALWAYS)
    with launched(system) as launcher:
        record = launcher.memory.view(f"vme{RECORD[ModuleKind.OBSERVER]}")
        wait_for(lambda: record.seq > 10, 120, "the observer's record advancing")
        node = launcher.node("vme-observer")
        old = node.proc
        assert old is not None
        old.send_signal(signal.SIGKILL)
        old.wait(timeout=30)
        wait_for(lambda: launcher.poll() and node.proc is not None and node.proc.pid != old.pid, 60,
                 "the supervision restarting vme-observer")
        seq = record.seq
        wait_for(lambda: record.seq > seq + 10, 120, "the restarted observer's record advancing")
        assert node.restarts == 1
        assert launcher.memory.view(f"vme{RECORD[ModuleKind.CONTROLLER]}").seq > 10  # the others ran on


@pytest.mark.slow
def test_a_killed_amplifier_brakes_its_axis_and_its_card_reports_it() -> None:
    system = dataclasses.replace(uniq_system("uqk"), vme=None)  # the test writes the dual-port torque itself
    with launched(system) as launcher:
        mem = launcher.memory
        sensors = mem.card(0).sensors
        mem.card(0).dpram.write(torque_command=round(40.0 / TORQUE_LSB))  # the waist turns (no gravity)
        wait_for(lambda: sensors.read().phys.coarse_resolver > 0.001, 120, "the waist turning")
        assert not sensors.read().fault_status & UniqFault.AMPLIFIER_OFF
        proc = launcher.node("amp1").proc
        assert proc is not None
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        # the card goes on sampling on its own grid (its record advances) and reports the amplifier off
        seq = sensors.read().seq
        wait_for(lambda: sensors.read().fault_status & UniqFault.AMPLIFIER_OFF, 120, "AMPLIFIER_OFF on card 1")
        wait_for(lambda: sensors.read().seq > seq + 100, 120, "card 1 sampling without its amplifier")
        # the plant hears no torque from axis 1 for DRIVE_LOST_AFTER and brakes it; the other axes run on
        plant_log = log_path(system.name, "plant")
        wait_for(lambda: "axis 1: no frame from its drive" in plant_log.read_text(errors="replace"), 120,
                 "the plant braking axis 1")
        st = collect(system.name, probe=0.0)
        rows = {r.axis: r for r in st.uniq}
        assert "AMPLIFIER_OFF" in rows[1].faults and rows[2].faults == [] and rows[3].faults == []
        assert [rows[a].amplifier for a in AXES] == ["dead", "on", "on"]
        assert any(p.startswith("amp1 ") and "not running" in p for p in st.problems), st.problems
        for other in (2, 3):
            assert not mem.card(other - 1).sensors.read().fault_status & UniqFault.AMPLIFIER_OFF
