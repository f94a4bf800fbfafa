"""SignalLogger: every signal is what each record's own read gives (bit for bit), read as one record group;
a torn record is refused as its own read refuses it, and a memory no card has written yet logs its empty
records. Real memories, written through the memory API from both sides."""

from __future__ import annotations

import itertools
import os
import random
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.errors import ConfigError
from hil.host.logger import SignalLogger
from hil.joint_card.converters import LSB
from hil.joint_card.scaling import AxisScale
from hil.memory import ConsistencyError, GlobalMemory, remove

AXES = 4
SCALES = {ax: AxisScale.for_axis(ax) for ax in range(1, AXES + 1)}
KINDS = ("position", "velocity", "setpoint", "error", "dac", "adc", "cycles")
RAW = ("card0.status.cycles_used", "exchange1.position", "card2.command.setpoint_velocity", "header.sample_period",
       "card3.status.drive_state", "download.status.received")
_names = itertools.count()


@pytest.fixture
def mems() -> Iterator[tuple[GlobalMemory, list[GlobalMemory]]]:
    """A 4-axis memory as the host opens it, and each card's side of it."""
    name = f"tlog{os.getpid()}-{next(_names)}"
    try:
        with GlobalMemory.create(name, axes=AXES, sample_period=1e-3) as host:
            cards = [GlobalMemory.open(name, side="card", card=n) for n in range(AXES)]
            try:
                yield host, cards
            finally:
                for m in cards:
                    m.close()
    finally:
        remove(name)


def _expected(host: GlobalMemory, name: str) -> float:
    """A signal's value by the names table of hil/host/logger.py, from each record's own read."""
    if "." in name:
        return float(host.get(name))
    kind, axis = name.rstrip("0123456789"), int(name[len(name.rstrip("0123456789")):])
    st, cmd, per = host.card(axis - 1).status.read(), host.card(axis - 1).command.read(), SCALES[axis].counts_per_unit
    values: dict[str, Any] = {
        "position": lambda: st.position / per, "velocity": lambda: st.velocity / per,
        "setpoint": lambda: cmd.setpoint_position / per, "error": lambda: (cmd.setpoint_position - st.position) / per,
        "dac": lambda: st.dac_code * LSB, "adc": lambda: st.adc_code * LSB, "cycles": lambda: float(st.cycles_used),
    }
    return float(values[kind]())


def _bits(row: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(row)}d", *row)


def _write_some(host: GlobalMemory, cards: list[GlobalMemory], rng: random.Random) -> None:
    for n in range(AXES):
        host.card(n).command.write(setpoint_position=rng.randint(-2**31, 2**31 - 1),
                                   setpoint_velocity=rng.randint(-2**31, 2**31 - 1))
        cards[n].card(n).status.write(position=rng.randint(-2**31, 2**31 - 1), velocity=rng.randint(-9999, 9999),
                                      dac_code=rng.randint(-2048, 2047), adc_code=rng.randint(-2048, 2047),
                                      cycles_used=rng.randint(0, 65535), drive_state=rng.randint(0, 0xFFFF) & 0x6F)
        cards[n].card(n).exchange.write(position=rng.randint(-2**31, 2**31 - 1))


def test_every_signal_is_what_each_records_own_read_gives(mems: tuple[GlobalMemory, list[GlobalMemory]]) -> None:
    host, cards = mems
    signals = [f"{kind}{ax}" for ax in (3, 1, 4, 2) for kind in KINDS] + list(RAW)
    logger = SignalLogger(host, SCALES, signals)
    rng = random.Random(11)
    for k in range(60):
        if k % 3:  # some samples see records unchanged since the last: the group's kept tuple
            _write_some(host, cards, rng)
        logger.sample(k * 1e-3 + 5e-4, k)
        want = (k * 1e-3 + 5e-4, float(k), *(_expected(host, s) for s in signals))
        assert _bits(logger.rows[-1]) == _bits(want), k
    assert len(logger.rows) == 60
    columns = logger.columns()
    assert list(columns) == ["t", "k", *signals]


