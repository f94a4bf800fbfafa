"""The host's per-sample instant stays lean: Python calls per sample of the logger's read and of a setpoint
write, counted with ``sys.setprofile`` (Python and C calls, load-independent), on a real memory; and the
setpoint writer that keeps the write cheap stays exact: the same bytes, answers and errors as the record's
checked write (hil.host.axes.set_setpoint) for every value, beside other writers and torn records.

The whole host process of the 4-axis lock-step SCARA with 20 signals logged made 126.6 calls per sample
before these cuts and 28.4 after (~18 of them the bus client's wait to the instant); playing a move,
207.6 and 62.0 (cProfile around Host.run and Host.play; the commit that added this file has the figures).
"""

from __future__ import annotations

import functools
import math
import random
import sys
from collections.abc import Callable
from types import FrameType
from typing import Any

from hil.host import axes as axes_api
from hil.host.logger import SignalLogger
from hil.joint_card.scaling import AxisScale
from hil.memory import ConsistencyError, ControlMode, GlobalMemory, remove
from hil.memory.errors import FieldValueError
from hil.memory.records import RecordWriter

AXES = 4
SCALES = {ax: AxisScale.for_axis(ax) for ax in range(1, AXES + 1)}
SAMPLES = 200
#: calls per sample of SignalLogger.sample, 20 signals of 4 axes: 7 when this test was written, 108.6 before
MAX_LOGGER_CALLS = 10
#: calls per setpoint write of one axis (conversions, store), with hil/memory/_frame.c built and without
#: (HIL_PURE_PYTHON=1): 8 and 11 when this test was written; set_setpoint's checked write (what
#: Host.set_setpoints called before) makes 22
MAX_WRITE_CALLS = {True: 10, False: 13}
def _calls(work: Callable[..., None], *args: Any) -> int:
    """Calls made inside ``work(*args)`` (its own call and that of sys.setprofile(None) not counted)."""
    calls = -2

    def count(frame: FrameType, event: str, arg: object) -> None:
        nonlocal calls
        if event in ("call", "c_call"):
            calls += 1

    sys.setprofile(count)
    try:
        work(*args)
    finally:
        sys.setprofile(None)
    return calls


def _sample(logger: SignalLogger, k: int) -> None:
    logger.sample(k * 1e-3, k)


def _write_all(writers: list[axes_api.SetpointWriter], q: float) -> None:
    for w in writers:
        w.write(q, 0.5)


def test_a_logged_sample_makes_few_calls(mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=AXES) as host:
        cards = [GlobalMemory.open(mem_name, side="card", card=n) for n in range(AXES)]
        try:
            logger = SignalLogger(host, SCALES, SignalLogger.default_signals(range(1, AXES + 1)))
            calls = 0
            for k in range(SAMPLES):
                for n, card in enumerate(cards):  # every status new each sample, as the cards write them
                    card.card(n).status.write(position=k * (n + 1), dac_code=k % 2048)
                calls += _calls(_sample, logger, k)
        finally:
            for m in cards:
                m.close()
    per_sample = calls / SAMPLES
    print(f"\n{per_sample:.1f} calls per logged sample")
    assert len(logger.rows) == SAMPLES and logger.rows[-1][2 + 1] != 0.0  # position1 moved: real reads
    assert per_sample <= MAX_LOGGER_CALLS, f"{per_sample:.1f} calls per sample, at most {MAX_LOGGER_CALLS}"


def test_a_setpoint_write_makes_few_calls(mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=AXES) as host:
        writers = [axes_api.SetpointWriter(host, ax, SCALES[ax]) for ax in SCALES]
        compiled = RecordWriter(host.card(0).command).compiled  # the store the writers' RecordWriter runs
        calls = 0
        for k in range(SAMPLES):
            calls += _calls(_write_all, writers, 0.001 * k)
        assert host.card(3).command.read().setpoint_position == SCALES[4].to_counts(0.001 * (SAMPLES - 1))
    per_write = calls / SAMPLES / AXES
    budget = MAX_WRITE_CALLS[compiled]
    print(f"\n{per_write:.1f} calls per setpoint write (record store compiled: {compiled})")
    assert per_write <= budget, f"{per_write:.1f} calls per write, at most {budget}"


def _outcome(call: Callable[[], object]) -> str:
    try:
        call()
    except (FieldValueError, ConsistencyError, ValueError, OverflowError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return "ok"


def test_the_setpoint_writer_writes_what_the_checked_write_writes(mem_name: str) -> None:
    """Two memories, the same operations: one axis's setpoints by the writer in one, by set_setpoint in the
    other, other fields written behind the writer's back, values out of range, NaN, a torn record."""
    other = f"{mem_name}b"
    try:
        with GlobalMemory.create(mem_name, axes=2) as a, GlobalMemory.create(other, axes=2) as b:
            writer = axes_api.SetpointWriter(a, 2, SCALES[2])
            view_a, view_b = a.card(1).command, b.card(1).command
            lo, hi = 2 * view_a.address, 2 * view_a.address + view_a.spec.size
            rng = random.Random(17)
            values = [0.0, -0.0, 1.0, -3.3, 1e-12, 0.3 + 1e-9, math.nan, math.inf, 1e9, -1e9, 4e5, -4e5]
            seen: set[str] = set()
            for step in range(400):
                op = rng.random()
                if op < 0.1:  # another writer's fields: the writer must keep them
                    for mem in (a, b):
                        axes_api.servo_on(mem, 2) if step % 2 else axes_api.set_mode(mem, 2, ControlMode.VELOCITY)
                        axes_api.servo_reset(mem, 2)
                    got = ("other", "other")
                elif op < 0.13:  # torn behind the protocol's back, then repaired or overwritten
                    for mem in (a, b):
                        mem.mapping[lo + 6] ^= 0x33
                    got = (_outcome(functools.partial(writer.write, 0.1, 0.1)),
                           _outcome(functools.partial(axes_api.set_setpoint, b, 2, 0.1, 0.1, scale=SCALES[2])))
                    for mem in (a, b):
                        mem.mapping[lo + 6] ^= 0x33
                else:
                    q = rng.choice(values) if rng.random() < 0.3 else rng.uniform(-4.0, 4.0)
                    v = rng.choice(values) if rng.random() < 0.3 else rng.uniform(-50.0, 50.0)
                    got = (_outcome(functools.partial(writer.write, q, v)),
                           _outcome(functools.partial(axes_api.set_setpoint, b, 2, q, v, scale=SCALES[2])))
                assert got[0] == got[1], (step, got)
                seen.add(got[0].split(":")[0])
                assert bytes(a.mapping[lo:hi]) == bytes(b.mapping[lo:hi]), step
                assert view_a.read() == view_b.read()
            assert {"ok", "other", "FieldValueError", "ConsistencyError", "ValueError"} <= seen, seen
    finally:
        remove(other)
