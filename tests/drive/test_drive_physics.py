"""Drive physics: D/A code to current, first-order current loop, saturation, encoder, speed monitor,
speed loop, and the alarms that physics trips (over-speed, over-current, following error)."""

from __future__ import annotations

import math
import struct

import pytest
from drive_support import Wire

from hil.plant.link import ShaftState, shaft_frame
from hil.servo_drive.alarms import Alarm, ErrorCode
from hil.servo_drive.amplifier import SHAFT_LOST_AFTER
from hil.servo_drive.cia402 import State
from hil.servo_drive.link import InertiaLoad, ShaftLink
from hil.servo_drive.objects import Mode

KT, PEAK, RATED = 0.49, 7.8, 2.6
ALPHA = 1 - math.exp(-2 * math.pi * 1000 * 1e-3)


def enabled(mode: Mode = Mode.ANALOG_CURRENT, inertia: float = 3e-4, damping: float = 0.0,
            params: dict[tuple[int, int], object] | None = None) -> tuple[Wire, InertiaLoad]:
    load = InertiaLoad(1, inertia, damping)
    wire = Wire(link=load, params={(0x200A, 0): 0, **(params or {})})  # type: ignore[dict-item]
    assert wire.write(0x6060, 0, struct.pack("<b", mode))[0] == 0x60
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    assert wire.statusword() & 0x6F == 0x27
    return wire, load


def emcy_codes(frames: list) -> list[int]:  # type: ignore[type-arg]
    return [int.from_bytes(bytes(m.data[:2]), "little") for m in frames if m.arbitration_id == 0x081]


@pytest.mark.parametrize("code", [-2048, -1000, -1, 0, 1, 1000, 2047])
def test_dac_code_is_the_current_command(code: int) -> None:
    wire, _ = enabled()
    wire.write(0x2100, 0, struct.pack("<h", code))
    wire.sync()
    command = code * 10.0 / 2048 * 0.78
    assert wire.node.amplifier.current_command == pytest.approx(command, rel=1e-12, abs=1e-12)
    assert wire.node.amplifier.current == pytest.approx(command * ALPHA, rel=1e-12, abs=1e-12)  # one period of the loop
    wire.sync(20)
    assert wire.node.amplifier.current == pytest.approx(command, rel=1e-9, abs=1e-9)


def test_current_loop_is_first_order_with_the_bandwidth() -> None:
    wire, _ = enabled(params={(0x200B, 0): 100.0})  # 100 Hz: slow enough to see the exponential
    wire.write(0x2100, 0, struct.pack("<h", 1024))
    target = 1024 * 10.0 / 2048 * 0.78
    for k in range(1, 11):
        wire.sync()
        expected = target * (1 - math.exp(-2 * math.pi * 100 * 1e-3 * k))
        assert wire.node.amplifier.current == pytest.approx(expected, rel=1e-9)


def test_torque_saturates_at_peak_current() -> None:
    wire, _load = enabled(Mode.CYCLIC_SYNC_TORQUE, inertia=1.0, params={(0x2001, 0): 5.0})
    wire.write(0x6071, 0, struct.pack("<h", 3000))  # 300 % rated = 7.8 A demanded
    frames = wire.sync(30)
    assert wire.node.amplifier.current == pytest.approx(5.0, rel=1e-9)
    assert wire.statusword() & 0x0800  # internal limit active
    wire.now += 0.1  # TPDO4 (torque actual, error code) at its 100 ms event timer
    before = len(wire.sent)
    wire.node.poll(wire.now)
    tpdo4 = [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x481][-1]
    torque, _error = struct.unpack("<hH", tpdo4)
    assert torque == round(5.0 / RATED * 1000)
    assert frames


def test_inertia_load_gets_kt_times_current() -> None:
    wire, load = enabled(Mode.CYCLIC_SYNC_TORQUE, inertia=0.01)
    wire.write(0x6071, 0, struct.pack("<h", 1000))  # rated torque
    w = 0.0
    for _ in range(50):
        wire.sync()
        w += KT * wire.node.amplifier.current / 0.01 * 1e-3
    assert load.velocity == pytest.approx(w, rel=1e-9)


@pytest.mark.parametrize(("turns", "counts"), [(0.0, 0), (1.0, 8192), (1.5, 12288), (-0.25, -2048),
                                               (1 / 8192 * 0.5, 0), (-1 / 8192 * 0.5, -1)])
