"""The drive's parameters: the 0x2000.. objects as one record, and ``--param key=value`` parsing.

:class:`DriveParams` is the per-SYNC path's view of the parameters (plain floats and ints, rebuilt
from the store when one is written); :func:`parse_params` turns command-line pairs into store
values, checked against the object dictionary (:mod:`hil.servo_drive.objects`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from hil.canopen.errors import SdoAbort
from hil.canopen.od import Value
from hil.errors import ConfigError
from hil.servo_drive import objects as o

#: the object indexes whose write makes the node rebuild its :class:`DriveParams`
PARAM_INDICES = frozenset(p.index for p in o.PARAMS)


@dataclass
class DriveParams:
    """The 0x2000.. parameters as floats/ints, refreshed from the store when one is written."""

    rated_current: float = 0.0
    peak_current: float = 0.0
    torque_constant: float = 0.0
    speed_monitor_scale: float = 0.0
    encoder_lines: int = 0
    quadrature: int = 0
    overcurrent_threshold: float = 0.0
    overspeed_threshold: float = 0.0
    following_error_threshold: float = 0.0
    following_error_time: int = 0
    command_timeout: int = 0
    current_bandwidth: float = 0.0
    speed_kp: float = 0.0
    speed_ki: float = 0.0
    analog_current_scale: float = 0.0
    analog_speed_scale: float = 0.0
    max_speed: float = 0.0
    rotor_inertia: float = 0.0
    fault_reaction_time: int = 0
    main_power: int = 0
    position_kp: float = 0.0

    @classmethod
    def from_store(cls, values: dict[tuple[int, int], Value]) -> DriveParams:
        kwargs = {}
        for f in fields(cls):
            p = o.PARAM_BY_KEY[f.name]
            kwargs[f.name] = values[(p.index, p.subindex)]
        return cls(**kwargs)  # type: ignore[arg-type]

    @property
    def counts_per_rev(self) -> int:
        return self.encoder_lines * self.quadrature


@dataclass
class DriveCounters:
    """The drive's own diagnostic counters (0x2120 with the node's frame counters)."""

    commands_ignored: int = 0
    dac_clamped: int = 0
    commands_refused: int = 0


def parse_params(pairs: list[str] | None) -> dict[tuple[int, int], Value]:
    """``key=value`` (a :data:`~hil.servo_drive.objects.PARAMS` key, ``cycle_period``,
    ``heartbeat`` or ``0xINDEX[:SUB]``) to store values, checked against the declaration."""
    out: dict[tuple[int, int], Value] = {}
    for pair in pairs or []:
        key, eq, text = pair.partition("=")
        key = key.strip()
        if not eq:
            raise ConfigError(f"--param {pair!r}: expected key=value")
        if key in o.PARAM_BY_KEY:
            p = o.PARAM_BY_KEY[key]
            where = (p.index, p.subindex)
        elif key in o.COMM_PARAMS:
            where = o.COMM_PARAMS[key]
        else:
            try:
                index, _, sub = key.partition(":")
                where = (int(index, 0), int(sub, 0) if sub else 0)
            except ValueError:
                known = ", ".join([*o.PARAM_BY_KEY, *o.COMM_PARAMS])
                raise ConfigError(f"--param {key!r}: unknown; known: {known} or 0xINDEX[:SUB]") from None
        try:
            entry = o.DRIVE_OD.entry(*where)
            if not entry.access.writable:
                raise ConfigError(f"--param {key!r}: {entry.name} is {entry.access.value}")
            value: Value = float(text) if entry.dtype.is_float else int(text, 0)
            entry.check(value)
        except (SdoAbort, ValueError) as exc:
            raise ConfigError(f"--param {pair!r}: {exc}") from None
        out[where] = value
    return out
