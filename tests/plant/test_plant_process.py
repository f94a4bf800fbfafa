"""The plant process on a bus: python-can's in-process ``virtual`` bus (threads) for the loop logic,
and the real ``hil plant`` command line on the emulated ``hil`` bus."""

from __future__ import annotations

import itertools
import math
import os
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import start_bus_process, stop_process, unique_name, wait_clients, wait_for

from hil.bus import open_bus
from hil.errors import ConfigError
from hil.plant import Plant, Scara, Uniq
from hil.plant.link import BRAKE_ID_BASE, SHAFT_ID_BASE, TORQUE_ID_BASE, brake_frame, parse_shaft, torque_frame
from hil.plant.process import DRIVE_LOST_AFTER, PlantProcess

_names = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"plant-{os.getpid()}-{next(_names)}"


@pytest.fixture
def pair(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    plant_bus = open_bus(f"virtual:{channel}")
    drive_bus = open_bus(f"virtual:{channel}")
    try:
        yield plant_bus, drive_bus
    finally:
        plant_bus.shutdown()
        drive_bus.shutdown()


def drain(bus: can.BusABC, timeout: float = 0.0) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=timeout)) is not None:
        out.append(msg)
    return out


def test_step_sends_every_axis_and_applies_held_torque(pair: tuple[can.BusABC, can.BusABC]) -> None:
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Scara(), q0=[0.0, 0.0, 0.175, 0.0]), period=1e-3)
    process.start()
    first = [m for m in (drive_bus.recv(timeout=1.0) for _ in range(4)) if m is not None]
    assert sorted(m.arbitration_id for m in first) == [SHAFT_ID_BASE + a for a in (1, 2, 3, 4)]
    assert all(s is not None and s.velocity == 0.0 for s in map(parse_shaft, first))
    drive_bus.send(torque_frame(1, 0.02))  # 2 N*m at joint 1: ~0.4 rad/s^2, far from the stop for seconds
    deadline = time.monotonic() + 5.0
    while process.stats.torque_frames == 0 and time.monotonic() < deadline:
        process.step()
    assert process.stats.torque_frames == 1
    for _ in range(20):
        process.step()
    q, v = process.plant.q, process.plant.v
    assert v[0] > 0.0 and q[0] < 1.0, (q, v, process.stats)
    assert v[1] < 0.0, (q, v, process.stats)  # the reaction on the free elbow, through H12
    states = {s.axis: s for s in map(parse_shaft, drain(drive_bus)) if s is not None}
    assert states[1].angle == pytest.approx(process.plant.q[0] * 100)
    assert states[1].velocity == pytest.approx(process.plant.v[0] * 100)
    assert states[3].angle == pytest.approx(0.175 * 200)


def test_torque_is_held_over_the_period_like_the_offline_plant(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Handling frames directly (no clock): the process's plant equals a plant stepped by hand."""
    plant_bus, _ = pair
    process = PlantProcess(plant_bus, Plant(Uniq(), q0=[0.0, 0.3, 0.2]), period=1e-3)
    twin = Plant(Uniq(), q0=[0.0, 0.3, 0.2])
    torques = [(1, 0.5), (2, 3.0), (3, 1.0)]
    for axis, t in torques:
        process.handle_frame(torque_frame(axis, t))
        twin.set_motor_torque(axis - 1, t)
    for _ in range(50):
        process.plant.advance(1e-3)
        twin.advance(1e-3)
    assert process.plant.q == twin.q and process.plant.v == twin.v
    assert process.stats.torque_frames == 3


BAD_FRAMES = [
    can.Message(arbitration_id=TORQUE_ID_BASE + 1, is_extended_id=False, data=b"\x00" * 4),  # short
    can.Message(arbitration_id=TORQUE_ID_BASE + 1, is_extended_id=False, data=b"\x00" * 7),
    can.Message(arbitration_id=TORQUE_ID_BASE + 1, is_extended_id=False, is_fd=True, data=b"\x00" * 12),  # long
    can.Message(arbitration_id=TORQUE_ID_BASE + 1, is_extended_id=True, data=struct.pack("<d", 1.0)),
    can.Message(arbitration_id=TORQUE_ID_BASE + 1, is_extended_id=False, is_remote_frame=True, dlc=8),
    can.Message(arbitration_id=0x000, is_extended_id=False, is_error_frame=True, data=b""),
    can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),  # a SYNC
    can.Message(arbitration_id=SHAFT_ID_BASE + 1, is_extended_id=False, is_fd=True, data=b"\x00" * 16),
    can.Message(arbitration_id=TORQUE_ID_BASE, is_extended_id=False, data=struct.pack("<d", 1.0)),  # axis 0
]