def test_encoder_counts_quadrature(turns: float, counts: int) -> None:
    load = InertiaLoad(1, 1.0)
    wire = Wire(link=load)
    load.angle = turns * 2 * math.pi
    load.send_torque(0.0, 0.0)  # publish the state
    wire.nmt(0x01)
    frames = wire.sync()
    tpdo1 = next(bytes(m.data) for m in frames if m.arbitration_id == 0x181)
    assert struct.unpack("<Hh", tpdo1)[0] == counts % 65536  # the 16-bit encoder counter
    assert wire.node.store.get_int(0x6064) == counts


def test_position_wraps_at_32_bits() -> None:
    load = InertiaLoad(1, 1.0)
    wire = Wire(link=load)
    load.angle = (2**31 + 10) / 8192 * 2 * math.pi
    load.send_torque(0.0, 0.0)
    wire.sync()
    assert wire.node.store.get_int(0x6064) == -(2**31) + 10


@pytest.mark.parametrize(("rpm", "millivolts"), [(0, 0), (1000, 2000), (-2500, -5000), (4999, 9998)])
def test_speed_monitor_voltage(rpm: float, millivolts: int) -> None:
    load = InertiaLoad(1, 1.0)
    wire = Wire(link=load)
    load.velocity = rpm * 2 * math.pi / 60
    load.send_torque(0.0, 0.0)
    wire.sync()  # the shaft state latched; then, servo off, the amplifier's brake stops the load
    assert wire.node.store.get_int(0x2101) == millivolts
    assert wire.node.store.get_int(0x606C) == rpm
    assert load.velocity == 0.0


def test_speed_monitor_clamps_at_10_volts() -> None:
    load = InertiaLoad(1, 1.0)
    wire = Wire(link=load, params={(0x2007, 0): 9000.0})
    load.velocity = 6000 * 2 * math.pi / 60
    load.send_torque(0.0, 0.0)
    wire.sync()
    assert wire.node.store.get_int(0x2101) == 10000


def test_speed_loop_reaches_target_velocity() -> None:
    wire, load = enabled(Mode.CYCLIC_SYNC_VELOCITY)
    wire.write(0x60FF, 0, struct.pack("<i", 1000))
    wire.sync(500)
    assert load.velocity * 60 / (2 * math.pi) == pytest.approx(1000, abs=5)
    assert wire.statusword() & 0x0400  # target reached
    assert wire.statusword() & 0x1000  # cyclic synchronous mode: follows the command


def test_analog_speed_mode() -> None:
    wire, load = enabled(Mode.ANALOG_SPEED)
    wire.write(0x2100, 0, struct.pack("<h", 410))  # 2.002 V x 500 rpm/V = 1001 rpm
    wire.sync(500)
    assert load.velocity * 60 / (2 * math.pi) == pytest.approx(410 * 10 / 2048 * 500, abs=5)


def test_quick_stop_brings_the_motor_to_rest() -> None:
    wire, load = enabled(Mode.CYCLIC_SYNC_VELOCITY)
    wire.write(0x60FF, 0, struct.pack("<i", 3000))
    wire.sync(300)
    wire.controlword(0x02)
    assert wire.statusword() & 0x6F == 0x07
    wire.sync(300)
    assert abs(load.velocity) * 60 / (2 * math.pi) < 20
    assert wire.statusword() & 0x0400  # at rest


def test_over_speed_trips_then_ramps_to_fault() -> None:
    wire, load = enabled(Mode.CYCLIC_SYNC_TORQUE, params={(0x2007, 0): 2000.0})
    wire.write(0x6071, 0, struct.pack("<h", 1000))
    frames = wire.sync(200)
    assert emcy_codes(frames) == [ErrorCode.VELOCITY_SPEED_CONTROLLER]
    emcy = next(bytes(m.data) for m in frames if m.arbitration_id == 0x081)
    assert emcy[2] == 0x21 and emcy[3] == 2  # generic + device profile; alarm number 2
    assert wire.statusword() & 0x4F == 0x08
    assert abs(load.velocity) * 60 / (2 * math.pi) < 2000  # the fault reaction braked it
    assert wire.node.store.get_int(0x603F) == ErrorCode.VELOCITY_SPEED_CONTROLLER


def test_over_current_trips() -> None:
    wire, _ = enabled(params={(0x2006, 0): 1.0})
    wire.write(0x2100, 0, struct.pack("<h", 1000))  # 3.8 A
    frames = wire.sync(3)
    assert emcy_codes(frames) == [ErrorCode.CONTINUOUS_OVER_CURRENT]


