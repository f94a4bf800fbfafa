"""Seed 002's findings at component level, each measured on the emulated amplifier, card routine and
elbow load (tests/amplifier/amp_rig.py), never read from a constant.

* §7.1: one phase at 50 % duty swings ~16 A peak to peak; 2x inductance and 5x PWM frequency cut
  that to about a tenth.
* §5.1, Fig. 4: the current read at 8 kHz misrepresents the true current by the order of the ripple.
* §7.2: the PWM count for maximum torque at zero velocity is about 24.
* §6, §7.3, Fig. 7: with the delivered regeneration routine the PWM drops to zero whenever the torque
  command turns negative, more often with the gain x20; the fixed routine has no dropout.
"""

from __future__ import annotations

import math
from collections import defaultdict

import pytest
from amp_rig import TORQUE_LSB, VELOCITY_LSB, ElbowLoad, Rig, Sample, T, current_loop, voltage_loop

from firmware_models.uniq_voltage import RegenRoutine, VoltageLoop
from hil.amplifier import GEAR_RATIO, PWM_FREQUENCY, BusParams, Connection, MotorParams, PwmAmplifier


def single_phase_ripple(inductance_factor: float = 1.0, frequency_factor: float = 1.0) -> float:
    """Peak-to-peak current of one winding at 50 % duty, rotor held, once the mean has settled."""
    bus = BusParams(pwm_frequency=PWM_FREQUENCY * frequency_factor)
    amp = PwmAmplifier(MotorParams().scaled(inductance_factor), bus, Connection.SINGLE_PHASE, trace=True)
    amp.command(128)  # 128/255 = 50.2 %
    settle = 10 * amp.motor.scaled(inductance_factor).inductance / amp.motor.resistance
    periods = math.ceil(settle / bus.pwm_period)
    for _ in range(periods + 20):
        amp.advance(bus.pwm_period)
    assert amp.trace is not None
    last = [i for t, i in amp.trace if t >= (periods + 10) * bus.pwm_period]
    return max(last) - min(last)


def test_single_phase_ripple_at_50_percent_duty_is_about_16_A() -> None:
    pp = single_phase_ripple()
    assert 14.5 <= pp <= 17.5, pp  # §7.1: "peak-to-peak current swings of up to 16 A"


def test_double_inductance_and_five_times_pwm_frequency_cut_the_ripple_to_a_tenth() -> None:
    ratio = single_phase_ripple(2.0, 5.0) / single_phase_ripple()
    assert 0.08 <= ratio <= 0.12, ratio  # §7.1: "reduced to one-tenth of their previous value"


def elbow_under_current_control(seconds: float, trace: bool = False) -> tuple[list[Sample], PwmAmplifier, float]:
    """A 0.5 Hz, ±0.5 rad sinusoid on the elbow: eq. 1 (Ki = 0) with gravity feedforward computed at
    the card rate, the §5.1 current loop under it. Returns the samples, the amplifier and the max
    tracking error."""
    m = MotorParams()
    amp = PwmAmplifier(m, trace=trace)
    load = ElbowLoad()
    rig, loop = Rig(amp, load), current_loop(m)
    kp, kd = 4000.0, 300.0
    samples, worst = [], 0.0
    for k in range(round(seconds / T)):
        t = k * T
        qd, wd = 0.5 * math.sin(math.pi * t), 0.5 * math.pi * math.cos(math.pi * t)
        tau = kp * (qd - load.q) + kd * (wd - load.w) + load.gravity * math.cos(load.q)
        samples.append(rig.step_current(loop, tau))
        worst = max(worst, abs(qd - load.q))
    return samples, amp, worst


def test_sampled_current_misrepresents_the_true_current_by_the_order_of_the_ripple() -> None:
    samples, amp, worst = elbow_under_current_control(1.5, trace=True)
    assert worst < 0.05  # the loop does work: it tracks
    body = samples[800:]  # after the start-up transient
    # the reading taken at the start of a sample against the true mean current over that sample
    errors = [s.reading - s.mean_current for s in body]
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    periods: dict[int, list[float]] = defaultdict(list)
    assert amp.trace is not None
    for t, i in amp.trace:
        if t >= 800 * T:
            periods[int(t / amp.bus.pwm_period)].append(i)
    ripple = sum(max(v) - min(v) for v in periods.values()) / len(periods)
    assert ripple > 2.0  # a real ripple of amperes, from the 79 µH phases
    assert 0.2 * ripple <= rms <= 2.0 * ripple, (rms, ripple)
    # and the readings oscillate: more than half the samples are off by more than 10 % of the ripple
    assert sum(abs(e) > 0.1 * ripple for e in errors) > len(errors) / 2


