"""The amplifier's circuit pieces: the closed-form sub-intervals against a brute-force integration,
the commutation geometry, the bus, the brake, the temperature, and bad input."""

from __future__ import annotations

import math

import pytest
from amp_rig import ElbowLoad, Rig, current_loop

from hil.amplifier import AmplifierError, BusParams, Connection, MotorParams, PwmAmplifier, rl
from hil.amplifier import commutation as cm
from hil.errors import ConfigError

R, L, V = 0.753, 158e-6, 80.0
TAU = L / R


def brute(i: float, u_of: tuple[float, float] | float, e: float, dt: float, steps: int = 40_000) -> tuple[float, float]:
    """Euler with tiny steps; the diodes decide u from the current's sign each step; a step that
    would cross zero where no path conducts stops at zero."""
    h = dt / steps
    q = 0.0
    for _ in range(steps):
        if isinstance(u_of, float):
            u = u_of
        else:
            u_pos, u_neg = u_of
            if i > 0.0:
                u = u_pos
            elif i < 0.0:
                u = u_neg
            elif e < u_pos:
                u = u_pos
            elif e > u_neg:
                u = u_neg
            else:
                continue
        di = (u - R * i - e) / L * h
        stops = not isinstance(u_of, float) and i != 0.0 and (i + di) * i < 0.0
        i_new = 0.0 if stops else i + di  # a diode stops the current at zero; the next step decides again
        q += 0.5 * (i + i_new) * h
        i = i_new
    return i, q


@pytest.mark.parametrize(("i0", "rule", "e"), [
    (3.0, V, 20.0),  # on, motoring
    (-4.0, 0.0, 30.0),  # shorted (brake)
    (6.0, (0.0, V), 30.0),  # freewheel, decays to zero, then no path conducts
    (-2.0, (0.0, V), 30.0),  # regenerating through the high-side diode, back to zero
    (0.0, (0.0, V), 95.0),  # the EMF above the bus regenerates from rest
    (-5.0, (-V, V), 40.0),  # every switch open: the braking current returns to the bus
    (5.0, (-V, 0.0), -10.0),  # reverse motoring, off
])
def test_closed_form_matches_brute_force(i0: float, rule: tuple[float, float] | float, e: float) -> None:
    dt = 40e-6
    if isinstance(rule, float):
        seg = rl.on_state(i0, rule, e, dt, R, TAU, V)
    else:
        seg = rl.diode_state(i0, rule[0], rule[1], e, dt, R, TAU, V)
    i_ref, q_ref = brute(i0, rule, e, dt)
    i_end, charge, _, _ = seg
    assert i_end == pytest.approx(i_ref, abs=2e-3)
    assert charge == pytest.approx(q_ref, abs=2e-8 + 1e-3 * abs(q_ref))


def test_zero_current_rests_where_no_path_conducts() -> None:
    i_end, charge, _, bus_charge = rl.diode_state(0.0, 0.0, V, 40.0, 1e-4, R, TAU, V)
    assert (i_end, charge, bus_charge) == (0.0, 0.0, 0.0)


def test_flat_torque_constant_in_every_sector_and_late_commutation_costs_torque() -> None:
    for s in range(cm.SECTORS):
        mid = math.pi / 6 + (s + 0.5) * math.pi / 3
        assert cm.sector(mid) == s
        assert cm.pair_factor(s, mid) == pytest.approx(2.0)
    late = math.pi / 6 + 1.4 * math.pi / 3  # the rotor is 40 % into sector 1, still commutated as 0
    assert cm.pair_factor(0, late) < 2.0
    # 24 switchings per revolution (§7.1) with 4 pole pairs
    m = MotorParams()
    changes = sum(
        cm.sector(cm.electrical_angle(2 * math.pi * k / 4800, m.pole_pairs))
        != cm.sector(cm.electrical_angle(2 * math.pi * (k + 1) / 4800, m.pole_pairs))
        for k in range(4800)
    )
    assert changes == 24


def test_brake_when_power_off_holds_the_motor_back() -> None:
    """A back-driven motor (the arm falling) with the amplifier off brakes, with PWM 0 it coasts."""
    m = MotorParams()
    w = 50.0  # rad/s at the motor
    braked, coasting = PwmAmplifier(m), PwmAmplifier(m)
    braked.power(False)
    tb = tc = 0.0
    for k in range(400):
        angle = w * k / 8000
        coasting.command(0, resolver_angle=angle)  # the card commutates every sample
        tb = braked.advance(1 / 8000, angle, w)
        tc = coasting.advance(1 / 8000, angle, w)
    # shorted pair: steady braking torque -ke^2 w / (2R) (L/R << commutation step at this speed)
    assert tb == pytest.approx(-m.ke**2 * w / m.loop_resistance, rel=0.15)
    assert tc == 0.0  # e = 20 V < 80 V bus: no path conducts, the amplifier produces nothing
    assert not braked.sensed().powered and braked.sensed().bus_voltage < BusParams().supply_voltage


def test_stall_current_heats_the_motor_and_draws_from_the_bus() -> None:
    amp = PwmAmplifier()
    amp.command(24)
    for _ in range(8000):
        amp.advance(1 / 8000)
    s = amp.sensed()
    assert s.motor_temperature > amp.motor.ambient
    assert s.bus_current > 0.0 and s.bus_voltage < amp.bus.supply_voltage
    assert 8.0 < amp.mean_current < 12.0  # 24 counts at stall: about the 10 A current limit (§7.2)


def test_bad_input_is_a_typed_error() -> None:
    amp = PwmAmplifier()
    for bad in (256, -1, 3.5):
        with pytest.raises(AmplifierError):
            amp.command(bad)  # type: ignore[arg-type]
    with pytest.raises(AmplifierError):
        amp.advance(0.0)
    with pytest.raises(AmplifierError):
        amp.advance(1e-4, math.nan)
    with pytest.raises(ConfigError):
        MotorParams(inductance=-1.0)
    with pytest.raises(ConfigError):
        BusParams(pwm_frequency=0.0)
    assert Connection("single-phase") is Connection.SINGLE_PHASE


def braking_run(shunt: bool | None) -> tuple[PwmAmplifier, float]:
    """The elbow swung up at 1.5 rad/s and braked by the current loop (-300 N·m) until it stops: the
    motor delivers its kinetic energy to the bus. Returns the amplifier and the bus's peak voltage."""
    m = MotorParams()
    amp, load = PwmAmplifier(m), ElbowLoad(w=1.5)
    rig, loop = Rig(amp, load, shunt=shunt), current_loop(m)
    peak = 0.0
    while load.w > 0.0:
        rig.step_current(loop, -300.0)
        peak = max(peak, amp.bus_voltage)
    return amp, peak


def test_regeneration_is_dumped_into_the_load_resistors() -> None:
    (shunted, peak), (unshunted, peak_unshunted) = braking_run(None), braking_run(False)
    supply = shunted.bus.supply_voltage
    assert shunted.shunt_energy > 2.0  # joules into the load resistors (§3.3)
    assert unshunted.shunt_energy == 0.0
    assert peak < supply + 5.0  # the shunt holds the bus near the supply
    assert peak_unshunted > supply + 20.0  # without it the returned energy pumps the bus up
