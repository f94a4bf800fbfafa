"""The CiA 402 modes the drive closes itself (pp, pv, tq, homing, csp) and csv/cst, byte by byte on a
DriveNode: each reaches its target on the plant-less drive (its built-in rotor inertia) and on an
inertia with damping, the halt bit, homing, 0x6502 against the Mode enum (docs/drive.md "Modes")."""

from __future__ import annotations

import struct

import pytest
from canopen.profiles.p402 import OperationMode
from drive_support import Wire

from hil.servo_drive.link import InertiaLoad
from hil.servo_drive.objects import DRIVE_OD, Mode

CPR = 2048 * 4  # counts per motor revolution
LOADS = {"plant-less": None, "inertia": (1e-3, 2e-4)}  # J kg*m^2, B N*m*s/rad (a heavier, damped load)


def enabled(mode: Mode, load: tuple[float, float] | None) -> Wire:
    link = None if load is None else InertiaLoad(1, *load)
    wire = Wire(link=link)
    assert wire.write(0x6060, 0, struct.pack("<b", mode))[0] == 0x60
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    assert wire.statusword() & 0x6F == 0x27
    return wire


def i32(wire: Wire, index: int, sub: int = 0) -> int:
    return int(struct.unpack("<i", wire.read(index, sub)[4:8])[0])


def put(wire: Wire, index: int, fmt: str, value: int, sub: int = 0) -> None:
    assert wire.write(index, sub, struct.pack(fmt, value))[0] == 0x60


def sync_until(wire: Wire, condition, limit: int) -> int:  # type: ignore[no-untyped-def]
    """SYNCs until ``condition(wire)``; their number (AssertionError after ``limit``)."""
    for n in range(1, limit + 1):
        wire.sync()
        if condition(wire):
            return n
    raise AssertionError(f"not within {limit} SYNCs: statusword 0x{wire.statusword():04X}, "
                         f"position {i32(wire, 0x6064)}, velocity {i32(wire, 0x606C)}, alarms {wire.node.alarms}")


def reached(wire: Wire) -> bool:
    return bool(wire.statusword() & 0x0400)


def test_supported_modes_is_the_mode_enum() -> None:
    supported = int(DRIVE_OD.entry(0x6502, 0).default)  # type: ignore[arg-type]
    standard = {m for m in Mode if m > 0}
    assert supported == sum(m.supported_bit for m in Mode)
    for mode in standard:  # CiA 402-2: mode n is bit n - 1, the bit canopen's BaseNode402 checks
        assert supported >> (mode - 1) & 1
        assert OperationMode.SUPPORTED[OperationMode.CODE2NAME[mode]] == mode.supported_bit
    assert {b + 1 for b in range(16) if supported >> b & 1} == {int(m) for m in standard}
    assert supported >> 16 & 1 and supported >> 17 & 1  # the two manufacturer (analog) modes
    assert OperationMode.CODE2NAME[int(DRIVE_OD.entry(0x6060, 0).default)] == "NO MODE"  # type: ignore[arg-type]


@pytest.mark.parametrize("load", LOADS.values(), ids=LOADS.keys())
def test_profile_position_moves_to_the_target_on_a_trapezoid(load: tuple[float, float] | None) -> None:
    wire = enabled(Mode.PROFILE_POSITION, load)
    put(wire, 0x607A, "<i", 5 * CPR)
    wire.controlword(0x1F)  # new set-point
    wire.sync()
    assert wire.statusword() & 0x1000, "set-point acknowledge (bit 12)"
    assert not reached(wire)
    wire.controlword(0x0F)
    wire.sync()
    assert not wire.statusword() & 0x1000, "acknowledge falls with bit 4"
    peak = 0
    n = sync_until(wire, lambda w: reached(w), 3000)
    peak = max(peak, i32(wire, 0x606C))
    assert abs(i32(wire, 0x6064) - 5 * CPR) <= 16  # 0x6067
    # 5 turns at 1000 rpm (0x6081) with 10000 rpm/s (0x6083/84): 0.1 s up, 0.2 s cruise, 0.1 s down
    assert 0.35 < n * 1e-3 < 0.7, n
    # relative (bit 6): one more turn back
    put(wire, 0x607A, "<i", -CPR)
    wire.controlword(0x5F)
    wire.controlword(0x4F)
    sync_until(wire, lambda w: not reached(w), 5)
    sync_until(wire, reached, 3000)
    assert abs(i32(wire, 0x6064) - 4 * CPR) <= 16
    assert wire.node.alarms == []