def test_pwm_count_for_maximum_torque_at_zero_velocity_is_about_24() -> None:
    m = MotorParams()
    amp, load = PwmAmplifier(m), ElbowLoad(locked=True)
    rig, loop = Rig(amp, load), current_loop(m)
    limit = m.torque_limit * loop.p.gear
    samples = [rig.step_current(loop, limit) for _ in range(4000)]
    settled = samples[-1600:]
    count = sum(s.count for s in settled) / len(settled)
    torque = sum(s.torque for s in settled) / len(settled)
    assert 21 <= count <= 27, count  # §7.2: "about 24"
    assert torque == pytest.approx(m.torque_limit, rel=0.05)  # and that count does give the maximum torque


def elbow_under_voltage_control(routine: RegenRoutine, kp: float) -> tuple[int, int, int, int]:
    """A 1.2 rad cycloidal lift of the elbow in 2.4 s under §5.2 voltage control, torque command by
    eq. 2 at 1 kHz (Kp only). Returns (dropout samples, of them with a negative torque command,
    samples moving, dropouts): a dropout sample has a PWM count of 0 while the velocity command is
    at least 0.2 rad/s, a dropout is a run of them."""
    m = MotorParams()
    amp, load = PwmAmplifier(m), ElbowLoad(q=-0.6)
    rig, loop = Rig(amp, load), voltage_loop(m, routine)
    q0, q1, move = -0.6, 0.6, 2.4
    tau_word = 0
    dropouts = negative = moving = events = 0
    out = False
    for k in range(round(3.0 / T)):
        u = min(1.0, k * T / move)
        qd = q0 + (q1 - q0) * (u - math.sin(2 * math.pi * u) / (2 * math.pi))
        wd = (q1 - q0) / move * (1 - math.cos(2 * math.pi * u)) if u < 1.0 else 0.0
        if k % 8 == 0:  # the controller support module at 1 kHz writes the dual-port words
            tau_word = round(kp * (qd - load.q) / TORQUE_LSB)
        velocity_word = round(wd / VELOCITY_LSB)
        s = rig.step_voltage(loop, tau_word, velocity_word)
        dropped = abs(velocity_word) * VELOCITY_LSB >= 0.2 and s.count == 0
        if abs(velocity_word) * VELOCITY_LSB >= 0.2:
            moving += 1
            if dropped:
                dropouts += 1
                negative += tau_word < 0
        events += dropped and not out
        out = dropped
    return dropouts, negative, moving, events


def test_seed_routine_drops_out_on_negative_torque_and_the_fixed_one_never() -> None:
    runs = []
    for kp in (2000.0, 40000.0):  # a reduced gain (§6), and x20
        dropouts, negative, moving, events = elbow_under_voltage_control(RegenRoutine.SEED, kp)
        assert dropouts > 0.02 * moving
        assert negative >= 0.9 * dropouts  # Fig. 7: "drops to zero whenever ... the torque command becomes negative"
        fixed = elbow_under_voltage_control(RegenRoutine.FIXED, kp)
        assert fixed[0] == fixed[3] == 0
        runs.append(events)
    assert runs[1] > runs[0]  # §6: with the gain x20 "the number of dropouts increases"


def test_seed_regeneration_term_falls_with_the_velocity_command_and_truncates_to_zero() -> None:
    seed = voltage_loop(MotorParams(), RegenRoutine.SEED)
    fixed = voltage_loop(MotorParams(), RegenRoutine.FIXED)
    tau = -round(1.0 / TORQUE_LSB)  # -1 N·m: small, and opposing a positive velocity command

    def count(loop: VoltageLoop, w: float) -> int:
        out = loop.step(tau, round(w / VELOCITY_LSB))
        assert out.regen
        return out.count

    seed_counts = [count(seed, w) for w in (0.02, 0.05, 0.2, 1.0)]
    assert seed_counts == sorted(seed_counts, reverse=True) and seed_counts[0] > seed_counts[-1]
    assert seed_counts[-1] == 0  # §7.3: "a small torque command may make the PWM signal ... zero"
    assert all(count(fixed, w) > 0 for w in (0.02, 0.05, 0.2, 1.0))


def test_voltage_control_holds_maximum_torque_at_zero_velocity_with_about_24_counts() -> None:
    """§5.2's holding term at zero velocity: the motor limit asked for, the count and the torque the
    amplifier then delivers to a locked rotor."""
    m = MotorParams()
    amp, load = PwmAmplifier(m), ElbowLoad(locked=True)
    rig, loop = Rig(amp, load), voltage_loop(m, RegenRoutine.SEED)
    limit_word = round(m.torque_limit * GEAR_RATIO / TORQUE_LSB)
    samples = [rig.step_voltage(loop, limit_word, 0) for _ in range(2000)]
    assert 21 <= samples[-1].count <= 27
    torque = sum(s.torque for s in samples[-800:]) / 800
    assert torque == pytest.approx(m.torque_limit, rel=0.1)
