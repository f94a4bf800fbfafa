"""One UNIQ PWM power amplifier and its brushless motor, advanced exactly per switching interval.

The card calls :meth:`PwmAmplifier.command` at its sample (PWM count 0..255, direction, the motor
resolver angle it commutates from, and whether the bridge is motoring or braking, with the
regenerated power shunted into the load resistors); the mechanics call
:meth:`PwmAmplifier.advance` with the motor angle and velocity at the start of the interval and get
the mean electromagnetic torque over it. Between the two, time runs in PWM periods of 64 µs: a
command takes effect at the next period start (the N80C196KC's PWM register reloads there), each
period is on for ``count/255`` of it and off for the rest, and every on/off sub-interval is solved
in closed form (:mod:`hil.amplifier.rl`), with the back-EMF frozen at the sub-interval's midpoint
angle. So the winding current has its real ripple, and a reading taken at an arbitrary instant
(the card's 8 kHz sample) sees one point of it.

**The bridge's two ways of switching** ("switching over from torquing to braking", §3.3):

* *motoring* (``regen`` false): on, the pair's high and low sides close, ``u = +V`` (``-V``
  reversed); off, the high side opens and the current freewheels through the diodes. It cannot
  brake below the bus voltage: with a light load the current goes discontinuous and the motor
  runs ahead of ``D V / k_e``.
* *braking* (``regen`` true): on, the pair is shorted (``u = 0``) and the back-EMF builds a
  braking current; off, every switch opens and that current returns through the diodes into the
  bus (a boost converter). The mean loop voltage in continuous conduction is ``(1 - D) V``; at
  count 0 nothing conducts (``|e| < V``) and the amplifier produces no torque at all.

**Connections.** ``SIX_STEP`` (the motor): the conducting pair (2 L, 2 R in series) chosen by the
commutation sector of the commanded resolver angle; torque = pair factor * ``k_phase`` * current.
``SINGLE_PHASE``: one winding (L, R) on the bridge with the rotor held, the §7.1 test circuit.

**Power off** shorts the phases (every low side closed, §3.5): the loop sees ``u = 0`` whatever
the PWM, and the back-EMF drives a braking current; the supply is disconnected and the bus bleeds
down through a 1 kΩ bleeder (so the card can see the amplifier is off from the bus voltage).

**Bus** (updated once per :meth:`advance`, its time constant 100 µs is solved exactly with the
mean bridge current as a source): ``C dV/dt = i_supply - i_bridge - V/R_shunt [shunt] - V/R_bleed
[off]``, the supply ``(V_s - V)/R_s`` only while positive (a rectifier cannot sink). Energy
regenerated into the shunt is counted in :attr:`PwmAmplifier.shunt_energy`.

**Temperature**: first order, copper loss ``R ∫i² dt`` in, ``(T - T_amb)/R_th`` out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

from hil import compiled
from hil.amplifier import commutation, rl
from hil.amplifier.params import PWM_COUNTS, BusParams, MotorParams
from hil.errors import HilError

#: a latched PWM command: (count, reverse, commutation sector, braking bridge, shunt on)
Command = tuple[int, bool, int, bool, bool]
#: what one advance's loop returns: (end current, time into the PWM period, the command latched at the end,
#: ∫ k i dt, ∫ i dt, ∫ i² dt, ∫ i_bus dt)
LoopResult = tuple[float, float, Command, float, float, float, float]
Loop = Callable[..., LoopResult]

BLEEDER_RESISTANCE = 1000.0  # Ω across the bus: what discharges it once the supply is off
_EPS = 1e-12  # s: times closer than this to a switching edge are on it
SECTOR_MEMO = 1 << 16  # resolver angles whose sector an amplifier remembers (the resolver word's values)


class AmplifierError(HilError, ValueError):
    """A command the amplifier cannot take (count outside 0..255, a non-finite angle or step)."""


class Connection(Enum):
    SIX_STEP = "six-step"
    SINGLE_PHASE = "single-phase"


@dataclass(frozen=True, slots=True)
class Sensed:
    """What the amplifier's sensors report to the card."""

    phase_current: float  # A, instantaneous current of the conducting pair (positive = forward torque)
    bus_voltage: float  # V
    bus_current: float  # A, mean over the last interval (drawn > 0, regenerated < 0)
    motor_temperature: float  # °C
    powered: bool


