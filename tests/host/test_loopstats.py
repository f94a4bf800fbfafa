"""LoopStats: percentiles within the histogram's resolution, late and missed samples, the sliding
window, and the atomically published JSON that hil status reads."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from hil import loopstats
from hil.loopstats import NBINS, LoopStats, bin_of, bin_upper

T = 0.001


class Clock:
    """A settable clock (seconds) for the bus time and for the wall time of the window."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_bins_are_contiguous_and_bound_their_values() -> None:
    previous = -1
    for us in [*range(0, 5000), *range(5000, 10**7, 997), (1 << 31) - 1]:
        b = bin_of(us)
        assert previous <= b <= previous + 1 or us >= 5000, us
        assert 0 <= b < NBINS
        assert us < bin_upper(b) <= max(us + 1, math.ceil(us * (1 + 1 / 32)) + 1), us
        if b > 0:
            assert bin_upper(b - 1) <= us, us  # the bin below ends at or before this value
        previous = b


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_percentiles_match_the_sorted_samples_within_one_bin(seed: int) -> None:
    rng = random.Random(seed)
    wall, bus = Clock(), Clock()
    stats = LoopStats("x", T, bus, wall=wall)
    spent = [rng.lognormvariate(math.log(80e-6), 0.8) for _ in range(5000)]
    spent += [rng.uniform(2e-3, 9e-3) for _ in range(30)]  # a tail, so p99 is not in the bulk
    rng.shuffle(spent)
    for k, s in enumerate(spent):
        bus.t = k * T
        stats.record(k * T, s)
    ordered = sorted(spent)
    for q in (0.5, 0.9, 0.99, 0.999):
        exact = ordered[math.ceil(q * len(ordered)) - 1]
        got = stats.percentile(q)
        assert got is not None
        assert exact <= got + 1e-9, (q, exact, got)  # the bin's upper edge: never below the value
        assert got <= exact * (1 + 1 / 32) + 1e-6, (q, exact, got)  # within one bin (3 %, or 1 us)
    assert stats.window_max() == max(spent) == stats.max_s
    assert stats.samples == len(spent) and stats.late == 0 and stats.missed == 0


def test_late_and_missed_samples() -> None:
    bus = Clock(0.0)
    stats = LoopStats("drive1", T, bus, wall=Clock())
    for k in (1, 2, 3, 6, 7, 10):  # 4, 5 and 8, 9 got no sample
        bus.t = k * T + 0.2 * T
        stats.record(k * T, 1e-5)
    assert stats.missed == 4 and stats.late == 0
    bus.t = 11 * T + 1.5 * T  # done more than one period after its instant
    stats.record(11 * T, 1e-5)
    assert stats.late == 1 and stats.missed == 4
    producer = LoopStats("sync", T, bus, late_after=0.1 * T, wall=Clock())
    bus.t = T + 0.05 * T
    producer.record(T, 1e-6)
    bus.t = 2 * T + 0.15 * T  # the SYNC producer's budget is T/10
    producer.record(2 * T, 1e-6)
    assert producer.late == 1


def test_the_window_forgets_old_samples() -> None:
    wall, bus = Clock(), Clock()
    stats = LoopStats("plant", T, bus, window=10.0, slots=10, wall=wall)
    for k in range(100):
        stats.record(k * T, 5e-3)  # slow samples in the first second
    wall.t += 5.0
    for k in range(100, 200):
        stats.record(k * T, 50e-6)
    p99 = stats.percentile(0.99)
    assert p99 is not None and p99 > 4e-3  # still in the window
    wall.t += 6.0  # the first second has left the 10 s window
    stats.record(200 * T, 50e-6)
    p99 = stats.percentile(0.99)
    assert p99 is not None and p99 < 60e-6
    assert stats.window_max() < 60e-6 and stats.max_s == 5e-3  # the all-time maximum stays
    figures = stats.figures()
    assert figures["window"]["samples"] == 101 and figures["samples"] == 201
    wall.t += 100.0  # a long pause empties every slot, once
    stats.record(300 * T, 20e-6)
    assert stats.figures()["window"]["samples"] == 1
    assert stats.missed == 99


def test_published_in_place_once_per_interval(tmp_path: Path) -> None:
    wall, bus = Clock(), Clock()
    path = tmp_path / "sys.drive1.loop.json"
    stats = LoopStats("drive1", T, bus, path=path, publish_every=1.0, wall=wall, extra={"realtime": {"x": 1}})
    for k in range(10):
        wall.t += 0.05
        stats.record(k * T, 30e-6)
    assert path.exists() and loopstats.read(path) is None  # made before the loop, not yet published
    wall.t += 1.0
    stats.record(10 * T, 30e-6)
    data = loopstats.read(path)  # copied into the mapped file by the loop itself, no system call
    assert data is not None and data["samples"] == 11 and data["period"] == T and data["realtime"] == {"x": 1}
    assert data["window"]["loop_p99"] == pytest.approx(30e-6)  # the bin edge, capped at the exact maximum
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # the temporary file was renamed
    stats.remove()
    assert not path.exists() and loopstats.read(path) is None


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_batch_gives_the_figures_its_rows_give_one_by_one(seed: int, tmp_path: Path) -> None:
    """record_batch (a compiled loop's samples) against record of each row: gaps, late rows, loop times in
    every bin range, rows that cross window slots and publishing instants."""
    rng = random.Random(seed)
    rows, k, wall = [], 0, 100.0
    for _ in range(3000):
        k += rng.choice([1, 1, 1, 1, 2, 5])
        wall += rng.choice([1e-4, 1e-3, 0.02, 0.3])
        rows.append((k * T, rng.choice([0.0, 3e-6, 4e-5, 7e-4, 0.02, 1.7]) * rng.random(), wall, rng.random() < 0.1))
    figures = []
    for batch in (True, False):
        stats = LoopStats("card1", T, Clock(0.0), wall=Clock(), path=tmp_path / f"{batch}.json")
        for start in range(0, len(rows), 256):
            chunk = rows[start:start + 256]
            if batch:
                stats.record_batch(chunk)
            else:
                for instant, spent, done, late in chunk:
                    stats.record(instant, spent, done, late)
        got = stats.figures()
        published = loopstats.read(tmp_path / f"{batch}.json")
        assert published is not None
        for f in (got, published):
            f.pop("updated"), f.pop("pid")
        figures.append((got, published))
    assert figures[0] == figures[1]
    assert figures[0][0]["missed"] > 0 and figures[0][0]["late"] > 0
