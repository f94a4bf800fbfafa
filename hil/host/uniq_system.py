"""Seed 002's part of a system file (``layout = "uniq"``, docs/host.md): the ``[vme]`` table (the VME cage's
support modules) and each axis's ``[axis.amplifier]`` and ``[axis.uniq]`` (its PWM amplifier and N80C196KC
card). :mod:`hil.host.system` reads the file and calls these; they use its reader, never import it at run
time (no cycle).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from hil.errors import ConfigError

if TYPE_CHECKING:
    from hil.host.system import _Reader


def number_text(value: float) -> str:
    """A number as a command-line value: integers without a fraction, others exactly (repr)."""
    return str(int(value)) if isinstance(value, int) or (isinstance(value, float) and value.is_integer()
                                                         and abs(value) < 1e15) else repr(value)


@dataclass(frozen=True)
class UniqCardConfig:
    """A seed 002 axis (``layout = "uniq"``): its amplifier's parameters and its N80C196KC card's settings."""

    amplifier: dict[str, float] = field(default_factory=dict)  # hil amp --param KEY=VALUE (motor and bus)
    routine: str = "seed"  # voltage control's regeneration routine: seed (§7.3 as delivered) or fixed
    kp: float | None = None  # V/A, the current loop's gain (None: hil.uniq.params.DEFAULT_KP)

    def amp_params(self) -> list[str]:
        return [f"{key}={number_text(value)}" for key, value in self.amplifier.items()]

    def card_params(self) -> list[str]:
        return self.amp_params() + ([] if self.kp is None else [f"kp={number_text(self.kp)}"])


@dataclass(frozen=True)
class VmeConfig:
    """A uniq system's ``[vme]``: the VME cage's support modules (``hil vme`` options: mode, gains per axis)."""

    mode: str = "current"  # the cards' drive mode: current (eq. 1) or voltage (eq. 2)
    kp: tuple[float, ...] = ()  # N*m/rad per axis (() : hil vme's default)
    kd: tuple[float, ...] = ()  # N*m s/rad per axis, current control

    def argv(self) -> list[str]:
        gains = [(f"--{k}", ",".join(number_text(v) for v in vals))
                 for k, vals in (("kp", self.kp), ("kd", self.kd)) if vals]
        return ["--mode", self.mode, *(x for pair in gains for x in pair)]


def parse_vme(top: _Reader, is_uniq: bool, n: int) -> VmeConfig | None:
    r = top.sub("vme", None)
    if r is None:
        return None
    if not is_uniq:
        raise r.error(r.path, r.table, 'only a system with layout = "uniq" has a VME cage')
    mode = r.get("mode", str, "current")
    gains: dict[str, tuple[float, ...]] = {}
    for key in ("kp", "kd"):
        vals = r.get(key, list, [])
        if vals and (len(vals) != n or not all(isinstance(v, int | float) and not isinstance(v, bool) and v >= 0
                                               for v in vals)):
            raise r.error(r.key(key), vals, f"must be {n} numbers >= 0, one per axis")
        gains[key] = tuple(float(v) for v in vals)
    if mode not in ("current", "voltage"):
        raise r.error(r.key("mode"), mode, "must be current or voltage")
    r.done()
    return VmeConfig(mode, gains["kp"], gains["kd"])


def parse_uniq(r: _Reader, is_uniq: bool, period: float) -> UniqCardConfig | None:
    """``[axis.amplifier]`` and ``[axis.uniq]``: only in a ``layout = "uniq"`` system, where every axis has them
    (defaults when absent); the C50 card's ``[axis.firmware]`` and the drive's ``[axis.drive]`` are refused there."""
    ampr = r.sub("amplifier", None)
    cardr = r.sub("uniq", None)
    if not is_uniq:
        for sub in (ampr, cardr):
            if sub is not None:
                raise sub.error(sub.path, sub.table, 'only a system with layout = "uniq" has UNIQ amplifiers and cards')
        return None
    for name in ("firmware", "drive"):
        if name in r.table:
            raise r.error(r.key(name), r.table[name], 'a layout = "uniq" axis has a UNIQ card and an amplifier, '
                          "no C50 firmware or servo drive: use [axis.uniq] and [axis.amplifier]")
    from hil.amplifier import CARD_SAMPLE_PERIOD
    from hil.uniq.params import parse_param_items

    if abs(period / CARD_SAMPLE_PERIOD - round(period / CARD_SAMPLE_PERIOD)) > 1e-9:
        raise r.error("system.sample_period", period, f"a uniq system's plant period must be a whole number of "
                      f"the cards' {CARD_SAMPLE_PERIOD * 1e6:g} us periods")
    amplifier: dict[str, float] = {}
    if ampr is not None:
        for key, value in ampr.table.items():
            ampr.used.add(key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ampr.error(ampr.key(key), value, "must be a number")
            amplifier[key] = value
        try:
            parse_param_items(amplifier.items())
        except ConfigError as exc:
            raise ampr.error(ampr.path, amplifier, str(exc)) from None
    routine, kp = "seed", None
    if cardr is not None:
        from firmware_models.uniq_voltage import RegenRoutine

        routine = cardr.choice("routine", RegenRoutine, RegenRoutine.SEED).value
        kp = cardr.number("kp", None, 0.0, 1e3, open_lo=True)
        cardr.done()
    return UniqCardConfig(amplifier, routine, kp)
