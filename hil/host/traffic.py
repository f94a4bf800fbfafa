"""The wire load of a system, computed from its description with the bus's bit-timing model.

    from hil.host.traffic import wire_load
    load = wire_load(load_system("scara"))
    load.load          # fraction of the wire's time the frames need (typical payloads)
    load.worst_load    # every event-driven PDO at its inhibit-time rate, every frame maximally stuffed
    print(load.table())

The frames of a system, per second (each rate follows from a declaration, none is restated):

* SYNC: one per sample period (``system.sample_period``); a seed 002 system (``layout = "uniq"``) has
  nothing else on its wire (its cards and amplifiers exchange on the ``NAME/amp`` segment);
* per axis, the joint card's RPDOs to its drive: the one that maps the D/A code (0x2100) every
  sample; the one that maps the controlword (0x6040) when it changes, counted at the card's
  refresh rate (:data:`hil.joint_card.card.CONTROLWORD_REFRESH`; a handshake adds a few frames);
  RPDOs no card sends (the cyclic synchronous targets) carry no traffic;
* per axis, the drive's TPDOs of the PDO set its ``pdo_set`` parameter selects
  (:data:`hil.servo_drive.objects.DRIVE_PDO_SETS`): synchronous ones every n-th SYNC, event-driven
  ones at their event-timer rate (typical) and, for type 255, at most once per inhibit time (worst);
* heartbeats: each drive's 0x1017 (100 ms unless its ``heartbeat`` parameter says otherwise) and
  each card's with a node id (``system.heartbeat``).

Each frame's length is :func:`hil.bus.timing.frame_length` (exact stuffing, interframe space
included) averaged over seeded pseudo-random payloads (typical), and the stuffing bound of its
length (worst, classical frames). CAN FD frames (bit rate switch) spend their data phase at
``data_bitrate``. The wire is ``bus.bitrate`` when the system models one, else 1 Mbit/s.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import can

from hil.bus.timing import TAIL_BITS, frame_length
from hil.canopen.node import FunctionCode
from hil.canopen.pdo import EVENT_PROFILE, INHIBIT_UNIT, PdoLayout
from hil.errors import ConfigError
from hil.host.system import System
from hil.servo_drive import objects as o

NOMINAL_BITRATE = 1e6  # bit/s: the wire when the system does not model one
FD_DATA_BITRATE = 5e6  # bit/s: CAN FD data phase (bit rate switch) unless given
WARN_LOAD = 0.8  # hil up warns above this fraction of the wire
DRIVE_HEARTBEAT = 0.1  # s: the drive's 0x1017 default
_SAMPLES = 64  # payloads per frame for the typical length


@dataclass(frozen=True)
class FrameRate:
    """One kind of frame on the wire and how often it goes."""

    name: str
    cob_id: int
    size: int
    fd: bool
    rate: float  # frames/s, typical
    max_rate: float  # frames/s, worst case
    seconds: float  # wire time of one frame, typical payload
    worst_seconds: float  # wire time of one frame, maximally stuffed

    @property
    def load(self) -> float:
        return self.rate * self.seconds

    @property
    def worst_load(self) -> float:
        return self.max_rate * self.worst_seconds


@dataclass(frozen=True)
class WireLoad:
    """The frames of a system and the fraction of the wire's time they need."""

    system: str
    bitrate: float
    data_bitrate: float
    frames: tuple[FrameRate, ...]

    @property
    def load(self) -> float:
        return sum(f.load for f in self.frames)

    @property
    def worst_load(self) -> float:
        return sum(f.worst_load for f in self.frames)

    @property
    def frames_per_s(self) -> float:
        return sum(f.rate for f in self.frames)

    def summary(self) -> str:
        return (f"{100 * self.load:.1f} % of {self.bitrate / 1e6:g} Mbit/s ({self.frames_per_s:.0f} frames/s; "
                f"worst case {100 * self.worst_load:.1f} %)")

    def table(self) -> str:
        lines = [f"system {self.system}: {self.summary()}",
                 f"{'frame':<22} {'id':>5} {'bytes':>5} {'/s':>8} {'us':>7} {'%':>6} {'worst %':>8}"]
        for f in self.frames:
            lines.append(f"{f.name:<22} 0x{f.cob_id:03X} {f.size:>5} {f.rate:>8.1f} {1e6 * f.seconds:>7.1f} "
                         f"{100 * f.load:>6.2f} {100 * f.worst_load:>8.2f}")
        return "\n".join(lines)