def test_the_default_signals_and_one_signal_alone(mems: tuple[GlobalMemory, list[GlobalMemory]]) -> None:
    host, cards = mems
    _write_some(host, cards, random.Random(3))
    for signals in (SignalLogger.default_signals([1, 2, 3, 4]), ["error2"], ["header.axes"], ["dac4", "dac4"]):
        logger = SignalLogger(host, SCALES, signals)
        logger.sample(0.5, 7)
        assert _bits(logger.rows[0]) == _bits((0.5, 7.0, *(_expected(host, s) for s in signals))), signals


def test_a_memory_no_card_has_written_logs_its_empty_records(mems: tuple[GlobalMemory, list[GlobalMemory]]) -> None:
    host, _ = mems
    signals = [f"{kind}{ax}" for ax in (1, 2, 3, 4) for kind in KINDS] + list(RAW)
    logger = SignalLogger(host, SCALES, signals)
    logger.sample(0.0, 0)
    assert all(host.card(n).status.written() for n in range(AXES))  # valid empty copies, not zero words
    values = dict(zip(signals, logger.rows[0][2:], strict=True))
    assert values.pop("header.sample_period") == 1000.0  # us
    assert set(values.values()) == {0.0}


def test_a_torn_record_is_refused_as_its_own_read_refuses_it(mems: tuple[GlobalMemory, list[GlobalMemory]]) -> None:
    host, cards = mems
    _write_some(host, cards, random.Random(5))
    logger = SignalLogger(host, SCALES, SignalLogger.default_signals([1, 2, 3, 4]))
    logger.sample(0.0, 0)
    for path, view in (("card1.status", host.card(1).status), ("card3.command", host.card(3).command)):
        at = 2 * view.address + 10  # one byte of its body changed behind the protocol's back
        host.mapping[at] ^= 0x5A
        with pytest.raises(ConsistencyError, match=path.replace(".", r"\.")):
            view.read()
        with pytest.raises(ConsistencyError, match=path.replace(".", r"\.")):
            logger.sample(1.0, 1)
        assert len(logger.rows) == 1  # no row from a refused copy
        host.mapping[at] ^= 0x5A
        logger.sample(2.0, 2)
        assert _bits(logger.rows[-1]) == _bits((2.0, 2.0, *(_expected(host, s) for s in logger.signals)))
        logger.rows.pop()


def test_two_torn_records_name_the_first_status(mems: tuple[GlobalMemory, list[GlobalMemory]]) -> None:
    host, _ = mems
    logger = SignalLogger(host, SCALES, ["setpoint2", "position4", "position2"])
    for view in (host.card(1).command, host.card(3).status):
        host.mapping[2 * view.address + 10] ^= 0x5A
    with pytest.raises(ConsistencyError, match=r"card3\.status"):  # statuses are read before commands
        logger.sample(0.0, 0)


@pytest.mark.parametrize(("signal", "why"), [
    ("speed1", "unknown signal"), ("position9", "no axis 9"), ("card0.status.nothing", "unknown signal"),
    ("card7.status.position", "unknown signal"), ("", "unknown signal"),
])
def test_a_bad_signal_is_a_config_error(mems: tuple[GlobalMemory, list[GlobalMemory]], signal: str, why: str) -> None:
    host, _ = mems
    with pytest.raises(ConfigError, match=why):
        SignalLogger(host, SCALES, ["position1", signal])
    with pytest.raises(ConfigError, match="at least one signal"):
        SignalLogger(host, SCALES, [])


def test_the_csv_holds_repr_floats(mems: tuple[GlobalMemory, list[GlobalMemory]], tmp_path: Path) -> None:
    host, cards = mems
    _write_some(host, cards, random.Random(9))
    logger = SignalLogger(host, SCALES, ["position1", "dac2", "card0.status.cycles_used"])
    logger.sample(0.0005, 0)
    logger.sample(0.0015, 1)
    mat, csv = logger.save(tmp_path / "run.mat")
    assert mat.exists()
    lines = csv.read_text().splitlines()
    assert lines[0] == "t,k,position1,dac2,card0.status.cycles_used"
    assert lines[1:] == [",".join(repr(v) for v in row) for row in logger.rows]
