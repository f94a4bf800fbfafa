"""Per-node loop figures: period, samples, late and missed samples, loop time p99 and max.

    loop = LoopStats("drive1", period=0.001, clock=timebase.now, path=loop_path("scara", "drive1"))
    loop.begin()              # woke up: the frames of this instant are here
    ...                       # the sample's work
    loop.end(t_sync)          # done; t_sync is the instant (bus clock) this sample belongs to
    # or, with the wake-up time already at hand (time.perf_counter() seconds):
    loop.sample(t_sync, t_wake)

Definitions, the same for every timed node (SYNC producer, drives, cards, plant):

* *instant*: the bus-clock time the sample belongs to: k T for the SYNC producer and the plant,
  the SYNC's bus timestamp for a drive or a card;
* *loop time*: wall time (``time.perf_counter``) from the wake-up to the end of the sample's
  work, so it is the CPU-and-preemption cost even in lock-step time, where the bus clock stands
  still while a node computes;
* *late*: the sample ended more than ``late_after`` after its instant on the bus clock (default
  one period: it was not done when the next sample began; the SYNC producer uses T/10, its jitter
  budget). In lock-step time nothing is late;
* *missed*: instants that got no sample at all, from the gaps between consecutive instants
  (round(gap / T) - 1).

The window is the last ``window`` seconds of wall time, kept as ``slots`` fixed histograms of
one slot length each (log-linear bins: 1 us wide below 64 us, then 32 per octave, so a
percentile is within 1/32 of the true value): a sample costs a few integer operations and two
array increments, nothing grows; a slot expiring costs a C pass over its bins and a Python step
per nonzero bin, once per slot length (a sample that pays it must still fit its period). With a
``path`` the figures are published every ``publish_every`` seconds of wall time, as JSON that
``hil status`` reads, copied into a file made before the loop starts and mapped into the node
(:class:`_MappedFile`): the loop makes no system call to publish.
"""

from __future__ import annotations

import argparse
import json
import math
import mmap
import os
import time
from array import array
from collections.abc import Callable
from itertools import compress
from pathlib import Path
from typing import Any

LINEAR = 64  # us: one bin per microsecond below this
SUB = 32  # bins per octave above it
MAX_US = (1 << 31) - 1  # ~36 min: longer loop times land in the last bin
NBINS = LINEAR + (MAX_US.bit_length() - 6) * SUB


def bin_of(us: int) -> int:
    """The histogram bin of a loop time in whole microseconds."""
    if us < LINEAR:
        return us if us > 0 else 0
    if us > MAX_US:
        us = MAX_US
    e = us.bit_length() - 6  # us >> e is 32..63
    return LINEAR + (e - 1) * SUB + (us >> e) - SUB


def bin_upper(index: int) -> int:
    """The first microsecond value above bin ``index`` (its exclusive upper bound)."""
    if index < LINEAR:
        return index + 1
    e, m = divmod(index - LINEAR, SUB)
    return (m + SUB + 1) << (e + 1)


def record_rows(rows: list[tuple[float, float, float, bool]], loop: LoopStats | None,
                on_sample: Callable[[float, float], None] | None) -> int:
    """The samples a compiled loop ran, ``(instant, spent, done, late)`` each, into ``loop`` (or to
    ``on_sample(instant, spent)``); how many there were."""
    if loop is not None:
        loop.record_batch(rows)
    elif on_sample is not None:
        for instant, spent, _done, _late in rows:
            on_sample(instant, spent)
    return len(rows)


