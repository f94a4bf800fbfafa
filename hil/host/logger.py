"""The host's data logger (seed 002 §4.2): chosen signals from the global memory, every sample.

    from hil.host.logger import SignalLogger
    logger = SignalLogger(mem, scales, ["position1", "error1", "dac1", "card2.status.cycles_used"])
    logger.sample(t, k)                      # once per sample, at the host's instant
    logger.save("run.mat")                   # MATLAB file (scipy.io.savemat) and run.csv beside it

Signal names (axis N, 1-based; joint units rad or m on the output side of the gear):

| name | value |
| --- | --- |
| ``positionN`` | actual position from the card's status (encoder counts -> joint units) |
| ``velocityN`` | actual velocity from the card's status (joint units/s) |
| ``setpointN`` | the host's position setpoint in the card's command block (joint units) |
| ``errorN`` | setpointN - positionN |
| ``dacN``, ``adcN`` | the card's last D/A and A/D codes in volts |
| ``cyclesN`` | DSP cycles the card's last sample used |
| any ``cardI.BLOCK.FIELD`` / ``exchangeI.FIELD`` | the raw value of a global-memory field (``hil mem`` paths) |

Every sample adds one row: ``t`` (bus clock, s), ``k`` (host sample index) and the signals. Rows
are kept in memory (a 10 s run of 8 signals is ~1 MB) and written at the end: the MATLAB file
holds one column vector per signal plus ``signals`` (the names in order) and ``sample_period``; the
CSV has a header line and ``repr`` floats, so two identical runs give byte-identical CSV files.
"""

from __future__ import annotations

import csv
import enum
import functools
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import ConfigError
from hil.joint_card.converters import LSB
from hil.memory.records import RecordGroup, RecordView

SIGNAL_RE = re.compile(r"^(position|velocity|setpoint|error|dac|adc|cycles)(\d+)$")
DEFAULT_SIGNALS = ("setpoint", "position", "error", "velocity", "dac")


class _Kind(enum.IntEnum):
    """How a signal's value comes from the raw values (one arithmetic form each, as the names table says)."""

    SCALED = 0  # counts / counts_per_unit: position, velocity, setpoint
    ERROR = 1  # (setpoint - position) / counts_per_unit
    VOLTS = 2  # converter code * LSB: dac, adc
    RAW = 3  # float(raw): cycles, a checksummed record's field
    PLAIN = 4  # float(get()): a field of a block of independent words (the header), read on its own


SCALED, ERROR, VOLTS, RAW, PLAIN = _Kind.SCALED, _Kind.ERROR, _Kind.VOLTS, _Kind.RAW, _Kind.PLAIN
#: one signal: its kind, the places of its raw value(s) in the group's flat tuple, its factor (PLAIN: the getter)
Step = tuple[_Kind, int, int, Any]


