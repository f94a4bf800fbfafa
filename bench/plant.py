"""Plant benchmark: the cost of one 1 ms sample (µs) against the target of ≤ 100 µs for the 4-axis SCARA.

For each case five figures, median over repeats of ``--samples`` samples each
(``--best``: the fastest repeat, for a machine shared with other work):
  generic   the baseline: Plant.advance(1 ms) on the generic Python path (the model's fused kernels
            switched off), which is what every sub-step ran before the kernels existed;
  python    Plant.advance(1 ms) on the Python path with the fused kernels (``compiled=False``, as
            with HIL_PURE_PYTHON=1);
  dynamics  Plant.advance(1 ms) as the plant runs it: the compiled sub-step loop (hil/plant/_step.c)
            when it was built: RK4 sub-steps (0.25 ms by default), friction, stops;
  plant     one PlantProcess period without its wait and without the transport: a torque frame
            per axis parsed and applied, the integration, a shaft frame per axis built;
  +virtual  the same, sending the shaft frames on python-can's in-process virtual bus (whose
            send deep-copies every frame: a transport cost, shown for reference).
The drive torques change every sample (a slow sine per axis), so the coupled terms are exercised;
the SCARA quill starts on its bottom stop (gravity), the usual resting case.

    .venv/bin/python bench/plant.py [--samples 2000] [--repeats 5] [--step 0.00025] [--best]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

from hil.bus import open_bus
from hil.plant import Plant, registry
from hil.plant.link import torque_frame
from hil.plant.process import PlantProcess

TARGET_US = 100.0

CASES: list[tuple[str, str, list[int] | None, list[float] | None, list[float]]] = [
    # label, model, active joints (None: all), initial q, torque amplitudes (motor N*m)
    ("scara 1 axis", "scara", [0], [0.0, 0.5, 0.175, 0.0], [0.05, 0.0, 0.0, 0.0]),
    ("scara 4 axes", "scara", None, [0.0, 0.5, 0.175, 0.0], [0.05, 0.03, 0.2, 0.001]),
    ("uniq 3 axes", "uniq", None, [0.0, 0.3, 0.5], [0.2, 2.2, 0.8]),
]


def _median_us(run: Callable[[int], None], samples: int, repeats: int) -> float:
    """Median µs per sample over ``repeats`` runs (or the best run with --best, for a loaded machine)."""
    costs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(samples)
        costs.append((time.perf_counter() - t0) / samples * 1e6)
    return min(costs) if BEST else statistics.median(costs)


BEST = False


def bench_case(model_name: str, active: list[int] | None, q0: list[float] | None, amps: list[float],
               samples: int, repeats: int, step: float) -> tuple[float, float, float, float, float]:
    def torque(j: int, k: int) -> float:
        return amps[j] * math.sin(2 * math.pi * 0.5 * k * 1e-3 + j)

    def dynamics_of(plant: Plant) -> Callable[[int], None]:
        def dynamics(count: int) -> None:
            for k in range(count):
                for j in plant.active:
                    plant.set_motor_torque(j, torque(j, k))
                plant.advance(1e-3)
        return dynamics

    joints = Plant(registry.create(model_name), active=active, q0=q0, max_step=step).active
    generic_plant = Plant(registry.create(model_name), active=active, q0=q0, max_step=step, compiled=False)
    generic_plant._kernels = None
    generic = _median_us(dynamics_of(generic_plant), samples, repeats)
    python = _median_us(dynamics_of(Plant(registry.create(model_name), active=active, q0=q0, max_step=step,
                                          compiled=False)), samples, repeats)
    dyn = _median_us(dynamics_of(Plant(registry.create(model_name), active=active, q0=q0, max_step=step)),
                     samples, repeats)

    bus = open_bus("virtual:bench-plant")
    sink = open_bus("virtual:bench-plant")
    try:
        process = PlantProcess(bus, Plant(registry.create(model_name), active=active, q0=q0, max_step=step))
        frames = [[torque_frame(j + 1, torque(j, k)) for j in joints] for k in range(samples)]

        def period(count: int) -> None:
            for k in range(count):
                for msg in frames[k]:
                    process.handle_frame(msg)
                process.plant.advance(1e-3)
                process.shaft_frames()

        def period_sent(count: int) -> None:
            for k in range(count):
                for msg in frames[k]:
                    process.handle_frame(msg)
                process.plant.advance(1e-3)
                process.publish()
            while sink.recv(timeout=0) is not None:
                pass

        own = _median_us(period, samples, repeats)
        sent = _median_us(period_sent, samples, repeats)
    finally:
        bus.shutdown()
        sink.shutdown()
    return generic, python, dyn, own, sent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--step", type=float, default=0.25e-3, help="RK4 sub-step bound in s")
    parser.add_argument("--best", action="store_true", help="report the best repeat instead of the median")
    args = parser.parse_args()
    global BEST
    BEST = args.best
    print(f"plant cost per 1 ms sample, RK4 sub-step {args.step * 1e3:g} ms "
          f"({math.ceil(1e-3 / args.step - 1e-9)} per sample), {'best' if BEST else 'median'} of "
          f"{args.repeats} x {args.samples} samples; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'case':<14} {'generic µs':>11} {'python µs':>10} {'dynamics µs':>12} {'plant µs':>9} "
          f"{'+virtual µs':>12}   target: plant ≤ {TARGET_US:g} µs")
    for label, name, active, q0, amps in CASES:
        generic, python, dyn, own, sent = bench_case(name, active, q0, amps, args.samples, args.repeats, args.step)
        verdict = "meets target" if own <= TARGET_US else "MISSES target"
        print(f"{label:<14} {generic:>11.1f} {python:>10.1f} {dyn:>12.1f} {own:>9.1f} {sent:>12.1f}   {verdict}")


if __name__ == "__main__":
    main()
