"""The wire load computed from a system description (hil.host.traffic) with the bus's timing model."""

from __future__ import annotations

import dataclasses

import can
import pytest

from hil.bus.timing import frame_length
from hil.host.system import load_system, loads_system
from hil.host.traffic import WARN_LOAD, warning, wire_load
from hil.servo_drive import objects as od


def test_default_system_fits_70_percent_of_1_mbit() -> None:
    load = wire_load(load_system("scara"))
    assert load.bitrate == 1e6
    assert 0.5 < load.load <= 0.70, load.table()
    assert load.worst_load < 0.85, load.table()
    assert warning(load_system("scara")) is None
    names = {f.name for f in load.frames}
    assert {"SYNC", "card 1 RPDO1", "drive 4 TPDO1", "drive 2 TPDO2", "drive 1 heartbeat"} <= names
    assert "card 1 RPDO3" not in names  # no card sends the cyclic synchronous targets


def test_rates_follow_the_declaration() -> None:
    system = load_system("scara")
    frames = {f.name: f for f in wire_load(system).frames}
    per_sample = 1 / system.sample_period
    assert frames["SYNC"].rate == pytest.approx(per_sample)
    assert frames["card 1 RPDO1"].rate == pytest.approx(per_sample)
    assert frames["drive 1 TPDO1"].rate == pytest.approx(per_sample)
    status = od.DRIVE_PDOS.tpdo(od.STATUSWORD)
    assert frames["drive 1 TPDO2"].rate == pytest.approx(1000 / status.event_timer)
    assert frames["drive 1 TPDO2"].max_rate == pytest.approx(1 / (status.inhibit_time * 100e-6))


def test_frame_time_is_the_timing_models() -> None:
    frames = {f.name: f for f in wire_load(load_system("scara")).frames}
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    assert frames["SYNC"].seconds == pytest.approx(frame_length(sync).total / 1e6)
    tpdo1 = frames["drive 1 TPDO1"]
    bits = [frame_length(can.Message(arbitration_id=0x181, data=bytes([b] * 4), is_extended_id=False)).total
            for b in range(256)]
    assert min(bits) / 1e6 <= tpdo1.seconds <= max(bits) / 1e6
    assert tpdo1.worst_seconds >= max(bits) / 1e6


def test_a_faster_sample_warns() -> None:
    system = dataclasses.replace(load_system("scara"), sample_period=0.0005)  # 2 kHz
    load = wire_load(system)
    assert load.load > WARN_LOAD
    line = warning(system)
    assert line is not None and "\n" not in line and "scara" in line and "1 Mbit/s" in line


def test_fd_set_by_system_file() -> None:
    toml = """
[system]
name = "fdtest"
sample_period = 0.001
[bus]
can = "hil:fdtest"
[plant]
model = "scara"
[[axis]]
axis = 1
[axis.drive]
pdo_set = 1
"""
    system = loads_system(toml)
    frames = {f.name: f for f in wire_load(system).frames}
    assert frames["drive 1 TPDO1"].fd and frames["drive 1 TPDO1"].size == 16
    assert "drive 1 TPDO2" not in frames  # everything is in the FD TPDO1
    slow = wire_load(system, data_bitrate=1e6).load
    assert wire_load(system, data_bitrate=5e6).load < slow