def test_bad_frames_are_counted_and_ignored(pair: tuple[can.BusABC, can.BusABC]) -> None:
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Scara(), q0=[0.0, 0.0, 0.175, 0.0]), period=1e-3)
    stop = threading.Event()
    worker = threading.Thread(target=process.run, args=(stop,), daemon=True)
    worker.start()
    try:
        for msg in BAD_FRAMES:
            drive_bus.send(msg)
        drive_bus.send(torque_frame(9, 1.0))  # well formed, but no such axis on this plant
        drive_bus.send(torque_frame(2, math.nan))
        drive_bus.send(torque_frame(2, math.inf))
        drive_bus.send(torque_frame(2, -2e4))  # beyond MAX_MOTOR_TORQUE
        deadline = time.monotonic() + 5.0
        stats = process.stats
        while stats.ignored_frames + stats.unknown_axis + stats.bad_values < len(BAD_FRAMES) + 4:
            assert time.monotonic() < deadline, stats
            time.sleep(0.01)
        periods = stats.periods
        time.sleep(0.05)
        assert stats.periods > periods  # still running
    finally:
        stop.set()
        worker.join(timeout=5.0)
    assert not worker.is_alive()
    assert (stats.ignored_frames, stats.unknown_axis, stats.bad_values, stats.torque_frames) == (
        len(BAD_FRAMES), 1, 3, 0)
    assert process.plant.q[:2] == [0.0, 0.0] and process.plant.tau_motor == [0.0] * 4
    assert all(math.isfinite(x) for x in process.plant.q + process.plant.v)


def test_run_stops_at_a_deadline_and_counts_periods(pair: tuple[can.BusABC, can.BusABC]) -> None:
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Uniq()), period=2e-3, axes=[11, 12, 13])
    t0 = process.timebase.now()
    stats = process.run(until=t0 + 0.2)
    assert 90 <= stats.periods <= 101
    assert process.plant.time == pytest.approx(stats.periods * 2e-3)
    ids = {m.arbitration_id for m in drain(drive_bus)}
    assert ids == {SHAFT_ID_BASE + a for a in (11, 12, 13)}
    assert stats.compute_max_s > 0.0