def test_profile_position_handshake_shows_when_the_controlword_is_written() -> None:
    """An SDO-only master reads 0x6041 right after its controlword, with no cycle between: the
    acknowledge rises and falls with bit 4 at once, and a new move is not read as reached."""
    wire = enabled(Mode.PROFILE_POSITION, None)
    wire.sync(20)
    assert reached(wire), "at rest on the position it was enabled at"
    put(wire, 0x607A, "<i", 3 * CPR)
    wire.controlword(0x1F)
    assert wire.statusword() & 0x1000, "set-point acknowledge before the next cycle"
    assert not reached(wire), "the new move is not reached yet"
    wire.controlword(0x0F)
    assert not wire.statusword() & 0x1000, "acknowledge falls with bit 4, before the next cycle"
    sync_until(wire, reached, 3000)
    assert abs(i32(wire, 0x6064) - 3 * CPR) <= 16


def test_profile_position_change_immediately_or_after_the_move() -> None:
    wire = enabled(Mode.PROFILE_POSITION, None)
    put(wire, 0x607A, "<i", 10 * CPR)
    wire.controlword(0x1F)
    wire.controlword(0x0F)
    wire.sync(100)
    put(wire, 0x607A, "<i", 2 * CPR)  # buffered: bit 5 clear, the first move finishes first
    wire.controlword(0x1F)
    wire.controlword(0x0F)
    seen = 0
    for _ in range(3000):
        wire.sync()
        seen = max(seen, i32(wire, 0x6064))
        if reached(wire):
            break
    assert seen >= 10 * CPR - 16 and abs(i32(wire, 0x6064) - 2 * CPR) <= 16
    put(wire, 0x607A, "<i", 10 * CPR)
    wire.controlword(0x1F)
    wire.controlword(0x0F)
    wire.sync(100)
    put(wire, 0x607A, "<i", 0)  # bit 5: at once, the move turns round before 10 turns
    wire.controlword(0x3F)
    wire.controlword(0x2F)
    seen = 0
    for _ in range(3000):
        wire.sync()
        seen = max(seen, i32(wire, 0x6064))
        if reached(wire):
            break
    assert seen < 6 * CPR and abs(i32(wire, 0x6064)) <= 16


def test_halt_stops_a_profile_move_and_release_resumes_it() -> None:
    wire = enabled(Mode.PROFILE_POSITION, None)
    put(wire, 0x607A, "<i", 8 * CPR)
    wire.controlword(0x1F)
    wire.controlword(0x0F)
    wire.sync(150)
    wire.controlword(0x10F)  # halt
    sync_until(wire, reached, 500)  # at standstill: target reached shows the halt ended
    assert abs(i32(wire, 0x606C)) <= 20
    assert wire.statusword() & 0x6F == 0x27, "halt keeps OPERATION ENABLED"
    wire.sync(100)
    stopped = i32(wire, 0x6064)
    assert 0 < stopped < 8 * CPR - CPR
    wire.sync(100)
    assert abs(i32(wire, 0x6064) - stopped) <= 16, "held at standstill"
    wire.controlword(0x0F)
    sync_until(wire, reached, 3000)
    assert abs(i32(wire, 0x6064) - 8 * CPR) <= 16


@pytest.mark.parametrize("load", LOADS.values(), ids=LOADS.keys())
def test_profile_velocity_ramps_to_the_target_and_halt_to_zero(load: tuple[float, float] | None) -> None:
    wire = enabled(Mode.PROFILE_VELOCITY, load)
    put(wire, 0x60FF, "<i", 1500)
    n = sync_until(wire, lambda w: reached(w) and abs(i32(w, 0x606C) - 1500) <= 20, 2000)
    assert n * 1e-3 >= 1500 / 10000 - 0.005  # not faster than 0x6083 allows
    wire.controlword(0x10F)
    sync_until(wire, lambda w: w.statusword() & 0x1000 and reached(w), 2000)  # bit 12: speed 0
    assert abs(i32(wire, 0x606C)) <= 20


@pytest.mark.parametrize("load", LOADS.values(), ids=LOADS.keys())
def test_profile_torque_follows_the_slope(load: tuple[float, float] | None) -> None:
    wire = enabled(Mode.PROFILE_TORQUE, load)
    put(wire, 0x6087, "<I", 2000)  # per mille per second
    put(wire, 0x6071, "<h", 100)
    wire.sync(20)
    torque = struct.unpack("<h", wire.read(0x6077)[4:6])[0]
    assert 20 <= torque <= 60, torque  # ~40 per mille after 20 ms on the slope
    n = sync_until(wire, reached, 200)
    assert n >= 20
    wire.sync(20)
    assert abs(struct.unpack("<h", wire.read(0x6077)[4:6])[0] - 100) <= 3
    assert i32(wire, 0x606C) > 0