def test_following_error_in_speed_mode() -> None:
    wire, _ = enabled(Mode.CYCLIC_SYNC_VELOCITY, inertia=50.0)  # far too heavy to follow
    wire.write(0x60FF, 0, struct.pack("<i", 3000))
    frames = wire.sync(99)
    assert emcy_codes(frames) == []
    frames = wire.sync(2)
    assert emcy_codes(frames) == [ErrorCode.FOLLOWING_ERROR]


def test_no_following_error_in_torque_mode() -> None:
    wire, _ = enabled(Mode.CYCLIC_SYNC_TORQUE, inertia=50.0)
    wire.write(0x6071, 0, struct.pack("<h", 100))
    assert emcy_codes(wire.sync(300)) == []


def test_non_finite_shaft_state_is_an_encoder_fault() -> None:
    wire, load = enabled()
    load.angle = math.nan
    load.send_torque(0.0, 0.001)
    frames = wire.sync()
    assert emcy_codes(frames) == [ErrorCode.INCREMENTAL_SENSOR_1]
    assert wire.statusword() & 0x4F == 0x08  # straight to FAULT: no feedback to ramp with


def test_rpdo_dac_code_out_of_range_is_clamped_and_counted() -> None:
    wire, _ = enabled()
    wire.frame(0x201, struct.pack("<h", 3000))
    wire.sync()
    assert wire.node.store.get_int(0x2100) == 2047
    assert wire.node.drive_counters.dac_clamped == 1


def test_commands_before_servo_on_ignored_and_counted() -> None:
    wire = Wire()
    wire.nmt(0x01)
    wire.frame(0x301, struct.pack("<H", 0x06))  # shutdown (RPDO2, applied at once)
    wire.frame(0x201, struct.pack("<h", 500))  # a D/A code (RPDO1, at the next SYNC)
    wire.sync()
    assert wire.node.store.get_int(0x2100) == 0
    assert wire.node.amplifier.current == 0.0
    assert wire.node.drive_counters.commands_ignored == 1
    assert wire.write(0x6071, 0, struct.pack("<h", 10)) == struct.pack("<BHBI", 0x80, 0x6071, 0, 0x08000022)
    assert wire.node.drive_counters.commands_ignored == 2
    assert int.from_bytes(wire.read(0x2120, 1)[4:8], "little") == 2


def test_the_dac_code_reads_as_the_converters_declare_and_the_monitor_in_millivolts() -> None:
    from hil.joint_card.converters import LSB
    from hil.servo_drive.objects import monitor_volts

    wire, _ = enabled(Mode.ANALOG_SPEED, params={(0x200F, 0): 100.0})  # 100 rpm/V
    wire.write(0x2100, 0, struct.pack("<h", 2047))
    wire.sync()
    assert wire.node.amplifier.speed_command == pytest.approx(2047 * LSB * 100.0, rel=1e-12)
    assert 2047 * LSB == 9.9951171875
    assert monitor_volts(-4321) == -4.321


class FeedLink(ShaftLink):
    """A plant that sends a new shaft state each SYNC while ``alive`` (the drive's SegmentLink, minus the bus)."""

    def __init__(self, axis: int) -> None:
        super().__init__(axis)
        self.alive = True
        self.angle = 0.0

    def _drain(self) -> None:
        if self.alive:
            self.angle += 1e-3
            self.accept(shaft_frame(ShaftState(self.axis, self.angle, 0.0)))

    def _send_torque(self, torque: float, period: float) -> None:
        pass


def test_frozen_shaft_state_trips_the_encoder_alarm_and_a_reset_clears_it_once_it_moves_again() -> None:
    link = FeedLink(1)
    wire = Wire(link=link, params={(0x200A, 0): 0})  # no command timeout: only the link can fault it
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    wire.sync(50)
    assert wire.node.state is State.OPERATION_ENABLED
    link.alive = False  # the plant process died: its last shaft state stays, frozen
    quiet = round(SHAFT_LOST_AFTER / wire.node._dt)
    wire.sync(quiet - 1)
    assert wire.node.state is State.OPERATION_ENABLED
    frames = wire.sync(2)
    assert wire.node.state is State.FAULT and Alarm.ENCODER in wire.node.alarms
    assert int(Alarm.ENCODER.code) in emcy_codes(frames)
    wire.controlword(0x80)
    assert wire.node.state is State.FAULT  # the cause is still there
    link.alive = True
    wire.sync(2)
    wire.controlword(0x00)
    wire.controlword(0x80)
    assert wire.node.state is State.SWITCH_ON_DISABLED
