"""The drive's feedback as the card reads it: TPDOs decoded with the drive's declared layouts.

:func:`feedback_table` finds, in the drive's default PDO sets (:data:`PDO_SETS`, the CAN FD set's
TPDO1 told apart by its length), every TPDO that carries something the card reads: the statusword,
the absolute position, the 16-bit encoder counter, the speed-monitor voltage. :class:`DriveFeedback`
keeps what they said: the drive's CiA 402 state, the position in counts (the counter unwrapped on
the base the absolute position gives), the monitor voltage, and whether this SYNC's per-sample TPDO
came.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from hil.canopen.pdo import PdoLayout, PdoSet
from hil.canopen.protocol import State, state_of
from hil.servo_drive import objects as od
from hil.servo_drive.objects import monitor_volts

log = logging.getLogger("hil.card")

PDO_SETS = (od.DRIVE_PDOS, od.DRIVE_FD_PDOS)  # the TPDO layouts the card reads (told apart by length)
COUNTER_MODULUS = od.COUNTER_MODULUS
COUNTER_HALF = COUNTER_MODULUS // 2
#: a counter change of this many counts or more in one TPDO is not motion (the drive moves at most a few
#: hundred counts per sample) but a lost base, e.g. a restarted drive: the card waits for the absolute position
COUNTER_PLAUSIBLE = COUNTER_MODULUS // 4
NOT_MAPPED = -1
INTEGER_FORMATS = frozenset("bBhHiIqQ")  # struct codes: DriveFeedback.take uses the values as they come
FAULT_STATES = frozenset({State.FAULT, State.FAULT_REACTION_ACTIVE})


@dataclass(frozen=True)
class FeedbackLayout:
    """Where the card finds its values in one TPDO layout (:data:`NOT_MAPPED`: not there)."""

    layout: PdoLayout
    statusword: int
    position: int  # 0x6064, absolute
    counter: int  # 0x2103, 16 bits
    monitor: int  # 0x2101, mV
    per_sample: bool  # synchronous: this SYNC's feedback
    unpack: Callable[[Any], tuple[Any, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # the layout's struct, straight (PdoLayout.unpack: unpack_from at 0, FD padding ignored)
        object.__setattr__(self, "unpack", self.layout.layout.unpack_from)

    @classmethod
    def of(cls, layout: PdoLayout) -> FeedbackLayout:
        keys = layout.keys

        def at(index: int) -> int:
            return keys.index((index, 0)) if (index, 0) in keys else NOT_MAPPED

        return cls(layout, at(od.STATUSWORD), at(od.POSITION_ACTUAL), at(od.ENCODER_COUNTER), at(od.SPEED_MONITOR),
                   layout.synchronous and at(od.SPEED_MONITOR) != NOT_MAPPED)

    @property
    def useful(self) -> bool:
        return max(self.statusword, self.position, self.counter, self.monitor) != NOT_MAPPED


def feedback_table(sets: Sequence[PdoSet], node: int) -> dict[tuple[int, int], FeedbackLayout]:
    """(COB-ID, frame length) -> the layout of every TPDO of ``sets`` that carries what the card reads."""
    table: dict[tuple[int, int], FeedbackLayout] = {}
    for pdos in sets:
        for tpdo in pdos.tpdos:
            fb = FeedbackLayout.of(tpdo)
            if not fb.useful:
                continue
            for at in (fb.statusword, fb.position, fb.counter, fb.monitor):
                if at != NOT_MAPPED and (tpdo.entries[at].dtype.fmt or "?") not in INTEGER_FORMATS:
                    raise ValueError(f"{tpdo.name}: the card reads entry {at} as an integer, it is not one")
            key = (tpdo.cob_id(node), tpdo.frame_size)
            if key in table and table[key].layout.keys != tpdo.keys:
                raise ValueError(f"two TPDO layouts of {tpdo.frame_size} bytes on 0x{key[0]:03X}")
            table[key] = fb
    return table


class DriveFeedback:
    """What the drive's TPDOs said last (see the module docstring)."""

    def __init__(self, axis: int) -> None:
        self.axis = axis
        self.statusword: int | None = None  # the last one the drive sent (its TPDO on change)
        self.drive_state: State | None = None
        # of the drive state, derived when a statusword comes (the per-sample path reads plain bools)
        self.enabled = False  # OPERATION ENABLED
        self.faulted = False  # FAULT or FAULT REACTION ACTIVE
        self.position_counts = 0  # unwrapped from the 16-bit counter, based on the absolute position
        self.has_base = False  # an absolute position came (the counter alone gives no base)
        self.counter: int | None = None  # the last 16-bit counter value
        self.monitor_volts = 0.0
        self.got_sample = False  # this SYNC's per-sample TPDO came

    @property
    def complete(self) -> bool:
        """This SYNC's per-sample TPDO came and the position has its base."""
        return self.got_sample and self.has_base

    def take(self, fb: FeedbackLayout, data: bytes | bytearray) -> bool:
        """Decode one TPDO of layout ``fb``; True when it is this SYNC's per-sample TPDO."""
        values = fb.unpack(data)  # integers: every object the card reads is an integer type
        if fb.statusword != NOT_MAPPED:
            sw = values[fb.statusword]
            if sw != self.statusword:
                self.statusword = sw
                self.drive_state = state = state_of(sw)
                self.enabled = state is State.OPERATION_ENABLED
                self.faulted = state in FAULT_STATES
        if fb.position != NOT_MAPPED:  # absolute: the counter's base
            position = values[fb.position]
            self.position_counts = position
            self.counter = position % COUNTER_MODULUS
            self.has_base = True
        if fb.counter != NOT_MAPPED:
            counter = values[fb.counter]
            if self.counter is not None:  # the up/down counter's change, in -32768..32767
                delta = (counter - self.counter + COUNTER_HALF) % COUNTER_MODULUS - COUNTER_HALF
                if -COUNTER_PLAUSIBLE < delta < COUNTER_PLAUSIBLE:
                    self.position_counts += delta
                elif self.has_base:
                    self.has_base = False
                    log.warning("card %d: encoder counter jumped by %d counts: waiting for the absolute position",
                                self.axis, delta)
            self.counter = counter
        if fb.monitor != NOT_MAPPED:
            self.monitor_volts = monitor_volts(values[fb.monitor])
        if fb.per_sample:
            self.got_sample = True
        return fb.per_sample