@pytest.mark.parametrize("load", LOADS.values(), ids=LOADS.keys())
def test_cyclic_synchronous_position_follows_the_targets(load: tuple[float, float] | None) -> None:
    wire = enabled(Mode.CYCLIC_SYNC_POSITION, load)
    errors = []
    for k in range(1, 801):
        put(wire, 0x607A, "<i", 10 * k)  # 10 counts per ms: 73 rpm
        wire.sync()
        errors.append(10 * k - i32(wire, 0x6064))
    assert wire.statusword() & 0x1000, "bit 12: follows the command"
    assert max(abs(e) for e in errors[400:]) <= 16  # the feed-forward leaves a small lag
    wire.sync(100)
    assert reached(wire) and abs(i32(wire, 0x6064) - 8000) <= 16


@pytest.mark.parametrize("method", [35, 37])
def test_homing_on_the_current_position(method: int) -> None:
    wire = enabled(Mode.PROFILE_VELOCITY, None)
    put(wire, 0x60FF, "<i", 300)
    wire.sync(200)
    wire.controlword(0x06)  # leave enabled, change mode, home
    put(wire, 0x6060, "<b", Mode.HOMING)
    put(wire, 0x6098, "<b", method)
    put(wire, 0x607C, "<i", -1234)
    for cw in (0x07, 0x0F):
        wire.controlword(cw)
    sync_until(wire, lambda w: abs(i32(w, 0x606C)) <= 20, 500)
    assert wire.statusword() & 0x3400 == 0x0400, "not started"
    wire.controlword(0x1F)
    sync_until(wire, lambda w: w.statusword() & 0x3400 == 0x1400, 10)  # attained, target reached
    assert abs(i32(wire, 0x6064) + 1234) <= 16
    counter = int.from_bytes(wire.read(0x2103)[4:6], "little")
    shift = wire.node.amplifier.position_shift
    assert shift != 0
    assert counter == (i32(wire, 0x6064) - shift) & 0xFFFF, \
        "the card's 16-bit counter counts raw pulses: homing does not touch it"


@pytest.mark.parametrize("method, direction", [(34, 1), (33, -1)])
def test_homing_on_the_index_pulse(method: int, direction: int) -> None:
    wire = enabled(Mode.PROFILE_POSITION, (3e-4, 1e-4))
    put(wire, 0x607A, "<i", CPR // 2)  # half a turn: away from the index pulse at 0
    wire.controlword(0x1F)
    wire.controlword(0x0F)
    sync_until(wire, reached, 1000)
    put(wire, 0x6060, "<b", Mode.HOMING)  # a mode change while enabled
    put(wire, 0x6098, "<b", method)
    put(wire, 0x607C, "<i", 100)
    wire.controlword(0x1F)
    wire.sync(50)
    assert wire.statusword() & 0x3400 == 0, "in progress"
    assert i32(wire, 0x606C) * direction > 0
    sync_until(wire, lambda w: w.statusword() & 0x3400 == 0x1400, 3000)  # 60 rpm: at most one turn
    # the index pulse (a multiple of the counts per turn in the encoder's own count) now reads 100
    shift = wire.node.amplifier.position_shift
    assert (100 - shift) % CPR == 0
    assert abs(i32(wire, 0x606C)) <= 20


def test_homing_with_an_unsupported_method_is_an_error_and_bit4_low_interrupts() -> None:
    wire = enabled(Mode.HOMING, None)
    put(wire, 0x6098, "<b", 1)  # a limit-switch method: no switch here
    wire.controlword(0x1F)
    wire.sync(2)
    assert wire.statusword() & 0x3400 == 0x2000, "homing error (bit 13)"
    wire.controlword(0x0F)
    put(wire, 0x6098, "<b", 34)
    wire.controlword(0x1F)
    wire.sync(50)
    wire.controlword(0x0F)  # bit 4 falls during the search: interrupted
    wire.sync(2)
    assert wire.statusword() & 0x3400 == 0x0400


def test_csv_and_cst_keep_their_behaviour() -> None:
    wire = enabled(Mode.CYCLIC_SYNC_VELOCITY, None)
    put(wire, 0x60FF, "<i", 1000)
    sync_until(wire, reached, 500)
    assert wire.statusword() & 0x1000
    wire = enabled(Mode.CYCLIC_SYNC_TORQUE, None)
    put(wire, 0x6071, "<h", 100)
    wire.sync(10)
    assert abs(struct.unpack("<h", wire.read(0x6077)[4:6])[0] - 100) <= 3  # no slope in cst


def test_mode_written_again_by_rpdo4_changes_nothing() -> None:
    wire = enabled(Mode.CYCLIC_SYNC_POSITION, None)
    for k in range(1, 201):
        wire.frame(0x501, struct.pack("<ib", 5 * k, Mode.CYCLIC_SYNC_POSITION))  # RPDO4: target, mode
        wire.sync()
    assert abs(i32(wire, 0x6064) - 1000) <= 16
    assert wire.node.mode is Mode.CYCLIC_SYNC_POSITION