class SignalLogger:
    """Samples named signals from a :class:`hil.memory.GlobalMemory` into rows.

    Every record a signal needs (each axis's status and command, the records of raw field paths) is read
    once per sample as one :class:`hil.memory.records.RecordGroup`: one copy, one CRC-32, one flat tuple,
    and each signal is an index into it, found by name when the logger is built. A record that does not
    check (torn mid-write, or written behind the protocol) is refused as its own ``read()`` refuses it:
    :class:`hil.memory.ConsistencyError` after the read timeout, and no row.
    """

    def __init__(self, mem: Any, scales: Mapping[int, Any], signals: Sequence[str],
                 sample_period: float = 0.001) -> None:
        if not signals:
            raise ConfigError("the logger needs at least one signal")
        self.mem = mem
        self.scales = scales
        self.signals = list(signals)
        self.sample_period = sample_period
        self.rows: list[tuple[float, ...]] = []
        order: dict[RecordView, tuple[int, int]] = {}  # an axis's status (0, axis) or command (1, axis)
        parsed = [self._parse(name, order) for name in self.signals]
        # the group's records: the statuses, then the commands, by axis, then the raw fields' records as named
        # (of two torn records, the error names the first, as the per-record reads of each sample did)
        named = list(dict.fromkeys(v for _, reads, _ in parsed for v, _ in reads))
        views = sorted(named, key=lambda v: order.get(v, (2, named.index(v))))
        group = RecordGroup(views) if views else None
        self._read: Callable[[], tuple[Any, ...]] = group.read if group is not None else tuple
        offsets = dict(zip(views, group.offsets if group is not None else (), strict=True))
        self._steps: list[Step] = []
        for kind, reads, factor in parsed:
            places = [offsets[v] + v.spec.index[f] for v, f in reads] + [0, 0]
            self._steps.append((kind, places[0], places[1], factor))

    @staticmethod
    def default_signals(axes: Sequence[int]) -> list[str]:
        return [f"{s}{ax}" for ax in axes for s in DEFAULT_SIGNALS]

    def _parse(self, name: str, order: dict[RecordView, tuple[int, int]]
               ) -> tuple[_Kind, list[tuple[RecordView, str]], Any]:
        """A signal's kind, the (record, field) pairs it reads and its factor (PLAIN: the field's getter)."""
        m = SIGNAL_RE.match(name)
        if m is None:
            try:
                view, info = self.mem.field(name)
            except Exception as exc:
                raise ConfigError(f"unknown signal {name!r}: use positionN, velocityN, setpointN, errorN, dacN, adcN, "
                                  f"cyclesN or a global-memory field path such as card0.status.cycles_used ({exc})"
                                  ) from None
            if isinstance(view, RecordView):
                return RAW, [(view, info.name)], None
            return PLAIN, [], functools.partial(view.get, info.name)
        kind, axis = m.group(1), int(m.group(2))
        if axis not in self.scales:
            raise ConfigError(f"signal {name!r}: no axis {axis} (axes: {', '.join(map(str, sorted(self.scales)))})")
        card = self.mem.card(axis - 1)
        status, command = card.status, card.command
        order[status], order[command] = (0, axis), (1, axis)
        per = self.scales[axis].counts_per_unit
        if kind in ("position", "velocity"):
            return SCALED, [(status, kind)], per
        if kind == "setpoint":
            return SCALED, [(command, "setpoint_position")], per
        if kind == "error":
            return ERROR, [(command, "setpoint_position"), (status, "position")], per
        if kind in ("dac", "adc"):
            return VOLTS, [(status, f"{kind}_code")], LSB
        return RAW, [(status, "cycles_used")], None

    def sample(self, t: float, k: int) -> None:
        """Read every record once (one consistent copy each) and add a row."""
        v = self._read()
        # one comprehension over the steps, the kinds tested inline: no Python call per signal
        self.rows.append((t, float(k), *[
            v[i] / c if kind is SCALED else (v[i] - v[j]) / c if kind is ERROR else v[i] * c if kind is VOLTS
            else float(v[i]) if kind is RAW else float(c())
            for kind, i, j, c in self._steps]))

    def columns(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(len(self.rows), 2 + len(self.signals))
        out = {"t": data[:, 0], "k": data[:, 1]}
        for i, name in enumerate(self.signals):
            out[name] = data[:, 2 + i]
        return out

    def save(self, path: str | Path, csv_path: str | Path | None = None) -> tuple[Path, Path]:
        """Write ``path`` (.mat) and the CSV beside it (same name, .csv); returns both paths."""
        from scipy.io import savemat

        mat = Path(path)
        if mat.suffix != ".mat":
            mat = mat.with_suffix(".mat")
        out_csv = Path(csv_path) if csv_path is not None else mat.with_suffix(".csv")
        mat.parent.mkdir(parents=True, exist_ok=True)
        cols = self.columns()
        savemat(mat, {**{k: v.reshape(-1, 1) for k, v in cols.items()},
                      "signals": np.array(list(cols), dtype=object), "sample_period": self.sample_period},
                do_compression=False, oned_as="column")
        with open(out_csv, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(list(cols))
            for row in self.rows:
                writer.writerow([repr(v) for v in row])
        return mat, out_csv

