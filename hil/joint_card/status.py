"""What a card tells the host each sample: the status block's fields, and the card's own counters.

:func:`write_status` fills the card's status block (the fields :mod:`hil.memory.layout` declares)
from the card's state; :class:`CardStats` counts what happened on the card's side (``hil card``
prints them when it ends).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from hil.joint_card.firmware_slot import SlotStatus
from hil.memory import CardState

NAME_FIELD = 8  # characters of status.algorithm_name
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
U16, U32 = 0xFFFF, 0xFFFFFFFF


class Record(Protocol):
    """A block of the memory written whole (:meth:`hil.memory.records` ``overwrite``)."""

    def overwrite(self, **fields: Any) -> None: ...


def status_name(model_name: str) -> str:
    """The model name as the 8-character status field shows it (truncated)."""
    return model_name[:NAME_FIELD]


@functools.lru_cache(maxsize=64)
def _status_name_field(model_name: str) -> bytes:
    # the record writer's fast path takes a str field as bytes; a str costs the checked path every sample
    return status_name(model_name).encode("ascii", errors="replace")


def clamp32(v: int) -> int:
    """A position in counts as the 32-bit fields hold it (saturating)."""
    return max(INT32_MIN, min(INT32_MAX, v))


def write_status(view: Record, slot: SlotStatus, card_state: CardState, fault: int, *, statusword: int | None,
                 position_counts: int, sample_counter: int, overrun_count: int, vel_counts: int, adc_code: int,
                 dac_code: int, cycles: int) -> None:
    """One overwrite of the status block ``view`` (its heartbeat: the sample counter's low word)."""
    view.overwrite(
        card_state=int(card_state),
        fault_bits=int(fault),
        drive_state=statusword or 0,
        download_error=int(slot.last_error),
        position=clamp32(position_counts),
        velocity=vel_counts,
        dac_code=dac_code,
        adc_code=adc_code,
        encoder_count=position_counts & U16,
        cycles_used=min(cycles, U16),
        sample_counter=sample_counter & U32,
        overrun_count=overrun_count & U32,
        heartbeat=sample_counter & U16,
        algorithm_version=slot.model_version,
        algorithm_crc=slot.crc32,
        algorithm_name=_status_name_field(slot.model_name),
    )


@dataclass
class CardStats:
    samples: int = 0
    sync_losses: int = 0  # SYNC timeouts (consumer) or SYNCs not echoed (producer)
    feedback_missing: int = 0  # samples computed without both TPDOs of this SYNC
    late_samples: int = 0  # paced: computed more than one period after its SYNC
    model_overruns: int = 0  # samples whose declared C50 cycles exceeded the budget
    rpdos: int = 0
    emcys: int = 0
    nmt_starts: int = 0
    log_dropped: int = 0
    switches: int = 0
    compute_s: float = 0.0
    compute_max_s: float = 0.0

    def summary(self) -> str:
        return " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in asdict(self).items())
