"""Small host API over a card's command and status blocks (docs/card.md, "Host API").

    from hil.host.axes import SetpointWriter, servo_on, set_mode, set_setpoint, read_status, wait_until
    with GlobalMemory.open("lab") as mem:
        set_mode(mem, 1, "POSITION")
        servo_on(mem, 1)
        wait_until(mem, 1, lambda s: s.servo_active, timeout=1.0)
        set_setpoint(mem, 1, 1.0)            # rad (joint side), converted with AxisScale.for_axis(1)
        print(read_status(mem, 1).position)
        writer = SetpointWriter(mem, 1)      # the same write, every sample of a trajectory (Host.play)
        writer.write(1.0, 0.0)

Axes are numbered from 1 (card window ``axis - 1``). Positions and velocities are in joint units
(rad, or m for a prismatic joint); the memory carries encoder counts, converted with an
:class:`~hil.joint_card.scaling.AxisScale` that must match the card's (both default to
``AxisScale.for_axis(axis)``). The host owns the command blocks: one host process writes them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware_models.errors import ImageErrorCode
from hil.canopen.protocol import State, state_of
from hil.errors import ConfigError
from hil.host.transfer import resolve_model_name
from hil.joint_card.converters import LSB, volts_to_code
from hil.joint_card.scaling import AxisScale
from hil.memory import AlgorithmControl, CardFault, CardState, ControlMode, GlobalMemory, ServoRequest
from hil.memory.records import RecordWriter


def _command(mem: GlobalMemory, axis: int):  # type: ignore[no-untyped-def]
    if not 1 <= axis <= mem.axes:
        raise ConfigError(f"no axis {axis}: memory {mem.name!r} has axes 1..{mem.axes}")
    return mem.card(axis - 1).command


def _scale(axis: int, scale: AxisScale | None) -> AxisScale:
    return scale if scale is not None else AxisScale.for_axis(axis)


def servo_on(mem: GlobalMemory, axis: int) -> None:
    """Request servo on (CSA12 step 1); the card takes the drive to OPERATION ENABLED."""
    _command(mem, axis).write(servo_request=int(ServoRequest.ON))


def servo_off(mem: GlobalMemory, axis: int) -> None:
    """Request servo off: the card sends disable operation (the drive goes to SWITCHED ON)."""
    _command(mem, axis).write(servo_request=int(ServoRequest.OFF))


def servo_reset(mem: GlobalMemory, axis: int) -> None:
    """Request a servo reset (CSA12 step 2): the card sends a fault reset edge on every change of the counter."""
    cmd = _command(mem, axis)
    cmd.write(reset_request=(cmd.reset_request + 1) & 0xFFFF)


def set_mode(mem: GlobalMemory, axis: int, mode: ControlMode | str) -> None:
    """IDLE (0 V), POSITION / VELOCITY / TRAJECTORY (the model runs), CURRENT (D/A = feedforward)."""
    m = ControlMode[mode.upper()] if isinstance(mode, str) else ControlMode(mode)
    _command(mem, axis).write(control_mode=int(m))


def set_setpoint(
    mem: GlobalMemory, axis: int, position: float, velocity: float = 0.0, *, scale: AxisScale | None = None
) -> None:
    """Position [joint unit] and velocity [joint unit/s] setpoints, written as one consistent record."""
    sc = _scale(axis, scale)
    _command(mem, axis).write(setpoint_position=sc.to_counts(position),
                              setpoint_velocity=sc.velocity_to_counts(velocity))


class SetpointWriter:
    """One axis's position and velocity setpoints written every sample (a trajectory's play), as
    :func:`set_setpoint` writes them: converted with the axis's scale, the command's other fields kept.

    The command is stored whole by a :class:`~hil.memory.records.RecordWriter` (seq + 1, the fields, a
    fresh CRC, one call), from the fields of the copy this writer stored last; when the words hold
    anything else (another writer's command, e.g. ``hil host servo off``, or a torn one), its fields are
    read first through the record's checked ``read()``, as the record's ``write()`` reads them. A count
    outside the fields' ranges goes through ``write()`` itself: its errors, unchanged.
    """

    __slots__ = ("_a", "_b", "_last", "_mm", "_p", "_p_range", "_to_counts", "_v", "_v_range",
                 "_velocity_to_counts", "_view", "_writer")

    def __init__(self, mem: GlobalMemory, axis: int, scale: AxisScale | None = None) -> None:
        sc = _scale(axis, scale)
        self._view = view = _command(mem, axis)
        self._writer = RecordWriter(view)
        self._p, self._v = self._writer.index["setpoint_position"], self._writer.index["setpoint_velocity"]
        self._p_range = view.info("setpoint_position").raw_range
        self._v_range = view.info("setpoint_velocity").raw_range
        self._to_counts, self._velocity_to_counts = sc.to_counts, sc.velocity_to_counts
        self._mm = mem.mapping
        self._a = 2 * view.address
        self._b = self._a + view.spec.size
        self._last = b""  # the record's words as this writer stored them last

    def write(self, position: float, velocity: float = 0.0) -> None:
        """Position [joint unit] and velocity [joint unit/s] setpoints, as one consistent record."""
        p, v = self._to_counts(position), self._velocity_to_counts(velocity)
        (p_lo, p_hi), (v_lo, v_hi) = self._p_range, self._v_range
        if not (type(p) is int and p_lo <= p <= p_hi and type(v) is int and v_lo <= v <= v_hi):
            self._view.write(setpoint_position=p, setpoint_velocity=v)  # the checked path refuses it
            return
        mm, values = self._mm, self._writer.values
        if mm[self._a : self._b] != self._last:  # written since by another writer (or never by this one)
            values[:] = self._view.read()[1:]  # after seq
        values[self._p] = p
        values[self._v] = v
        self._writer.store()
        self._last = mm[self._a : self._b]


def set_feedforward(mem: GlobalMemory, axis: int, volts: float) -> None:
    """Current feedforward in D/A volts (added to the model's output; the command itself in CURRENT mode),
    as the D/A code nearest it, saturated at the rails."""
    code, _ = volts_to_code(volts)
    _command(mem, axis).write(feedforward=code)


def algorithm_control(mem: GlobalMemory, axis: int, control: AlgorithmControl | str) -> None:
    """STOP (hold 0 V), START / NONE (run), RESET_STATE (the card clears the model's state on the change)."""
    c = AlgorithmControl[control.upper()] if isinstance(control, str) else AlgorithmControl(control)
    _command(mem, axis).write(algorithm_control=int(c))


@dataclass(frozen=True, slots=True)
class AxisStatus:
    """A card's status block in host units."""

    axis: int
    card_state: CardState
    faults: CardFault
    statusword: int
    drive_state: State | None
    download_error: ImageErrorCode
    position: float  # joint unit
    velocity: float  # joint unit/s
    position_counts: int
    dac_volts: float
    adc_volts: float
    dac_code: int
    adc_code: int
    sample_counter: int
    overrun_count: int
    heartbeat: int
    cycles_used: int
    model_name: str  # the installed model's full name when the truncated field identifies one
    model_version: int
    model_crc: int
    seq: int

    @property
    def servo_active(self) -> bool:
        return self.drive_state is State.OPERATION_ENABLED


def read_status(mem: GlobalMemory, axis: int, *, scale: AxisScale | None = None) -> AxisStatus:
    """One consistent read of the card's status block."""
    if not 1 <= axis <= mem.axes:
        raise ConfigError(f"no axis {axis}: memory {mem.name!r} has axes 1..{mem.axes}")
    sc = _scale(axis, scale)
    s = mem.card(axis - 1).status.read()
    name = s.algorithm_name
    text = name.rstrip(b"\0").decode("ascii", "replace") if isinstance(name, bytes) else str(name).rstrip("\0")
    return AxisStatus(
        axis=axis,
        card_state=CardState(s.card_state),
        faults=CardFault(s.fault_bits),
        statusword=s.drive_state,
        drive_state=state_of(s.drive_state) if s.drive_state else None,
        download_error=ImageErrorCode(s.download_error),
        position=sc.from_counts(s.position),
        velocity=sc.from_counts(s.velocity),
        position_counts=s.position,
        dac_volts=s.dac_code * LSB,
        adc_volts=s.adc_code * LSB,
        dac_code=s.dac_code,
        adc_code=s.adc_code,
        sample_counter=s.sample_counter,
        overrun_count=s.overrun_count,
        heartbeat=s.heartbeat,
        cycles_used=s.cycles_used,
        model_name=resolve_model_name(text),
        model_version=s.algorithm_version,
        model_crc=s.algorithm_crc,
        seq=s.seq,
    )


def wait_until(
    mem: GlobalMemory,
    axis: int,
    predicate: Callable[[AxisStatus], bool],
    timeout: float,
    *,
    scale: AxisScale | None = None,
    poll: float = 0.001,
) -> AxisStatus:
    """Poll the status until ``predicate(status)`` holds; TimeoutError (with the last status) after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        status = read_status(mem, axis, scale=scale)
        if predicate(status):
            return status
        if time.monotonic() > deadline:
            raise TimeoutError(f"axis {axis}: condition not met within {timeout:g} s; last status {status}")
        time.sleep(poll)


def wait_samples(mem: GlobalMemory, axis: int, samples: int, timeout: float) -> AxisStatus:
    """Wait until the card has run ``samples`` more samples."""
    start = read_status(mem, axis).sample_counter
    return wait_until(mem, axis, lambda s: (s.sample_counter - start) & 0xFFFFFFFF >= samples, timeout)
