"""Joint-card bench: each firmware model's cost per sample, and the download image's figures.

    .venv/bin/python bench/card.py [--samples N]

For every installed model (from the registry, so third-party models are measured too) it prints
the Python time per ``step()`` (best of several runs, inputs with the inter-card exchange filled),
the declared C50 cycles against the budget of the model's sample period (20,000 at 1 ms), and the
host-side build and card-side validation times of the model's image. The end-to-end download time
through the global memory belongs to the card process and is added in the marked section below.
"""

from __future__ import annotations

import argparse
import math
import time

from firmware_models import REGISTRY, FirmwareModel, SampleInputs, cycle_budget
from firmware_models.fixedpoint import FixedFormat
from hil.joint_card.converters import AnalogToDigital, DigitalToAnalog
from hil.joint_card.image import MAX_IMAGE_SIZE, RawParam, build_image, encode_image, load_image, parse_image


def make_inputs(n: int, period: float) -> list[SampleInputs]:
    out = []
    for k in range(n):
        t = k * period
        r = (math.sin(t), 0.5 * math.cos(2 * t))
        rd = (math.cos(t), -math.sin(2 * t))
        rdd = (-math.sin(t), -2 * math.cos(2 * t))
        q = (r[0] - 0.01 * math.sin(7 * t), r[1] + 0.01 * math.cos(5 * t))
        qd = (rd[0] + 0.02, rd[1] - 0.03)
        out.append(
            SampleInputs(
                k, period, r[0], rd[0], rdd[0], q[0], qd[0], 1, q, qd, r, rd, rdd,
                setpoint_current=2.0 * math.sin(50 * t), current=1.9 * math.sin(50 * t - 0.1),
            )
        )
    return out


def time_steps(model: FirmwareModel, inputs: list[SampleInputs], repeats: int) -> float:
    """Best-of-``repeats`` seconds per step."""
    best = math.inf
    step = model.step
    for _ in range(repeats):
        model.reset()
        t0 = time.perf_counter()
        for inp in inputs:
            step(inp)
        best = min(best, (time.perf_counter() - t0) / len(inputs))
    return best


def time_call(fn: object, repeats: int = 200) -> float:
    assert callable(fn)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=5000, help="samples per timing run")
    ap.add_argument("--repeats", type=int, default=5, help="timing runs per model (the best is kept)")
    args = ap.parse_args()

    print("Firmware models: cost per sample")
    header = (
        f"{'model':<12} {'period':>8} {'python':>10} {'% of T':>7} {'C50 cycles':>11} {'budget':>7} {'use':>6}  overrun"
    )
    print(header)
    print("-" * len(header))
    for cls in REGISTRY:
        period = cls.default_sample_period
        model = cls(cls.example_params(), period)
        inputs = make_inputs(args.samples, period)
        per_step = time_steps(model, inputs, args.repeats)
        budget = cycle_budget(period)
        cycles = model.cycle_cost()
        print(
            f"{cls.name:<12} {period * 1e3:>6.3f}ms {per_step * 1e6:>8.2f}us {100 * per_step / period:>6.2f}% "
            f"{cycles:>11,} {budget:>7,} {100 * cycles / budget:>5.1f}%  {'YES' if model.overrun_expected else 'no'}"
        )

    print()
    print("Converters: cost per conversion")
    dac, adc = DigitalToAnalog(), AnalogToDigital()
    print(f"  D/A write_volts      {time_call(lambda: dac.write_volts(3.21), 2000) * 1e6:8.2f} us")
    t_adc = time_call(lambda: adc.convert_samples(0.0, 0.0, 1.0, 1e-3, 2.0), 2000)
    print(f"  A/D convert_samples  {t_adc * 1e6:8.2f} us")

    print()
    print("Download images (pure part: no transfer)")
    print(f"{'model':<12} {'bytes':>6} {'build':>10} {'validate':>10}")
    for cls in REGISTRY:
        params = cls.example_params()
        data = build_image(cls.name, params)
        t_build = time_call(lambda c=cls, p=params: build_image(c.name, p), 50)
        t_load = time_call(lambda d=data: load_image(d), 50)
        print(f"{cls.name:<12} {len(data):>6} {t_build * 1e3:>8.3f}ms {t_load * 1e3:>8.3f}ms")
    # The worst case the card can meet: a full 16 KiB image (817 entries) checked and parsed.
    entries = [RawParam(f"p{i}", FixedFormat.INT16, 0) for i in range((MAX_IMAGE_SIZE - 40) // 20)]
    full = encode_image("pid", 1, 1e-3, entries)
    t_full = time_call(lambda: parse_image(full), 20)
    print(f"full-size image ({len(full)} bytes, {len(entries)} entries): CRC + parse {t_full * 1e3:.3f} ms")

    print()
    # ---------------------------------------------------------------------------------------------
    # DOWNLOAD TIME (end to end, 16 KiB image through the global memory's download area, with the
    # card's handshake): to be added by the engineer building the card process and the transfer.
    # Target: <= 20 ms. Print it here as:
    #     print(f"Download of a 16 KiB image: {t * 1e3:.2f} ms (target <= 20 ms)")
    # ---------------------------------------------------------------------------------------------
    print("Download of a 16 KiB image through global memory: not measured here yet (card process pending)")


if __name__ == "__main__":
    main()