class PwmAmplifier:
    """See the module docstring."""

    def __init__(self, motor: MotorParams | None = None, bus: BusParams | None = None,
                 connection: Connection = Connection.SIX_STEP, *, pwm_phase: float = 0.0,
                 trace: bool = False, compiled: bool = True) -> None:
        self.motor = motor or MotorParams()
        self.bus = bus or BusParams()
        self.connection = connection
        single = connection is Connection.SINGLE_PHASE
        self._l = self.motor.inductance * (1.0 if single else 2.0)
        self._r = self.motor.resistance * (1.0 if single else 2.0)
        self._tau = self._l / self._r
        self._period = self.bus.pwm_period
        self.time = 0.0  # s since construction
        self.current = 0.0  # A in the loop
        self.bus_voltage = self.bus.supply_voltage
        self.bus_current = 0.0
        self.temperature = self.motor.ambient
        self.powered = True
        self.shunt_energy = 0.0  # J dumped into the load resistors
        # the PWM period runs from construction shifted by pwm_phase (0..1 of a period)
        self._in_period = (pwm_phase % 1.0) * self._period or self._period  # == period: at a start
        #: (count, reverse, sector, braking, shunt): the command latched (state) and the next (pending)
        self._pending: Command = (0, False, 0, False, False)
        self._state: Command = self._pending
        self._six = connection is Connection.SIX_STEP
        self._kph = self.motor.k_phase
        self._pole_pairs = self.motor.pole_pairs
        native = _native if compiled else None
        self._loop: Loop = native.advance if native is not None else _advance_loop
        # an older build of _rl without settle: its loop with the Python settle
        self._settle: Callable[..., tuple[float, float, float]] = getattr(native, "settle", _settle)
        b, m = self.bus, self.motor
        self._settle_constants = (b.supply_voltage, b.supply_resistance, b.capacitance, b.shunt_resistance,
                                  BLEEDER_RESISTANCE, m.ambient, m.thermal_resistance, m.thermal_time_constant)
        # the commutation sector of each resolver angle commanded (the card's are 65536 words): one lookup
        # instead of two function calls per command, 8000 a second
        self._sectors: dict[float, int] = {}
        self.mean_current = 0.0  # A, over the last advance
        self.trace: list[tuple[float, float]] | None = [(0.0, 0.0)] if trace else None

    # --- the card's side ----------------------------------------------------------------------

    def command(self, count: int, reverse: bool = False, resolver_angle: float = 0.0, regen: bool = False,
                shunt: bool | None = None) -> None:
        """Latch a PWM command; it takes effect at the next PWM period start. ``regen`` switches the
        bridge to braking; ``shunt`` (default: as ``regen``) puts the load resistors on the bus."""
        if not (isinstance(count, int) and 0 <= count <= PWM_COUNTS):
            raise AmplifierError(f"PWM count must be an integer 0..{PWM_COUNTS}, got {count!r}")
        if not math.isfinite(resolver_angle):
            raise AmplifierError(f"resolver angle must be finite, got {resolver_angle!r}")
        sectors = self._sectors
        sec = sectors.get(resolver_angle)
        if sec is None:
            if len(sectors) >= SECTOR_MEMO:
                sectors.clear()
            sec = sectors[resolver_angle] = commutation.sector(commutation.electrical_angle(resolver_angle,
                                                                                            self._pole_pairs))
        self._pending = (count, bool(reverse), sec, bool(regen), bool(regen if shunt is None else shunt))

    def power(self, on: bool) -> None:
        """Amplifier power on, or off (phases shorted: a brake)."""
        self.powered = bool(on)

    def sensed(self) -> Sensed:
        return Sensed(self.current, self.bus_voltage, self.bus_current, self.temperature, self.powered)

    @property
    def duty(self) -> float:
        return self._state[0] / PWM_COUNTS

    @property
    def compiled(self) -> bool:
        """Whether :meth:`advance` runs the compiled loop (hil/amplifier/_rl.c; a traced amplifier never does)."""
        return self._loop is not _advance_loop and self.trace is None

    # --- the mechanics' side ------------------------------------------------------------------

    def advance(self, dt: float, motor_angle: float = 0.0, motor_velocity: float = 0.0) -> float:
        """Run ``dt`` seconds with the rotor at ``motor_angle + motor_velocity * t``; return the mean
        electromagnetic torque (N·m, motor side) over the interval."""
        # 0 * x is (+-)0 for a finite x and NaN for an infinite or NaN one: one comparison tests all three
        # (no isfinite call each: the amplifier advances 8000 times a second)
        if not (0.0 * dt + 0.0 * motor_angle + 0.0 * motor_velocity == 0.0 and dt > 0.0):
            raise AmplifierError(f"advance needs a finite dt > 0 and a finite angle and velocity, got {dt!r}")
        loop = self._loop if self.trace is None else _advance_loop
        i, self._in_period, self._state, torque_impulse, q_sum, q2_sum, qb_sum = loop(
            self.current, self._in_period, self._state, self._pending, dt, motor_angle, motor_velocity,
            self._six, self.powered, self._kph, self._pole_pairs, self._r, self._tau, self._period,
            self.bus_voltage, PWM_COUNTS, _EPS, self.trace, self.time)
        self.current = i
        self.time += dt
        self.bus_current = qb_sum / dt
        self.mean_current = q_sum / dt
        self.bus_voltage, self.shunt_energy, self.temperature = self._settle(
            self.bus_voltage, self.bus_current, self.shunt_energy, self.temperature, dt, self._r * q2_sum / dt,
            self._state[4], self.powered, *self._settle_constants)
        return torque_impulse / dt


