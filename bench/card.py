"""Joint-card bench: each firmware model's cost per sample, and the download image's figures.

    .venv/bin/python bench/card.py [--samples N]

For every installed model (from the registry, so third-party models are measured too) it prints
the Python time per ``step()`` (best of several runs, inputs with the inter-card exchange filled),
the declared C50 cycles against the budget of the model's sample period (20,000 at 1 ms), and the
host-side build and card-side validation times of the model's image, and the end-to-end download
time of a 16 KiB image through the global memory to a ``hil card`` process (target <= 20 ms).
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


def full_image() -> bytes:
    """An image of exactly MAX_IMAGE_SIZE bytes: 815 INT16 entries and 2 Q16.16 entries for ``pid``."""
    entries = [RawParam(f"p{i}", FixedFormat.INT16, i) for i in range(815)]
    entries += [RawParam(f"q{i}", FixedFormat.Q16_16, i) for i in range(2)]
    data = encode_image("pid", 1, 1e-3, entries)
    assert len(data) == MAX_IMAGE_SIZE, len(data)
    return data


def bench_download(repeats: int) -> None:
    """Download through a real memory to a ``hil card`` process (paced, on a virtual bus of its own).

    The 16 KiB image is refused by the card (its entries are not pid's parameters) only after the
    complete transfer, both CRC checks and the parse of all 817 entries, so its time to the answer is
    the full end-to-end path; the whole call adds the host's own re-check that words the refusal. A
    real pid image shows the accepted path, and with ``wait_active`` the switch at the next sample
    boundary.
    """
    import os
    import shutil
    import statistics
    import subprocess
    import sys

    from hil.host.transfer import DownloadRefused, download, download_image
    from hil.memory import GlobalMemory, remove
    from hil.rundir import scratch_run_dir

    run_dir = str(scratch_run_dir("hil-bench-card-"))
    os.environ["HIL_RUN_DIR"] = run_dir
    name = f"benchcard{os.getpid()}"
    mem = GlobalMemory.create(name, axes=1)
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "card", "--axis", "1", "--can",
                             f"virtual:{name}", "--memory", name, "--sync-producer"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    try:
        deadline = time.monotonic() + 10
        while mem.card(0).status.read().sample_counter < 10:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("the card process did not start")
            time.sleep(0.01)
        data = full_image()
        pid = {"kp": 80.0, "kd": 12.0}

        def timed(fn: object) -> tuple[list[float], list[float]]:
            """(seconds to the card's answer, seconds of the whole call) per run."""
            assert callable(fn)
            answer, call = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                try:
                    answer.append(fn().elapsed)
                except DownloadRefused as exc:  # the full image: refused after the complete path
                    answer.append(exc.elapsed)
                call.append(time.perf_counter() - t0)
            return answer, call

        print(f"Download through global memory to a card process ({repeats} runs; median / max, ms)")
        print(f"  {'':<28} {'to the answer':>17}   {'whole call':>17}")
        rows = [
            ("16 KiB image, 4 KiB chunks", lambda: download_image(mem, 1, data, chunk_size=4096, wait_active=False)),
            ("16 KiB image, one chunk", lambda: download_image(mem, 1, data, chunk_size=16384, wait_active=False)),
            ("pid image (146 B), answer", lambda: download(mem, 1, "pid", pid, wait_active=False)),
            ("pid image, until it runs", lambda: download(mem, 1, "pid", pid, wait_active=True)),
        ]
        full = None
        for label, fn in rows:
            answer, call = timed(fn)
            med = statistics.median(answer)
            if full is None:
                full = med
            print(f"  {label:<28} {med * 1e3:7.2f} / {max(answer) * 1e3:7.2f}   "
                  f"{statistics.median(call) * 1e3:7.2f} / {max(call) * 1e3:7.2f}")
        assert full is not None
        print(f"Download of a 16 KiB image: {full * 1e3:.2f} ms (target <= 20 ms)")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        mem.close()
        remove(name)
        shutil.rmtree(run_dir, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=5000, help="samples per timing run")
    ap.add_argument("--repeats", type=int, default=5, help="timing runs per model (the best is kept)")
    ap.add_argument("--downloads", type=int, default=20, help="downloads per figure of the download bench")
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
    # card's handshake). Target: <= 20 ms.
    # ---------------------------------------------------------------------------------------------
    bench_download(args.downloads)


if __name__ == "__main__":
    main()
