"""``hil card`` as a real process: the closed loop with ``hil drive`` and ``hil plant`` in lock-step time,
bit-for-bit repeatable; downloads to a card process; SIGTERM; bad options.

Closed loop (stated figures, checked below): SCARA axis 1 (payload 2 kg, axes 2-4 braked), PID
kp = 80 V/rad, kd = 12 V/(rad/s), ki = 1 V/(rad s) (integral clamp 0.05 V), a 1 rad step at t = 0.
It enters the 1 % band (10 mrad) and stays there within 1.0 s, overshoots less than 2 %, and the
error at 2 s is below 1 mrad, with no drive alarm.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest
from card_helpers import BusFactory, wait_clients, wait_for

from firmware_models import get_model
from hil.canopen.protocol import FunctionCode
from hil.host import axes
from hil.host.transfer import download
from hil.joint_card.converters import volts_to_code
from hil.joint_card.scaling import AxisScale
from hil.memory import CardState, GlobalMemory
from hil.servo_drive import objects as od

PID = {"kp": 80.0, "kd": 12.0, "ki": 1.0, "i_limit": 0.05, "u_max": 10.0}
T = 1e-3
Q = 10e-6  # the lock-step bus's frame latency
STEP = 1.0  # rad
SETTLE_BY = 1.0  # s
BAND = 0.01  # rad
FINAL_ERROR = 1e-3  # rad
OVERSHOOT = 0.02  # fraction of the step


@dataclass
class LoopRun:
    frames: list[tuple[float, int, bytes]]  # main segment, bus time, id, data (t <= duration)
    log: list[tuple[Any, ...]]  # the card's log ring (the first 128 samples: nothing drained it)
    card_out: str
    drive_out: str


def lockstep_loop(processes: Any, run_dir: Path, memory_name: str, duration: float, tag: str) -> LoopRun:
    name = f"{memory_name}{tag}"
    mem = GlobalMemory.create(name, axes=1, sample_period=T)
    try:
        with open(run_dir / f"{name}.log", "wb") as log:
            server = processes.hil("bus", "serve", name, "--mode", "lockstep", "--hold", stdout=log,
                                   stderr=subprocess.STDOUT)
        wait_for(lambda: (run_dir / f"{name}.bus").exists() or server.poll() is not None, 10.0, "no bus")
        assert server.poll() is None
        # in the order `hil up` starts them, each once the ones before it joined: a frame sent while
        # the clock is held reaches only the clients joined by then (the listener first, so it sees
        # the boot-up; the card after its drive, so it never sees the boot-up and sends NMT start once)
        frames: list[tuple[float, int, bytes]] = []
        stop = threading.Event()
        listener = can.Bus(interface="hil", channel=name, client_name="listener")
        plant = processes.hil("plant", "--model", "scara", "--can", f"hil:{name}/mech,timed=true", "--axes", "1",
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        wait_clients(name, 2)
        drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name},timed=true",
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        wait_clients(name, 3)
        card = processes.hil("card", "--axis", "1", "--can", f"hil:{name}", "--memory", name, "--sync-producer",
                             "--duration", str(duration), stdout=subprocess.PIPE, stderr=subprocess.PIPE)

        def listen() -> None:
            while not stop.is_set():
                msg = listener.recv(timeout=0.05)
                if msg is not None:
                    frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

        thread = threading.Thread(target=listen, daemon=True)
        thread.start()
        try:
            wait_clients(name, 4)
            # the card has joined the bus before it starts its download service: wait for its BOOT status
            # (it ignores requests written before it started)
            axes.wait_until(mem, 1, lambda s: s.card_state != CardState.OFF, 30.0)
            # while the clock is held: the card answers the download at once and switches at its first sample
            result = download(mem, 1, "pid", PID, wait_active=False)
            assert result.model_name == "pid"
            axes.set_mode(mem, 1, "POSITION")
            axes.set_setpoint(mem, 1, STEP)
            axes.servo_on(mem, 1)
            with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
                assert ctl.request("release")["ok"]  # type: ignore[attr-defined]
            card_out, card_err = card.communicate(timeout=90)
            assert card.returncode == 0, card_err.decode()
            wait_for(lambda: any(t > duration + 0.01 for t, _, _ in frames[-50:]), 10.0, "the bus stopped")
        finally:
            stop.set()
            thread.join(timeout=5)
            listener.shutdown()
        drive.send_signal(signal.SIGTERM)
        drive_out, _ = drive.communicate(timeout=20)
        plant.send_signal(signal.SIGTERM)
        plant.communicate(timeout=20)
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=10)
        ring = [tuple(e) for e in mem.card(0).log.drain()]
        assert axes.read_status(mem, 1).card_state == CardState.OFF  # the card left cleanly
    finally:
        mem.remove()
        mem.close()
    return LoopRun([f for f in frames if f[0] <= duration + 1e-9], ring, card_out.decode(), drive_out.decode())


@pytest.mark.slow
@pytest.mark.slow
def test_card_drive_and_plant_close_the_loop_on_a_1_rad_step_in_lockstep(
    processes: Any, run_dir: Path, memory_name: str
) -> None:
    run = lockstep_loop(processes, run_dir, memory_name, 2.0, "a")
    scale = AxisScale.for_axis(1)
    pdos = od.DRIVE_PDOS
    feedback, status, absolute = pdos.tpdo(od.ENCODER_COUNTER), pdos.tpdo(od.STATUSWORD), pdos.tpdo(od.POSITION_ACTUAL)
    command = pdos.rpdo(od.ANALOG_COMMAND)
    # the drive's position: its absolute TPDO (10 Hz), and in between the 16-bit counter of every TPDO1
    tpdo1: list[tuple[float, tuple[int, int, int]]] = []  # time, (counter, mV, position unwrapped)
    base: int | None = None
    unbased: tuple[float, int, int] | None = None  # a TPDO1 before the first absolute position
    for t, i, d in run.frames:
        if i == absolute.cob_id(1):
            base = int(absolute.decode(d)[(od.POSITION_ACTUAL, 0)])
            if unbased is not None and unbased[0] == t:  # the first SYNC's TPDO1 and TPDO3: one instant
                tpdo1.append((t, (unbased[1], unbased[2], base)))
            unbased = None
        elif i == feedback.cob_id(1):
            counter, mv = (int(v) for v in feedback.unpack(d))
            if base is None:
                unbased = (t, counter, mv)
            else:
                base += (counter - base % 65536 + 32768) % 65536 - 32768
                tpdo1.append((t, (counter, mv, base)))
    assert len(tpdo1) >= 1990, len(tpdo1)
    assert [f for f in run.frames if f[1] == 0x081] == []  # no EMCY: no alarm
    positions = [(t, scale.from_counts(c)) for t, (_n, _mv, c) in tpdo1]
    words = [(t, int(status.unpack(d)[0])) for t, i, d in run.frames if i == status.cob_id(1)]
    assert words and words[-1][1] & 0x6F == 0x27
    assert all(sw & 0x6F == 0x27 for t, sw in words if t > 0.02)  # OPERATION ENABLED throughout (the
    # statusword TPDO comes on change, at most every 10 ms: servo on shows within two inhibit times)
    outside = [t for t, q in positions if abs(q - STEP) > BAND]
    settle = max(outside)
    assert settle <= SETTLE_BY, f"settled at {settle:.3f} s"
    assert max(q for _, q in positions) <= STEP * (1 + OVERSHOOT)
    assert abs(positions[-1][1] - STEP) <= FINAL_ERROR, positions[-1]
    assert "samples=2000" in run.card_out and "feedback_missing=0" in run.card_out, run.card_out

    # the schedule: SYNC at k*T + q, TPDOs at k*T + 2q, the card's RPDO at k*T + 3q
    syncs = [t for t, i, _ in run.frames if i == FunctionCode.SYNC]
    assert syncs[:3] == pytest.approx([T + Q, 2 * T + Q, 3 * T + Q], abs=1e-9)
    cob = command.cob_id(1)
    rpdo = {round((t - 3 * Q) / T): d for t, i, d in run.frames if i == cob}
    assert all(abs(t - (round(t / T) * T + 3 * Q)) < 1e-9 for t, i, _ in run.frames if i == cob)
    # bit-exact converters over the samples the log ring kept: encoder counts as sent (the counter
    # unwrapped from the absolute base), the A/D code of the speed monitor the drive sent for the same
    # SYNC, the D/A code the card put in its RPDO
    monitor = {round((t - 2 * Q) / T): mv for t, (_n, mv, _c) in tpdo1}
    counts = {round((t - 2 * Q) / T): (n, c) for t, (n, _mv, c) in tpdo1}
    assert len(run.log) == 128
    for entry in run.log:
        _seq, _index, sample_counter, position, setpoint, _velocity, dac_code, adc_code = entry
        k = sample_counter  # sample k answers SYNC k (sent at k*T)
        assert position % 65536 == counts[k][0]  # the card's 16-bit counter
        assert position == counts[k][1]
        assert adc_code == volts_to_code(monitor[k] / 1000.0)[0]
        assert dac_code == command.unpack(rpdo[k])[0]
        assert setpoint == scale.to_counts(STEP)
    assert any(e[6] == 2047 for e in run.log)  # the step saturates the D/A at first


@pytest.mark.slow
@pytest.mark.slow
def test_card_lockstep_runs_are_bit_identical(processes: Any, run_dir: Path, memory_name: str) -> None:
    first = lockstep_loop(processes, run_dir, memory_name, 0.4, "b")
    second = lockstep_loop(processes, run_dir, memory_name, 0.4, "c")
    assert len(first.frames) > 1000
    assert first.frames == second.frames
    assert first.log == second.log


@pytest.mark.slow
@pytest.mark.slow
def test_card_process_downloads_and_stops_on_sigterm(
    processes: Any, run_dir: Path, memory_name: str, start_bus: BusFactory
) -> None:
    name = start_bus()  # paced
    mem = GlobalMemory.create(memory_name, axes=2, sample_period=T)
    try:
        drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name}", "--mech", "inertia",
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        card = processes.hil("card", "--axis", "1", "--can", f"hil:{name}", "--memory", memory_name,
                             "--sync-producer", "--node-id", "0x21", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        axes.wait_until(mem, 1, lambda s: s.servo_active is False and s.drive_state is not None, 10.0)
        for model in ("pid", "adaptive_ct", "state_space"):
            result = download(mem, 1, model, get_model(model).example_params(T), timeout=5.0)
            assert result.active and axes.read_status(mem, 1).model_name == model
        with can.Bus(interface="hil", channel=name) as bus:  # the card's CANopen heartbeat (0x700 + 0x21)
            deadline = time.monotonic() + 5.0
            beat = None
            while time.monotonic() < deadline and beat is None:
                msg = bus.recv(timeout=0.5)
                if msg is not None and msg.arbitration_id == 0x721:
                    beat = bytes(msg.data)
            assert beat == b"\x05"
        card.send_signal(signal.SIGTERM)
        out, err = card.communicate(timeout=10)
        assert card.returncode == 0, err.decode()
        assert out.decode().startswith("card axis 1: samples="), out.decode()
        assert axes.read_status(mem, 1).card_state == CardState.OFF
        drive.send_signal(signal.SIGTERM)
        drive.communicate(timeout=10)
    finally:
        mem.remove()
        mem.close()


@pytest.mark.parametrize(("args", "message"), [
    (["card", "--axis", "1", "--can", "virtual:x", "--memory", "nonesuch"], "no global memory"),
    (["card", "--axis", "0", "--can", "virtual:x", "--memory", "m"], "--axis must be 1..8"),
    (["card", "--axis", "1", "--can", "nonesuch:x", "--memory", "m"], "unknown CAN interface"),
    (["card", "--axis", "1", "--can", "virtual:x", "--memory", "m", "--gear-ratios", "0.01,x"], "comma-separated"),
])
def test_card_cli_refuses_bad_options_in_one_line(args: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, timeout=30)
    assert proc.returncode == 1
    err = proc.stderr.decode().strip()
    assert message in err and len(err.splitlines()) == 1, err