def _settle(v0: float, bus_current: float, shunt_energy: float, temperature: float, dt: float,
            copper_power: float, shunt: bool, powered: bool, supply_voltage: float, supply_resistance: float,
            capacitance: float, shunt_resistance: float, bleeder: float, ambient: float, thermal_resistance: float,
            thermal_time_constant: float) -> tuple[float, float, float]:
    """The bus and the winding temperature over one :meth:`PwmAmplifier.advance` (module docstring), from the
    loop's mean bridge current and copper loss: (bus voltage, shunt energy, temperature). The pure-Python
    path; _rl.c's ``settle`` is this compiled."""
    g_load = (1.0 / shunt_resistance if shunt and powered else 0.0) + (0.0 if powered else 1.0 / bleeder)
    v_end = _rc(v0, dt, g_load, bus_current, powered, supply_voltage, supply_resistance, capacitance)
    if powered and v_end > supply_voltage:  # the rectifier blocks
        v_end = _rc(v0, dt, g_load, bus_current, False, supply_voltage, supply_resistance, capacitance)
    if shunt and powered:
        v_mean = 0.5 * (v0 + v_end)
        shunt_energy += v_mean * v_mean / shunt_resistance * dt
    t_inf = ambient + copper_power * thermal_resistance
    temperature = t_inf + (temperature - t_inf) * math.exp(-dt / thermal_time_constant)
    return max(0.0, v_end), shunt_energy, temperature


def _rc(v0: float, dt: float, g_load: float, bus_current: float, with_supply: bool, supply_voltage: float,
        supply_resistance: float, capacitance: float) -> float:
    """The bus capacitor's voltage after ``dt`` with the load ``g_load``, the bridge drawing ``bus_current``
    and the supply connected or not: exact for a constant source."""
    g = g_load + (1.0 / supply_resistance if with_supply else 0.0)
    source = (supply_voltage / supply_resistance if with_supply else 0.0) - bus_current
    if g == 0.0:
        return v0 + source * dt / capacitance
    v_inf = source / g
    return v_inf + (v0 - v_inf) * math.exp(-dt * g / capacitance)


def _advance_loop(i: float, in_period: float, state: Command, pending: Command, dt: float, motor_angle: float,
                  motor_velocity: float, six: bool, powered: bool, kph: float, pp: int, r: float, tau: float,
                  period: float, v_bus: float, counts: int, eps: float, trace: list[tuple[float, float]] | None,
                  time: float) -> LoopResult:
    """The switching sub-intervals of one :meth:`PwmAmplifier.advance` (the pure-Python path; _rl.c's
    ``advance`` is this loop compiled): the end current and the PWM clock, the latched command, and the
    integrals of the torque factor times current, of the current, its square and the bus current."""
    count, reverse, sector_, braking, _shunt = state
    on_state, diode_state = rl.on_state, rl.diode_state
    el_angle, pair_factor, sector_of = commutation.electrical_angle, commutation.pair_factor, commutation.sector
    torque_impulse = q_sum = q2_sum = qb_sum = 0.0
    t = 0.0
    while dt - t > eps:
        if in_period >= period - eps:  # a PWM period starts: the command reloads
            in_period = 0.0
            state = pending
            count, reverse, sector_, braking, _shunt = state
        t_on = count * period / counts
        on = in_period < t_on - eps
        h = (t_on if on else period) - in_period
        if h > dt - t:
            h = dt - t
        if six:
            theta_e = el_angle(motor_angle + motor_velocity * (t + 0.5 * h), pp)
            k = kph * pair_factor(sector_ if powered else sector_of(theta_e), theta_e)
        else:
            k = 0.0
        e = k * motor_velocity
        if not powered or (on and braking):
            seg = on_state(i, 0.0, e, h, r, tau, v_bus)  # phases shorted
        elif on:
            seg = on_state(i, -v_bus if reverse else v_bus, e, h, r, tau, v_bus)
        elif braking:
            seg = diode_state(i, -v_bus, v_bus, e, h, r, tau, v_bus)  # all open: back to the bus
        elif reverse:
            seg = diode_state(i, -v_bus, 0.0, e, h, r, tau, v_bus)
        else:
            seg = diode_state(i, 0.0, v_bus, e, h, r, tau, v_bus)
        i, dq, dq2, dqb = seg
        torque_impulse += k * dq
        q_sum += dq
        q2_sum += dq2
        qb_sum += dqb
        t += h
        in_period += h
        if trace is not None:
            trace.append((time + t, i))
    return i, in_period, state, torque_impulse, q_sum, q2_sum, qb_sum


def _load_native() -> Any:
    """hil/amplifier/_rl.c when it was built (setup.py, optional) and HIL_PURE_PYTHON is not set."""
    return compiled.load("hil.amplifier._rl")


_native = _load_native()