def _seconds(cob_id: int, size: int, fd: bool, bitrate: float, data_bitrate: float, seed: int) -> tuple[float, float]:
    """(typical, worst) wire time of a frame of ``size`` bytes."""
    rng = random.Random(seed)
    length = size if not fd else next(n for n in (8, 12, 16, 20, 24, 32, 48, 64) if n >= size)
    total = 0.0
    worst = 0.0
    for _ in range(_SAMPLES if size else 1):
        data = bytes(rng.getrandbits(8) for _ in range(size)).ljust(length, b"\x00")
        msg = can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, is_fd=fd, bitrate_switch=fd)
        fl = frame_length(msg)
        t = fl.duration(bitrate, data_bitrate)
        total += t
        worst = max(worst, t)
    typical = total / (_SAMPLES if size else 1)
    if not fd:  # the stuffing bound: one stuff bit per 4 bits of the stuffed region after the first
        region = fl.unstuffed - TAIL_BITS
        worst = (fl.unstuffed + (region - 1) // 4) / bitrate
    return typical, worst


def _tpdo_rates(pdo: PdoLayout, period: float) -> tuple[float, float]:
    if pdo.synchronous:
        rate = 1.0 / (max(1, pdo.trans_type) * period)
        return rate, rate
    timer = 1000.0 / pdo.event_timer if pdo.event_timer else 0.0
    if pdo.trans_type == EVENT_PROFILE:  # on change: at most once per inhibit time (or per sample)
        spacing = max(pdo.inhibit_time * INHIBIT_UNIT, period)
        return timer, max(timer, 1.0 / spacing)
    return timer, timer


def wire_load(system: System, data_bitrate: float = FD_DATA_BITRATE) -> WireLoad:
    """The per-second frames of ``system`` and their load on its wire (see the module docstring)."""
    from hil.joint_card.card import CONTROLWORD_REFRESH

    bitrate = system.bus.bitrate or NOMINAL_BITRATE
    period = system.sample_period
    frames: list[FrameRate] = []

    def add(name: str, cob: int, size: int, fd: bool, rate: float, max_rate: float) -> None:
        if max_rate <= 0:
            return
        typical, worst = _seconds(cob, size, fd, bitrate, data_bitrate, seed=cob)
        frames.append(FrameRate(name, cob, size, fd, rate, max_rate, typical, worst))

    add("SYNC", FunctionCode.SYNC, 0, False, 1.0 / period, 1.0 / period)
    if system.is_uniq:  # seed 002: cards and amplifiers talk on the NAME/amp segment, the wire carries SYNC alone
        return WireLoad(system.name, bitrate, data_bitrate, tuple(frames))
    for axis in system.axes:
        node = axis.drive_node
        choice = int(axis.drive.get("pdo_set", o.PdoSetChoice.CLASSICAL))
        pdos = o.DRIVE_PDO_SETS.for_value(choice)
        command = pdos.rpdo(o.ANALOG_COMMAND)
        control = pdos.rpdo(o.CONTROLWORD)
        for rpdo in pdos.rpdos:
            if rpdo is command:
                rate = 1.0 / period
                max_rate = rate
            elif rpdo is control:  # a handshake adds a frame per state change, a few per servo on/off
                rate = max_rate = 1.0 / max(CONTROLWORD_REFRESH, period)
            else:
                continue  # no card sends it
            add(f"card {axis.axis} {rpdo.name}", rpdo.cob_id(node), rpdo.size, rpdo.fd, rate, max_rate)
        for tpdo in pdos.tpdos:
            rate, max_rate = _tpdo_rates(tpdo, period)
            add(f"drive {node} {tpdo.name}", tpdo.cob_id(node), tpdo.size, tpdo.fd, rate, max_rate)
        heartbeat = float(axis.drive.get("heartbeat", DRIVE_HEARTBEAT * 1000)) / 1000.0
        if heartbeat > 0:
            add(f"drive {node} heartbeat", FunctionCode.HEARTBEAT + node, 1, False, 1 / heartbeat, 1 / heartbeat)
        if axis.card_node is not None and system.heartbeat > 0:
            hb = 1.0 / max(system.heartbeat, period)
            add(f"card {axis.axis} heartbeat", FunctionCode.HEARTBEAT + axis.card_node, 1, False, hb, hb)
    return WireLoad(system.name, bitrate, data_bitrate, tuple(frames))


def warning(system: System) -> str | None:
    """One line when the system's traffic needs more than :data:`WARN_LOAD` of its wire, else None."""
    load = wire_load(system)
    if load.load <= WARN_LOAD:
        return None
    return (f"warning: system {system.name}'s CAN traffic needs {100 * load.load:.0f} % of its "
            f"{load.bitrate / 1e6:g} Mbit/s wire (more than {100 * WARN_LOAD:.0f} %): a real bus would lose frames")


def load_of_source(source: str, name: str | None = None) -> WireLoad | None:
    """The wire load of the system a supervisor's state file names by its ``source`` (a path, or
    ``"PROFILE (PATH)"`` for a shipped profile); None when the file cannot be read any more."""
    from hil.host.system import load_system

    path = source
    if source.endswith(")") and " (" in source:
        path = source.split(" (", 1)[1][:-1]
    try:
        return wire_load(load_system(path, name))
    except (ConfigError, OSError):
        return None
