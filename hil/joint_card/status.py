"""What a card tells the host each sample: its status block, its exchange entry, its log; its own counters.

:class:`CardRecords` writes the card's three per-sample records of the global memory (the fields
:mod:`hil.memory.layout` declares) through :class:`~hil.memory.records.RecordWriter`: each record's
values stay in a list between samples, a sample sets the fields it computes, by name (the indices
below are looked up once in the declaration), and stores the record whole. The fields of the running
model (name, version, CRC, download error) are set only when the slot changes. :class:`CardStats`
counts what happened on the card's side (``hil card`` prints them when it ends).
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

from hil.joint_card.firmware_slot import FirmwareSlot
from hil.memory import CardFault, CardState
from hil.memory import layout as L
from hil.memory.addrmap import spec
from hil.memory.records import RecordWriter, body_index
from hil.memory.windows import CardWindow

NAME_FIELD = 8  # characters of status.algorithm_name
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
U16, U32 = 0xFFFF, 0xFFFFFFFF

# the states and fault bits as plain ints, for the per-sample path (the enums' values, as the memory stores them)
S_OFF, S_BOOT, S_IDLE, S_DOWNLOADING, S_READY, S_RUNNING, S_FAULT = (int(s) for s in (
    CardState.OFF, CardState.BOOT, CardState.IDLE, CardState.DOWNLOADING, CardState.READY, CardState.RUNNING,
    CardState.FAULT))
F_OVERRUN, F_DRIVE_ALARM, F_DOWNLOAD, F_DA_SATURATED, F_AD_RANGE, F_CAN = (int(f) for f in (
    CardFault.OVERRUN, CardFault.DRIVE_ALARM, CardFault.DOWNLOAD, CardFault.DA_SATURATED, CardFault.AD_RANGE,
    CardFault.CAN))

# where each field sits in a RecordWriter's values, from the declaration
_STATUS = body_index(spec(L.STATUS))
CARD_STATE, FAULT_BITS, DRIVE_STATE, DOWNLOAD_ERROR = (_STATUS[n] for n in (
    "card_state", "fault_bits", "drive_state", "download_error"))
POSITION, VELOCITY, DAC_CODE, ADC_CODE, ENCODER_COUNT, CYCLES_USED = (_STATUS[n] for n in (
    "position", "velocity", "dac_code", "adc_code", "encoder_count", "cycles_used"))
SAMPLE_COUNTER, OVERRUN_COUNT, HEARTBEAT = (_STATUS[n] for n in ("sample_counter", "overrun_count", "heartbeat"))
ALGORITHM_VERSION, ALGORITHM_CRC, ALGORITHM_NAME = (_STATUS[n] for n in (
    "algorithm_version", "algorithm_crc", "algorithm_name"))
_EXCHANGE = body_index(spec(L.EXCHANGE))
X_SAMPLE_COUNTER, X_SYNC_INDEX, X_POSITION, X_VELOCITY, X_PREVIOUS_POSITION, X_PREVIOUS_VELOCITY, X_CARD_STATE = (
    _EXCHANGE[n] for n in ("sample_counter", "sync_index", "position", "velocity", "previous_position",
                           "previous_velocity", "card_state"))
_LOG = body_index(spec(L.LOG_ENTRY))
L_SAMPLE_COUNTER, L_POSITION, L_SETPOINT, L_VELOCITY, L_DAC_CODE, L_ADC_CODE = (_LOG[n] for n in (
    "sample_counter", "position", "setpoint_position", "velocity", "dac_code", "adc_code"))


def status_name(model_name: str) -> str:
    """The model name as the 8-character status field shows it (truncated)."""
    return model_name[:NAME_FIELD]


@functools.lru_cache(maxsize=64)
def _status_name_field(model_name: str) -> bytes:
    return status_name(model_name).encode("ascii", errors="replace")


def clamp32(v: int) -> int:
    """A position in counts as the 32-bit fields hold it (saturating)."""
    return INT32_MIN if v < INT32_MIN else INT32_MAX if v > INT32_MAX else v


class CardRecords:
    """The status block, the exchange entry and the log ring of one card, written each sample.

    Every value is in its field's range where it is computed: positions clamped to 32 bits, counters
    masked, converter codes from the converters, states and faults from their declarations.
    """

    def __init__(self, window: CardWindow, slot: FirmwareSlot) -> None:
        self._slot = slot
        self.status = RecordWriter(window.status)
        self.exchange = RecordWriter(window.exchange)
        self.log = window.log.appender()
        self._shown: tuple[object, int] | None = None  # the slot's (active image, error) the status shows

    def write_status(self, card_state: int, fault: int, statusword: int | None, position_counts: int, position: int,
                     sample_counter: int, overrun_count: int, vel_counts: int, adc_code: int, dac_code: int,
                     cycles: int) -> None:
        """One store of the status block (its heartbeat: the sample counter's low word); ``position`` is
        ``position_counts`` clamped to 32 bits (:func:`clamp32`)."""
        slot = self._slot
        if self._shown is None or slot.active is not self._shown[0] or slot.last_error != self._shown[1]:
            self._show_slot()
        v = self.status.values
        v[CARD_STATE] = card_state
        v[FAULT_BITS] = fault
        v[DRIVE_STATE] = statusword or 0
        v[POSITION] = position
        v[VELOCITY] = vel_counts
        v[DAC_CODE] = dac_code
        v[ADC_CODE] = adc_code
        v[ENCODER_COUNT] = position_counts & U16
        v[CYCLES_USED] = cycles if cycles < U16 else U16
        v[SAMPLE_COUNTER] = sample_counter & U32
        v[OVERRUN_COUNT] = overrun_count & U32
        v[HEARTBEAT] = sample_counter & U16
        self.status.store()

    def _show_slot(self) -> None:
        slot = self._slot
        a = slot.active
        self._shown = (a, int(slot.last_error))
        v = self.status.values
        v[DOWNLOAD_ERROR] = int(slot.last_error)
        v[ALGORITHM_VERSION] = a.model_version if a else 0
        v[ALGORITHM_CRC] = a.crc32 if a else 0
        v[ALGORITHM_NAME] = _status_name_field(a.model_name if a else "")

    def write_exchange(self, sample_counter: int, sync_index: int, position: int, vel_counts: int,
                       card_state: int) -> None:
        """The entry of the sample at SYNC ``sync_index``; the values written last move to ``previous_*``."""
        v = self.exchange.values
        v[X_PREVIOUS_POSITION] = v[X_POSITION]
        v[X_PREVIOUS_VELOCITY] = v[X_VELOCITY]
        v[X_SAMPLE_COUNTER] = sample_counter
        v[X_SYNC_INDEX] = sync_index & U32
        v[X_POSITION] = position
        v[X_VELOCITY] = vel_counts
        v[X_CARD_STATE] = card_state
        self.exchange.store()

    def append_log(self, sample_counter: int, position: int, setpoint_position: int, vel_counts: int,
                   dac_code: int, adc_code: int) -> bool:
        """One log entry; False when the host has not drained the ring (the entry is dropped)."""
        log = self.log
        v = log.values
        v[L_SAMPLE_COUNTER] = sample_counter
        v[L_POSITION] = position
        v[L_SETPOINT] = setpoint_position
        v[L_VELOCITY] = vel_counts
        v[L_DAC_CODE] = dac_code
        v[L_ADC_CODE] = adc_code
        return log.append()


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
    stale_reads: int = 0  # samples that held the last commands read: a record failed its check for 50 ms
    switches: int = 0
    compute_s: float = 0.0
    compute_max_s: float = 0.0

    def summary(self) -> str:
        return " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in asdict(self).items())
