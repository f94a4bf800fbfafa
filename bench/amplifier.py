"""Amplifier benchmark: the cost (µs) of one 125 µs card step of seed 002's PWM amplifier model.

The next step of issue 13 runs three amplifiers and three cards in lock-step at 8 kHz, so one
card step (all three axes) has 125 µs of wall time for real time. Cases, each the median over
``--repeats`` runs of ``--samples`` steps (``--best``: the fastest run, for a loaded machine):

  amplifier        PwmAmplifier.command + advance(125 µs), motoring, the rotor turning at
                   100 rad/s and the count changing every step (2 PWM periods, 4-5 sub-intervals);
  braking          the same with the bridge braking (diode transitions solved inside the period);
  +current loop    the §5.1 current PI (uniq_current) before each step;
  +voltage loop    the §5.2 voltage control with the seed routine (uniq_voltage) before each step;
  3 axes           three amplifiers with their current loops, the 8 kHz budget's real load.

Why scalar Python and not numpy: one step is 4-5 sub-intervals per axis, each depending on the
previous one's end current and on data-dependent branches (which diode conducts, whether the
current crosses zero); the three axes switch at different instants (their counts differ), so
they cannot share one vector of sub-intervals. That leaves numpy one call per scalar operation,
and a numpy ufunc call on a scalar costs several times math's (the last lines print both).

    .venv/bin/python bench/amplifier.py [--samples 4000] [--repeats 5] [--best]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from firmware_models.uniq_current import CurrentLoop, CurrentLoopParams
from firmware_models.uniq_voltage import RegenRoutine, VoltageLoop, VoltageLoopParams
from hil.amplifier import CARD_SAMPLE_PERIOD, GEAR_RATIO, MotorParams, PwmAmplifier

BUDGET_US = CARD_SAMPLE_PERIOD * 1e6  # 125 µs: one 8 kHz card step
BEST = False
W = 100.0  # rad/s at the motor: half the saturation speed


def _cost_us(run: Callable[[int], None], samples: int, repeats: int) -> float:
    costs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(samples)
        costs.append((time.perf_counter() - t0) / samples * 1e6)
    return min(costs) if BEST else statistics.median(costs)


def _current_loop(m: MotorParams) -> CurrentLoop:
    kp = 0.5
    return CurrentLoop(CurrentLoopParams(kp, kp * m.loop_resistance / (2 * m.inductance), 80.0, m.ke, m.ke,
                                         GEAR_RATIO, m.torque_limit * GEAR_RATIO, 80.0, 32.0))


def _voltage_loop(m: MotorParams) -> VoltageLoop:
    return VoltageLoop(VoltageLoopParams.from_motor(
        ke=m.ke, resistance_loop=m.loop_resistance, kt=m.ke, v_bus=80.0, gear=GEAR_RATIO, torque_lsb=0.02,
        velocity_lsb=0.01, tau_limit=m.torque_limit * GEAR_RATIO, routine=RegenRoutine.SEED))


def case_amplifier(braking: bool) -> Callable[[int], None]:
    amp = PwmAmplifier()

    def run(n: int) -> None:
        angle = 0.0
        for k in range(n):
            amp.command(100 + (k & 31), False, angle, braking)
            amp.advance(CARD_SAMPLE_PERIOD, angle, W)
            angle += W * CARD_SAMPLE_PERIOD
    return run


def case_current(axes: int) -> Callable[[int], None]:
    m = MotorParams()
    pairs = [(PwmAmplifier(m), _current_loop(m)) for _ in range(axes)]

    def run(n: int) -> None:
        angle = 0.0
        for k in range(n):
            tau = 100.0 * math.sin(k * 1e-3)
            for amp, loop in pairs:
                cmd = loop.step(tau, amp.current, W)
                amp.command(cmd.count, cmd.reverse, angle, cmd.regen)
                amp.advance(CARD_SAMPLE_PERIOD, angle, W)
            angle += W * CARD_SAMPLE_PERIOD
    return run


def case_voltage() -> Callable[[int], None]:
    m = MotorParams()
    amp, loop = PwmAmplifier(m), _voltage_loop(m)

    def run(n: int) -> None:
        angle = 0.0
        for k in range(n):
            cmd = loop.step(round(500 * math.sin(k * 1e-3)), 100)
            amp.command(cmd.count, cmd.reverse, angle, cmd.regen)
            amp.advance(CARD_SAMPLE_PERIOD, angle, W)
            angle += W * CARD_SAMPLE_PERIOD
    return run


def _exp_costs(n: int = 200_000) -> tuple[float, float, float]:
    x, v = 0.3, np.array([0.3, 0.2, 0.1])
    t0 = time.perf_counter()
    for _ in range(n):
        math.exp(x)
    t1 = time.perf_counter()
    for _ in range(n):
        np.exp(x)
    t2 = time.perf_counter()
    for _ in range(n):
        np.exp(v)
    t3 = time.perf_counter()
    return (t1 - t0) / n * 1e9, (t2 - t1) / n * 1e9, (t3 - t2) / n * 1e9


def main() -> None:
    global BEST
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--best", action="store_true", help="report the fastest repeat (for a loaded machine)")
    args = ap.parse_args()
    BEST = args.best
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (figures under load are not final)")
    print(f"{'case':<16}{'µs/step':>10}{'of 125 µs':>12}")
    cases: list[tuple[str, Callable[[int], None]]] = [
        ("amplifier", case_amplifier(False)),
        ("braking", case_amplifier(True)),
        ("+current loop", case_current(1)),
        ("+voltage loop", case_voltage()),
        ("3 axes", case_current(3)),
    ]
    for label, run in cases:
        us = _cost_us(run, args.samples, args.repeats)
        print(f"{label:<16}{us:>10.1f}{us / BUDGET_US:>11.0%}")
    m_exp, np_exp, np_vec = _exp_costs()
    print(f"exp per call: math {m_exp:.0f} ns, numpy scalar {np_exp:.0f} ns, numpy 3-vector {np_vec:.0f} ns")


if __name__ == "__main__":
    main()
