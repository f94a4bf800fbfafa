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
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import ConfigError
from hil.joint_card.converters import LSB

SIGNAL_RE = re.compile(r"^(position|velocity|setpoint|error|dac|adc|cycles)(\d+)$")
DEFAULT_SIGNALS = ("setpoint", "position", "error", "velocity", "dac")


class SignalLogger:
    """Samples named signals from a :class:`hil.memory.GlobalMemory` into rows."""

    def __init__(self, mem: Any, scales: Mapping[int, Any], signals: Sequence[str],
                 sample_period: float = 0.001) -> None:
        if not signals:
            raise ConfigError("the logger needs at least one signal")
        self.mem = mem
        self.scales = scales
        self.signals = list(signals)
        self.sample_period = sample_period
        self.rows: list[tuple[float, ...]] = []
        self._readers: list[Callable[[dict[int, Any], dict[int, Any]], float]] = []
        self._status_axes: set[int] = set()
        self._command_axes: set[int] = set()
        for name in self.signals:
            self._readers.append(self._reader(name))

    @staticmethod
    def default_signals(axes: Sequence[int]) -> list[str]:
        return [f"{s}{ax}" for ax in axes for s in DEFAULT_SIGNALS]

    def _reader(self, name: str) -> Callable[[dict[int, Any], dict[int, Any]], float]:
        m = SIGNAL_RE.match(name)
        if m is None:
            try:
                view, info = self.mem.field(name)
            except Exception as exc:
                raise ConfigError(f"unknown signal {name!r}: use positionN, velocityN, setpointN, errorN, dacN, adcN, "
                                  f"cyclesN or a global-memory field path such as card0.status.cycles_used ({exc})"
                                  ) from None
            field = info.name
            return lambda st, cmd: float(view.get(field))
        kind, axis = m.group(1), int(m.group(2))
        if axis not in self.scales:
            raise ConfigError(f"signal {name!r}: no axis {axis} (axes: {', '.join(map(str, sorted(self.scales)))})")
        scale = self.scales[axis]
        if kind in ("setpoint", "error"):
            self._command_axes.add(axis)
        if kind != "setpoint":
            self._status_axes.add(axis)
        per = scale.counts_per_unit
        if kind == "position":
            return lambda st, cmd: st[axis].position / per
        if kind == "velocity":
            return lambda st, cmd: st[axis].velocity / per
        if kind == "setpoint":
            return lambda st, cmd: cmd[axis].setpoint_position / per
        if kind == "error":
            return lambda st, cmd: (cmd[axis].setpoint_position - st[axis].position) / per
        if kind == "dac":
            return lambda st, cmd: st[axis].dac_code * LSB
        if kind == "adc":
            return lambda st, cmd: st[axis].adc_code * LSB
        return lambda st, cmd: float(st[axis].cycles_used)

    def sample(self, t: float, k: int) -> None:
        """Read every signal once (one consistent snapshot per block) and add a row."""
        st = {ax: self.mem.card(ax - 1).status.read() for ax in self._status_axes}
        cmd = {ax: self.mem.card(ax - 1).command.read() for ax in self._command_axes}
        self.rows.append((t, float(k), *(r(st, cmd) for r in self._readers)))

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