def write_atomically(path: Path, figures: dict[str, Any]) -> None:
    """``figures`` as JSON at ``path``, through a temporary file renamed over it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(figures))
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a full or vanished run directory must not stop the loop


FILE_BYTES = 16384  # a node's figures are under 2 KiB of JSON


class _MappedFile:
    """A figures file of fixed size written in place through a shared mapping: publishing is a
    copy into memory, with no system call, lock or thread in the loop.

    A rename can block for milliseconds on a loaded machine, and a writer thread is worse: at
    normal priority it is preempted by the real-time nodes while it holds the GIL, and the loop
    that wakes then waits for it (SYNC half a millisecond late once a second). The JSON is padded
    with spaces to the file's size; a reader that catches a copy half done retries (:func:`read`).
    """

    def __init__(self, path: Path) -> None:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, b" " * FILE_BYTES)
                self._map: mmap.mmap | None = mmap.mmap(fd, FILE_BYTES)
            finally:
                os.close(fd)
            tmp.replace(path)
        except OSError:
            tmp.unlink(missing_ok=True)  # no run directory: the loop runs on, unpublished
            self._map = None

    def write(self, figures: dict[str, Any]) -> None:
        if self._map is None:
            return
        text = json.dumps(figures).encode()
        if len(text) <= FILE_BYTES:
            self._map[:] = text.ljust(FILE_BYTES)

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._map = None


class LoopStats:
    """The loop figures of one timed node (see the module docstring)."""

    def __init__(
        self,
        node: str,
        period: float,
        clock: Callable[[], float],
        *,
        late_after: float | None = None,
        window: float = 10.0,
        slots: int = 10,
        path: str | Path | None = None,
        publish_every: float = 1.0,
        extra: dict[str, Any] | None = None,
        wall: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.node = node
        self.period = period
        self.clock = clock
        self.late_after = period if late_after is None else late_after
        self.window = window
        self.slots = max(1, slots)
        self.slot_length = window / self.slots
        self.path = None if path is None else Path(path)
        self.publish_every = publish_every
        # made now, before the loop: creating and renaming a file is what a loop must not do
        self._file = None if self.path is None else _MappedFile(self.path)
        self.extra = dict(extra or {})
        self.wall = wall  # the loop-time and window clock (seconds, monotonic)
        self.samples = 0
        self.late = 0
        self.missed = 0
        self.max_s = 0.0  # since start
        # per slot: a histogram and its counters; ``_total`` is the sum of every slot's histogram
        self._hist = array("q", bytes(8 * NBINS * self.slots))
        self._total = array("q", bytes(8 * NBINS))
        self._zero = array("q", bytes(8 * NBINS))
        self._slot_samples = array("q", bytes(8 * self.slots))
        self._slot_late = array("q", bytes(8 * self.slots))
        self._slot_missed = array("q", bytes(8 * self.slots))
        self._slot_max = array("d", bytes(8 * self.slots))
        self._slot = 0
        now = wall()
        self._slot_end = now + self.slot_length
        self._next_publish = now + publish_every
        self._wake = now
        self._last_instant: float | None = None

    # ------------------------------------------------------------------ the loop's side
    def begin(self) -> None:
        """The node woke up for a sample (call :meth:`end` when it is done)."""
        self._wake = self.wall()

    def end(self, instant: float) -> None:
        """The sample of ``instant`` (bus clock) is done; it began at the last :meth:`begin`."""
        self.sample(instant, self._wake)

    def sample(self, instant: float, wake: float) -> None:
        """Record one sample: ``instant`` on the bus clock, ``wake`` its start on ``wall``
        (``time.perf_counter()`` seconds unless the constructor was given another clock)."""
        done = self.wall()
        self.record(instant, done - wake, done)

    def record(self, instant: float, spent: float, done: float | None = None, late: bool | None = None) -> None:
        """Record one sample of ``instant`` (bus clock) whose work took ``spent`` seconds; ``done`` is
        the wall time now when the caller has just read it, ``late`` whether the sample was late when
        it ended, for a caller that records it afterwards (a compiled loop hands over its samples in
        batches: hil/uniq/card.py)."""
        if done is None:
            done = self.wall()
        if late is None:
            late = self.clock() - instant > self.late_after
        missed = 0
        last = self._last_instant
        if last is not None:
            gap = (instant - last) / self.period
            if gap >= 1.5:  # only then does it round to more than one period (round() not paid per sample)
                missed = round(gap) - 1
        self._last_instant = instant
        if done >= self._slot_end:
            self._advance(done)
        s = self._slot
        us = int(spent * 1e6)
        b = us if 0 < us < LINEAR else bin_of(us)  # bin_of's first case inline: nearly every sample's
        self._hist[s * NBINS + b] += 1
        self._total[b] += 1
        self._slot_samples[s] += 1
        self.samples += 1
        if late:
            self._slot_late[s] += 1
            self.late += 1
        if missed:
            self._slot_missed[s] += missed
            self.missed += missed
        if spent > self._slot_max[s]:
            self._slot_max[s] = spent
            if spent > self.max_s:
                self.max_s = spent
        if self._file is not None and done >= self._next_publish:
            self._next_publish = done + self.publish_every
            self._file.write(self.figures())

    def record_batch(self, rows: list[tuple[float, float, float, bool]]) -> None:
        """:meth:`record` of each ``(instant, spent, done, late)`` a compiled loop ran, in one call: the same
        figures, with the per-row lookups made once (a loop hands over up to 256 samples at a time)."""
        hist, total, slot_samples, slot_max = self._hist, self._total, self._slot_samples, self._slot_max
        period = self.period
        last = self._last_instant
        samples = late_count = missed_count = 0
        for instant, spent, done, late in rows:
            missed = 0
            if last is not None:
                gap = (instant - last) / period
                if gap >= 1.5:
                    missed = round(gap) - 1
            last = instant
            if done >= self._slot_end:
                self._advance(done)
            s = self._slot
            us = int(spent * 1e6)
            b = us if 0 < us < LINEAR else bin_of(us)
            hist[s * NBINS + b] += 1
            total[b] += 1
            slot_samples[s] += 1
            samples += 1
            if late:
                self._slot_late[s] += 1
                late_count += 1
            if missed:
                self._slot_missed[s] += missed
                missed_count += missed
            if spent > slot_max[s]:
                slot_max[s] = spent
                if spent > self.max_s:
                    self.max_s = spent
            if self._file is not None and done >= self._next_publish:
                self._next_publish = done + self.publish_every
                self._last_instant = last
                self.samples += samples
                self.late += late_count
                self.missed += missed_count
                samples = late_count = missed_count = 0
                self._file.write(self.figures())
        self._last_instant = last
        self.samples += samples
        self.late += late_count
        self.missed += missed_count

    def _advance(self, now: float) -> None:
        """Move to the slot that ``now`` falls in, emptying every slot that expired on the way."""
        steps = min(self.slots, 1 + int((now - self._slot_end) / self.slot_length))
        hist, total = self._hist, self._total
        for _ in range(steps):
            self._slot = (self._slot + 1) % self.slots
            s = self._slot
            base = s * NBINS
            expired = hist[base:base + NBINS]
            # only its few nonzero bins, found by a C loop: a Python pass over all NBINS cost ~100 us
            # once a second in every real-time node, inside a sample
            for i in compress(range(NBINS), expired):
                total[i] -= expired[i]
            hist[base:base + NBINS] = self._zero
            self._slot_samples[s] = self._slot_late[s] = self._slot_missed[s] = 0
            self._slot_max[s] = 0.0
        self._slot_end += self.slot_length * math.ceil((now - self._slot_end) / self.slot_length + 1e-12)
        if self._slot_end <= now:
            self._slot_end = now + self.slot_length

    # ------------------------------------------------------------------ the figures
    def percentile(self, q: float) -> float | None:
        """Loop time (s) at quantile ``q`` (0..1) over the window; None without samples.

        The upper edge of the bin holding it, never above the window's exact maximum."""
        n = sum(self._slot_samples)
        if n == 0:
            return None
        rank = max(1, math.ceil(q * n))
        seen = 0
        for i, count in enumerate(self._total):  # loop times crowd the low bins: it ends early
            seen += count
            if seen >= rank:
                return min(bin_upper(i) * 1e-6, self.window_max())
        return self.window_max()

    def window_max(self) -> float:
        return max(self._slot_max)

    def figures(self) -> dict[str, Any]:
        """Everything ``hil status`` shows, as plain JSON-able values (times in s)."""
        p50, p99 = self.percentile(0.50), self.percentile(0.99)
        return {
            "node": self.node,
            "pid": os.getpid(),
            "period": self.period,
            "late_after": self.late_after,
            "samples": self.samples,
            "late": self.late,
            "missed": self.missed,
            "loop_max": self.max_s,
            "window": {
                "seconds": self.window,
                "samples": sum(self._slot_samples),
                "late": sum(self._slot_late),
                "missed": sum(self._slot_missed),
                "loop_p50": p50,
                "loop_p99": p99,
                "loop_max": self.window_max() if p99 is not None else None,
            },
            "updated": time.time(),
            **self.extra,
        }

    def publish(self) -> None:
        """Write :meth:`figures` to ``path`` now, in this thread (no-op without a path)."""
        if self.path is not None:
            write_atomically(self.path, self.figures())

    def remove(self) -> None:
        """Remove the published file (a node that leaves takes its figures with it)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.path is not None:
            self.path.unlink(missing_ok=True)

    def summary(self) -> str:
        p99 = self.percentile(0.99)
        p99_text = "-" if p99 is None else f"{p99 * 1e6:.0f}"
        return (f"samples={self.samples} late={self.late} missed={self.missed} loop_p99_us={p99_text} "
                f"loop_max_us={self.max_s * 1e6:.0f}")


def add_argument(parser: argparse.ArgumentParser) -> None:
    """A node's ``--loop-stats PATH`` option (the one declaration of it; hil up passes it)."""
    parser.add_argument("--loop-stats", type=Path, metavar="PATH",
                        help="publish the loop figures (period, late/missed, loop time p99/max) here as JSON")


def read(path: str | Path, attempts: int = 5) -> dict[str, Any] | None:
    """A published figures file, or None when it is missing, not yet written or unreadable.

    The node copies its figures into the file in place, so a read can catch a copy half done:
    it is then read again, a millisecond later."""
    for attempt in range(attempts):
        try:
            text = Path(path).read_bytes()
        except OSError:
            return None
        if not text.strip():
            return None  # made, nothing published yet
        try:
            data = json.loads(text)
        except ValueError:
            if attempt + 1 < attempts:
                time.sleep(0.001)
            continue
        return data if isinstance(data, dict) else None
    return None