def test_drive_in_the_loop_holds_the_uniq_arm_against_gravity(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A PD drive in another thread, on the shaft frames only: the arm stays near its set point."""
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Uniq(), q0=[0.0, 0.3, 0.5]), period=1e-3)
    stop = threading.Event()
    worker = threading.Thread(target=process.run, args=(stop,), daemon=True)
    target = {1: 0.0, 2: 30.0, 3: 50.0}  # motor rad
    seen: dict[int, float] = {}

    def drive() -> None:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            msg = drive_bus.recv(timeout=0.1)
            state = parse_shaft(msg) if msg is not None else None
            if state is None:
                continue
            seen[state.axis] = state.angle
            torque = 0.5 * (target[state.axis] - state.angle) - 0.06 * state.velocity
            drive_bus.send(torque_frame(state.axis, max(-5.0, min(5.0, torque))))

    worker.start()
    try:
        drive()
    finally:
        stop.set()
        worker.join(timeout=5.0)
    assert not worker.is_alive()
    assert process.stats.torque_frames > 300
    assert abs(seen[2] - 30.0) < 6.0 and abs(seen[3] - 50.0) < 6.0  # within 0.06 rad at the joint


@pytest.mark.slow
def test_hil_plant_process_on_the_emulated_bus(processes, start_bus) -> None:  # type: ignore[no-untyped-def]
    name = start_bus()
    plant = processes.hil("plant", "--model", "scara", "--can", f"hil:{name}/mech", "--payload", "2",
                          "--initial", "0,0,0.175,0", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    drive = can.Bus(interface="hil", channel=f"{name}/mech")
    try:
        shafts: dict[int, list[float]] = {}

        def got_all() -> bool:
            for _ in range(200):
                msg = drive.recv(timeout=0.05)
                if msg is None:
                    break
                state = parse_shaft(msg)
                if state is not None:
                    shafts.setdefault(state.axis, []).append(state.angle)
            return len(shafts) == 4 and min(map(len, shafts.values())) >= 20

        wait_for(got_all, 15.0, "no shaft frames from hil plant")
        assert shafts[3][-1] == pytest.approx(0.175 * 200)
        for msg in BAD_FRAMES[:4]:
            drive.send(msg)
        for _ in range(100):
            drive.send(torque_frame(1, 0.3))
            time.sleep(0.002)
        start = shafts[1][-1]

        def turned() -> bool:  # the backlog of shaft frames read up to one showing the turn
            got_all()
            return shafts[1][-1] > start + 0.1

        wait_for(turned, 15.0, "joint 1 turning under the torque")
    finally:
        drive.shutdown()
    plant.send_signal(signal.SIGTERM)
    out, err = plant.communicate(timeout=10)
    assert plant.returncode == 0, err.decode()
    line = out.decode().strip().splitlines()[-1]
    assert "ignored_frames=4" in line and "torque_frames=100" in line, line


def test_hil_plant_command_stops_cleanly_on_sigterm(processes, channel: str) -> None:  # type: ignore[no-untyped-def]
    proc = processes.hil("-v", "plant", "--model", "uniq", "--can", f"virtual:{channel}",
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # Wait for its start-up line (logged once its signal handlers are in place), however loaded the machine.
    assert proc.stderr is not None
    ready, _, _ = select.select([proc.stderr], [], [], 60)
    assert ready and b"plant " in proc.stderr.readline()
    time.sleep(0.5)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err.decode()
    assert out.decode().startswith("plant uniq: periods=")
    periods = int(out.decode().split("periods=")[1].split()[0])
    assert periods > 100


def test_hil_plant_rejects_bad_options() -> None:
    for argv in (["--model", "delta"], ["--axes", "0"], ["--axes", "1,x"], ["--initial", "0,0"],
                 ["--period", "0"], ["--payload", "-1"], ["--initial", "0,0,0.5,0"]):
        proc = subprocess.run([sys.executable, "-m", "hil.cli.main", "plant", "--can", "virtual:x", *argv],
                              capture_output=True, timeout=30)
        assert proc.returncode != 0, argv
        assert b"Traceback" not in proc.stderr, proc.stderr.decode()


def lockstep_loop(processes, run_dir: Path) -> tuple[list[tuple[float, int, bytes]], str]:  # type: ignore[no-untyped-def]
    """One closed loop in lock-step time on a bus of its own, stopped at the end: ``hil plant`` (UNIQ,
    0.2 s) and a PD drive in this process."""
    name = unique_name("pls")
    server = start_bus_process(name, "--mode", "lockstep", "--hold", run_dir=run_dir)
    try:
        return _lockstep_loop(processes, name)
    finally:
        stop_process(server)


def _lockstep_loop(processes, name: str) -> tuple[list[tuple[float, int, bytes]], str]:  # type: ignore[no-untyped-def]
    plant = processes.hil("plant", "--model", "uniq", "--can", f"hil:{name}/mech,timed=true", "--duration", "0.2",
                          "--initial", "0,0.3,0.5", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    drive = can.Bus(interface="hil", channel=f"{name}/mech", timed=True)
    control = can.Bus(interface="hil", channel=name, control_only=True)
    seen: list[tuple[float, int, bytes]] = []
    try:
        wait_clients(name, 2)
        assert control.request("release")["ok"]
        target = {1: 0.0, 2: 30.0, 3: 50.0}
        clock = drive.timebase  # type: ignore[attr-defined]
        while (msg := clock.recv_until(clock.now() + 0.05)) is not None:
            state = parse_shaft(msg)
            if state is None:
                continue
            seen.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
            torque = 0.5 * (target[state.axis] - state.angle) - 0.06 * state.velocity
            drive.send(torque_frame(state.axis, max(-5.0, min(5.0, torque))))
        out, err = plant.communicate(timeout=30)
        assert plant.returncode == 0, err.decode()
    finally:
        drive.shutdown()
        control.shutdown()
    return seen, out.decode().strip().splitlines()[-1]


@pytest.mark.slow
def test_plant_and_drive_in_lockstep_are_deterministic(processes, run_dir: Path) -> None:  # type: ignore[no-untyped-def]
    first, stats1 = lockstep_loop(processes, run_dir)
    second, stats2 = lockstep_loop(processes, run_dir)
    assert len(first) == 3 * 201  # x_0 .. x_200, three axes
    assert first == second  # bit for bit, timestamps included
    # every torque arrived within its period: one per axis per shaft frame, none missed
    counters = dict(item.split("=") for item in stats1.split(": ", 1)[1].split())
    assert counters["torque_frames"] == str(3 * 200) and counters["overruns"] == "0"
    assert counters["periods"] == "200"
    assert stats1.split("compute_s")[0] == stats2.split("compute_s")[0]
    shoulder = [struct.unpack("<dd", data)[0] for _, ident, data in first if ident == SHAFT_ID_BASE + 2]
    assert abs(shoulder[-1] - 30.0) < 6.0  # the PD held the arm against gravity


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(st.builds(
    lambda ident, ext, fd, data, remote, error: can.Message(
        arbitration_id=ident if ext else ident & 0x7FF, is_extended_id=ext, is_fd=fd and not remote,
        data=b"" if remote or error else data[: 64 if fd else 8], is_remote_frame=remote and not error,
        is_error_frame=error, dlc=0 if remote else None),
    st.one_of(st.integers(0, 0x1FFFFFFF), st.integers(TORQUE_ID_BASE, TORQUE_ID_BASE + 0x7F)),
    st.booleans(), st.booleans(), st.binary(max_size=64), st.booleans(), st.booleans())
    | st.builds(torque_frame, st.integers(1, 0x7F), st.floats(allow_nan=True, allow_infinity=True)), max_size=30))
@pytest.mark.slow
def test_random_frames_never_break_the_plant(frames: list[can.Message]) -> None:
    process = PlantProcess(can.Bus(interface="virtual", channel="unused-random"), Plant(Scara()), period=1e-3)
    try:
        for msg in frames:
            process.handle_frame(msg)
            process.plant.advance(1e-3)
        s = process.stats
        assert s.torque_frames + s.brake_frames + s.ignored_frames + s.unknown_axis + s.bad_values == len(frames)
        assert all(math.isfinite(x) for x in process.plant.q + process.plant.v)
        assert all(a.lower <= x <= a.upper for a, x in zip(process.plant.model.axes, process.plant.q, strict=True))
    finally:
        process.bus.shutdown()


def test_cli_axes_brake_the_other_joints() -> None:
    from hil.cli.main import build_parser
    from hil.cli.plant import build

    args = build_parser().parse_args(["plant", "--model", "scara", "--axes", "2,4", "--initial", "0.1,0.2,0.05,0.3",
                                      "--payload", "0.5"])
    plant, axes = build(args)
    assert axes == [2, 4] and plant.active == (1, 3) and plant.braked == {0, 2}
    assert plant.model.params.payload == 0.5  # type: ignore[attr-defined]
    process = PlantProcess(can.Bus(interface="virtual", channel="unused-axes"), plant, axes=axes)
    try:
        assert [s.axis for s in process.shaft_states()] == [2, 4]
        process.handle_frame(torque_frame(1, 1.0))
        assert process.stats.unknown_axis == 1
        process.handle_frame(torque_frame(2, 0.01))
        plant.advance(0.1)
        assert plant.q[0] == 0.1 and plant.q[2] == 0.05 and plant.q[1] > 0.2
    finally:
        process.bus.shutdown()


@pytest.mark.slow
def test_hil_drive_and_hil_plant_talk_over_the_mech_segment(processes, start_bus, run_dir: Path) -> None:  # type: ignore[no-untyped-def]
    """The real drive process reads the plant's shaft state into 0x6064 and, servo off, sends its amplifier's
    brake every SYNC."""
    name = start_bus()
    log = open(run_dir / f"{name}.nodes.log", "wb")  # noqa: SIM115 - the processes keep their copies
    plant = processes.hil("plant", "--model", "scara", "--can", f"hil:{name}/mech", "--initial", "0.5,0,0,0",
                          stdout=subprocess.PIPE, stderr=log)
    processes.hil("drive", "--axis", "1", "--can", f"hil:{name}", "--mech", "segment", stdout=log, stderr=log)
    log.close()
    master = can.Bus(interface="hil", channel=name)
    try:
        def position() -> int | None:
            master.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))  # SYNC
            master.send(can.Message(arbitration_id=0x601, is_extended_id=False,
                                    data=bytes([0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0])))  # SDO upload 0x6064
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                msg = master.recv(timeout=0.05)
                if msg is not None and msg.arbitration_id == 0x581 and msg.data[:4] == bytes([0x43, 0x64, 0x60, 0]):
                    return int(struct.unpack("<i", bytes(msg.data[4:8]))[0])
            return None

        counts: list[int] = []

        def positive_position() -> bool:
            value = position()
            if value is not None:
                counts.append(value)
            return bool(counts) and counts[-1] > 0

        wait_for(positive_position, 20.0, f"the drive never reported the plant's 50 rad shaft angle: {counts}")
        for _ in range(20):  # more SYNCs: one brake frame each
            master.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
            time.sleep(0.005)
        time.sleep(0.1)
    finally:
        master.shutdown()
    plant.send_signal(signal.SIGTERM)
    out, _ = plant.communicate(timeout=10)
    assert plant.returncode == 0
    line = out.decode().strip().splitlines()[-1]
    braked = int(line.split("brake_frames=")[1].split()[0])  # servo off: the amplifier's brake each SYNC
    assert braked >= 20 and "ignored_frames=0" in line, line


def test_rotor_inertia_option_builds_the_model_and_refuses_a_wrong_count() -> None:
    from hil.plant import registry

    plain = registry.create("scara")
    heavy = registry.create("scara", rotor_inertia=[6e-5] * 4)
    q, v, tau = [0.0, 0.3, 0.1, 0.0], [0.0] * 4, [1.0, 0.0, 0.0, 0.0]
    # the reflected rotor inertia (J / n^2 = 6e-5 * 100^2 = 0.6 kg m^2 on joint 1) slows the joint down
    assert 0 < heavy.free_acceleration(q, v, tau)[0] < 0.9 * plain.free_acceleration(q, v, tau)[0]
    with pytest.raises(ConfigError, match="4 values"):
        registry.create("scara", rotor_inertia=[1.0, 2.0])
    result = subprocess.run([sys.executable, "-m", "hil.cli.main", "plant", "--rotor-inertia", "1,2",
                             "--can", "virtual:x", "--duration", "0.01"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and result.stderr.startswith("error: rotor inertia")


def test_a_silent_drive_stops_pushing_its_axis_is_braked_until_its_frames_come_back(
        pair: tuple[can.BusABC, can.BusABC]) -> None:
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Scara(), q0=[0.0, 0.0, 0.175, 0.0]), period=1e-3)
    process.start()
    drive_bus.send(torque_frame(2, 0.02))  # then the drive of axis 2 dies (no more frames)
    deadline = time.monotonic() + 10.0
    while process.stats.torque_frames == 0 and time.monotonic() < deadline:
        process.step()
    assert process.plant.tau_motor[1] == 0.02
    lost_after = round(DRIVE_LOST_AFTER / process.period)
    start = process._periodic.index  # type: ignore[union-attr]
    while process.stats.drive_losses == 0 and time.monotonic() < deadline:
        process.step()
        drain(drive_bus)
    assert process.stats.drive_losses == 1
    assert process._periodic.index - start >= lost_after  # type: ignore[union-attr]
    assert process.plant.tau_motor[1] == 0.0 and process.plant.v[1] == 0.0
    held = process.plant.q[1]
    for _ in range(20):
        process.step()
    assert process.plant.q[1] == held  # braked: it stays where it stopped
    drive_bus.send(torque_frame(2, 0.01))  # the restarted drive
    while process.plant.tau_motor[1] != 0.01 and time.monotonic() < deadline:
        process.step()
    for _ in range(20):
        process.step()
    assert process.plant.q[1] != held and 1 not in process.plant.braked


def test_a_drive_is_lost_at_the_first_period_past_the_limit_and_not_before(
        pair: tuple[can.BusABC, can.BusABC]) -> None:
    """The check that is due only once the drive heard longest ago could be silent too long finds every loss
    at the period a check every period would (drives stopping one after the other, one coming back)."""
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Scara(), q0=[0.0, 0.0, 0.175, 0.0]), period=0.02)
    limit = process._lost_after
    assert limit == 10
    process.start()
    plan = [{1, 2, 4}] * 5 + [{1, 2}] * 4 + [{1}] * 20 + [set()] * 14 + [{2}] * 6 + [{2, 4}] * 3 + [set()] * 15
    lost: set[int] = set()
    for senders in plan:
        for axis in senders:
            drive_bus.send(torque_frame(axis, 0.001))
        index = process.step()
        drain(drive_bus)
        heard = process._heard
        assert {j + 1 for j in heard} >= senders  # every frame arrived in its period
        lost = {j for j in heard if (j in lost and j + 1 not in senders) or index - heard[j] > limit}
        assert process._lost == lost, (index, heard)
    assert lost == {0, 1, 3} and process.stats.drive_losses == 5


def test_an_amplifier_off_brakes_its_axis_until_torque_frames_come(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Seed 002 §3.5: with the power off the amplifier shorts the motor phases, a brake that keeps the arm
    from falling: the UNIQ shoulder stays where it is under gravity while its drive sends brake frames."""
    plant_bus, drive_bus = pair
    process = PlantProcess(plant_bus, Plant(Uniq(), q0=[0.0, 0.3, 0.5]), period=1e-3)
    process.start()
    drive_bus.send(brake_frame(2))
    while process.stats.brake_frames == 0:
        process.step()
    assert 1 in process.plant.braked and process.plant.tau_motor[1] == 0.0
    for _ in range(50):
        drive_bus.send(brake_frame(2))  # servo off: a brake frame every period, the drive is alive
        process.step()
    assert process.plant.q[1] == 0.3 and process.plant.v[1] == 0.0
    assert process.plant.q[2] != 0.5  # the elbow, whose drive sent nothing, fell under gravity
    assert process.stats.drive_losses == 0
    drive_bus.send(torque_frame(2, 0.0))  # servo on, no torque yet: gravity takes the shoulder
    while process.stats.torque_frames == 0:
        process.step()
    for _ in range(20):
        process.step()
    assert 1 not in process.plant.braked and process.plant.q[1] < 0.3
    assert process.stats.brake_frames == 51


def test_a_brake_frame_from_an_unknown_axis_or_of_the_wrong_length_is_counted_not_applied() -> None:
    process = PlantProcess(can.Bus(interface="virtual", channel="unused-brake"), Plant(Scara()), period=1e-3)
    try:
        process.handle_frame(brake_frame(9))
        process.handle_frame(can.Message(arbitration_id=BRAKE_ID_BASE + 1, is_extended_id=False, data=b"\x01"))
        assert (process.stats.unknown_axis, process.stats.ignored_frames, process.stats.brake_frames) == (1, 1, 0)
        assert not process.plant.braked
    finally:
        process.bus.shutdown()
