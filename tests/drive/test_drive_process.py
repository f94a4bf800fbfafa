"""``hil drive`` as a process: on the emulated bus with ``hil bus serve`` and ``hil plant``, driven by
the python canopen library; ``hil drive inject``; SIGTERM; bad options."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from drive_support import EDS, patient
from support import start_bus_process, stop_process, unique_name, wait_clients, wait_for

from hil.cli.main import main
from hil.servo_drive.alarms import ErrorCode

PERIOD = 0.01


@pytest.mark.slow
@pytest.mark.slow
def test_drive_plant_and_canopen_master_on_the_emulated_bus(processes, start_bus) -> None:  # type: ignore[no-untyped-def]
    name = start_bus()
    plant = processes.hil("plant", "--model", "scara", "--can", f"hil:{name}/mech", "--period", str(PERIOD),
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name}",
                          "--param", f"cycle_period={int(PERIOD * 1e6)}",
                          "--param", "0x1400:5=1000",  # RPDO1's deadline: a python master on a loaded machine
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    network = canopen.Network()
    network.connect(interface="hil", channel=name)
    try:
        node = BaseNode402(1, str(EDS))
        network.add_node(node)
        patient(node)
        wait_for(lambda: node.nmt.state == "PRE-OPERATIONAL", 10.0, "no heartbeat from hil drive")
        assert node.sdo[0x1018][2].raw == 0xC512
        node.setup_402_state_machine()
        network.sync.start(PERIOD)
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1].start(PERIOD)
        node.rpdo[2].start(PERIOD)
        node.state = "OPERATION ENABLED"
        start = node.tpdo[3]["Position actual value"].raw
        node.rpdo[1]["Analog command code"].raw = 200  # D/A 0.977 V -> 0.76 A -> 0.37 N*m
        wait_for(lambda: node.tpdo[3]["Position actual value"].raw - start > 8192, 10.0, "the joint did not turn")
        assert node.tpdo[1]["Speed monitor voltage"].raw > 0
        node.rpdo[1]["Analog command code"].raw = 0

        out = subprocess.run([sys.executable, "-m", "hil.cli.main", "drive", "inject", "--can", f"hil:{name}",
                              "--node-id", "1", "over-speed"], capture_output=True, timeout=30)
        assert out.returncode == 0, out.stderr.decode()
        assert b"injected over-speed" in out.stdout
        wait_for(lambda: any(e.code == ErrorCode.VELOCITY_SPEED_CONTROLLER for e in node.emcy.log), 5.0, "no EMCY")
        wait_for(lambda: node.state == "FAULT", 5.0, "no FAULT")
        node.reset_from_fault()
        assert node.state == "OPERATION ENABLED"
        node.state = "SWITCH ON DISABLED"
        network.sync.stop()
        node.rpdo[1].stop()
        node.rpdo[2].stop()
    finally:
        network.disconnect()
    drive.send_signal(signal.SIGTERM)
    out_b, err_b = drive.communicate(timeout=10)
    assert drive.returncode == 0, err_b.decode()
    summary = out_b.decode().strip().splitlines()[-1]
    assert summary.startswith("drive axis 1 node 1: state=SWITCH_ON_DISABLED"), summary
    assert "internal_errors=0" in summary
    plant.send_signal(signal.SIGTERM)
    plant.wait(timeout=10)


@pytest.mark.slow
def test_inject_without_a_drive_fails_with_one_line(start_bus) -> None:  # type: ignore[no-untyped-def]
    name = start_bus()
    out = subprocess.run([sys.executable, "-m", "hil.cli.main", "drive", "inject", "--can", f"hil:{name}",
                          "--node-id", "7", "encoder", "--timeout", "0.3"], capture_output=True, timeout=30)
    assert out.returncode == 1
    assert out.stderr.decode().strip() == "error: node 7 did not answer within 0.3 s"


def wait_for_line(stream, text: str, timeout: float) -> None:  # type: ignore[no-untyped-def]
    """Read ``stream`` (a pipe) until a line contains ``text``."""
    import selectors

    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if sel.select(timeout=max(0.0, deadline - time.monotonic())):
                line = stream.readline()
                if not line:
                    break
                if text.encode() in line:
                    return
    raise TimeoutError(f"no line with {text!r}")


def test_drive_process_stops_on_sigterm(processes) -> None:  # type: ignore[no-untyped-def]
    proc = processes.hil("-v", "drive", "--axis", "2", "--can", "virtual:sigterm-test",
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_for_line(proc.stderr, "drive axis 2 node 2 on virtual:sigterm-test", 30.0)
    time.sleep(0.2)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err.decode()
    assert out.decode().startswith("drive axis 2 node 2: state=SWITCH_ON_DISABLED")


@pytest.mark.parametrize(("argv", "message"), [
    (["drive", "--can", "virtual:x"], "--axis is required"),
    (["drive", "--axis", "1", "--can", "virtual:x", "--param", "peak_current=-1"], "0x06090030"),
    (["drive", "--axis", "1", "--can", "virtual:x", "--param", "nonsense=1"], "unknown"),
    (["drive", "--axis", "1", "--can", "virtual:x", "--param", "quadrature=2"], "const"),
    (["drive", "--axis", "1", "--can", "virtual:x", "--mech", "segment"], "needs the emulated bus"),
    (["drive", "--axis", "1", "--node-id", "200", "--can", "virtual:x"], "1..127"),
    (["drive", "inject", "--can", "virtual:x", "--node-id", "1", "meltdown"], "unknown alarm"),
])
def test_bad_options_are_one_line_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err, err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_drive_in_process_with_duration(channel: str) -> None:
    """``hil drive --duration`` in-process on a virtual bus: boots, answers SDO, stops by itself."""
    import threading

    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(main(
        ["drive", "--axis", "3", "--can", f"virtual:{channel}", "--mech", "inertia:1e-3:1e-4", "--duration", "4",
         "--param", "heartbeat=50"])))
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    try:
        thread.start()
        node = network.add_node(3, str(EDS))
        patient(node)
        # the drive's imports and start-up take seconds on a loaded machine; it then runs 4 s (wall)
        wait_for(lambda: node.nmt.state == "PRE-OPERATIONAL", 30.0, "no heartbeat")
        assert node.sdo[0x1017].raw == 50
    finally:
        thread.join(timeout=10)
        network.disconnect()
    assert result == [0]


MASTER = str(Path(__file__).with_name("lockstep_master.py"))


def lockstep_run(processes, run_dir: Path, periods: int, plant: bool = False) -> list[str]:  # type: ignore[no-untyped-def]
    """One lock-step run on a bus of its own, stopped at the end (a run leaves nothing for the next)."""
    name = unique_name("drvls")
    server = start_bus_process(name, "--mode", "lockstep", "--hold", run_dir=run_dir)
    try:
        return _lockstep_run(processes, name, periods, plant)
    finally:
        stop_process(server)


def _lockstep_run(processes, name: str, periods: int, plant: bool) -> list[str]:  # type: ignore[no-untyped-def]
    # the master first: it must have joined to see the drive's boot-up (the bus delivers to joined clients)
    master = processes.python(MASTER, name, str(periods), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_clients(name, 1)
    mech = "segment" if plant else "inertia"
    drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name},timed=true", "--mech", mech,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    plant_proc = None
    if plant:
        plant_proc = processes.hil("plant", "--model", "scara", "--can", f"hil:{name}/mech,timed=true",
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_clients(name, 3 if plant else 2)
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        assert ctl.request("release")["ok"]
    out, err = master.communicate(timeout=60)
    assert master.returncode == 0, err.decode()
    drive.send_signal(signal.SIGTERM)
    drive.communicate(timeout=20)
    assert drive.returncode == 0
    if plant_proc is not None:
        plant_proc.send_signal(signal.SIGTERM)
        plant_proc.wait(timeout=20)
    return out.decode().splitlines()


@pytest.mark.slow
@pytest.mark.slow
def test_lockstep_drive_is_bit_identical_run_to_run(processes, run_dir: Path) -> None:  # type: ignore[no-untyped-def]
    periods = 300
    first = lockstep_run(processes, run_dir, periods)
    second = lockstep_run(processes, run_dir, periods)
    assert first == second
    assert [line for line in first if line.split()[1] == "081"] == []  # no EMCY
    tpdo1 = [line.split() for line in first if line.split()[1] == "181"]
    assert len(tpdo1) >= periods - 2  # one per SYNC once operational
    status = bytes.fromhex([line.split() for line in first if line.split()[1] == "281"][-1][2])
    assert int.from_bytes(status[0:2], "little") & 0x6F == 0x27  # operation enabled
    last = bytes.fromhex(tpdo1[-1][2])
    assert int.from_bytes(last[0:2], "little") > 0  # the inertia turned: the encoder counter moved
    absolute = [bytes.fromhex(line.split()[2]) for line in first if line.split()[1] == "381"]
    assert len(absolute) >= 3 and int.from_bytes(absolute[-1][0:4], "little", signed=True) > 0


@pytest.mark.slow
@pytest.mark.slow
def test_lockstep_drive_and_plant_are_bit_identical(processes, run_dir: Path) -> None:  # type: ignore[no-untyped-def]
    """Master, drive and SCARA plant all timed on one lock-step bus: the closed loop repeats exactly."""
    periods = 300
    first = lockstep_run(processes, run_dir, periods, plant=True)
    second = lockstep_run(processes, run_dir, periods, plant=True)
    assert first == second
    assert [line for line in first if line.split()[1] == "081"] == []
    tpdo1 = [bytes.fromhex(line.split()[2]) for line in first if line.split()[1] == "181"]
    assert len(tpdo1) >= periods - 2
    absolute = [bytes.fromhex(line.split()[2]) for line in first if line.split()[1] == "381"]
    assert int.from_bytes(absolute[-1][0:4], "little", signed=True) > 100  # the plant's joint turned


@pytest.mark.slow
def test_sigterm_stops_a_drive_while_the_lockstep_clock_is_held(processes, start_bus) -> None:  # type: ignore[no-untyped-def]
    name = start_bus("--mode", "lockstep", "--hold")
    drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name},timed=true", "--mech", "inertia",
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_clients(name, 1)
    time.sleep(0.5)
    drive.send_signal(signal.SIGTERM)
    drive.communicate(timeout=15)
    assert drive.returncode == 0
