"""The joint controller card: one sample loop per axis between the CAN bus and the global memory.

    card = JointCard(bus, mem, axis=1, drive_node_id=1, period=1e-3, sync_producer=True)
    card.run()                       # until card.stop() (thread-safe), or run(samples=N)

``bus`` is any python-can bus (``hil.bus.open_bus(spec)``; on the emulated bus in lock-step mode a
timed client, so receive timeouts are emulated time); ``mem`` is the global memory opened on the
card's side (``GlobalMemory.open(name, side="card", card=axis - 1)``). The SYNC producer's bus
must deliver its own frames (``receive_own_messages=True``), so it takes SYNC at the same instant
as everyone else.

Each sample, in this order (docs/card.md has the schedule with its instants):

1. take SYNC (the producer sends it at k*T and receives it back at k*T + q);
2. read the host's command blocks and the OTHER cards' inter-card exchange entries (written in the
   previous sample), start the A/D conversion;
3. read the drive's feedback of this SYNC: the per-sample TPDO (TPDO1: the 16-bit encoder counter,
   unwrapped to the 32-bit position, and the speed-monitor voltage in mV, sampled by the A/D 10 us
   after the start of conversion), waiting for it until SYNC + ``feedback_timeout``; the
   event-driven TPDOs (statusword on change, absolute position at 10 Hz) are taken whenever they come;
4. run the active firmware model through the :class:`FirmwareSlot` (switching a downloaded image
   in at this boundary) when the servo is on and the mode asks for it;
5. write the command through the D/A and send RPDO1 (the D/A code), and the controlword of the
   CiA 402 handshake in its own RPDO when it changes (refreshed every :data:`CONTROLWORD_REFRESH`);
6. publish the status block, this card's exchange entry and a log entry; memory heartbeat, and
   the CANopen heartbeat of the card's own node id when it has one.

Every PDO is encoded and decoded with the codec derived from the drive's default PDO declaration
(:data:`hil.servo_drive.objects.DRIVE_PDOS`; the CAN FD set's TPDO1 is told apart by its length).

Downloads are answered by a thread (:mod:`hil.joint_card.transfer`); only the switch waits for the
boundary.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import can

from firmware_models import SampleInputs, SampleOutputs, model_names
from firmware_models.errors import FirmwareError, ImageErrorCode
from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.node import EMCY_LAYOUT
from hil.canopen.pdo import PdoLayout, PdoSet
from hil.canopen.protocol import EMCY_BASE, FunctionCode, NmtCommand, NmtState
from hil.errors import ConfigError
from hil.joint_card.converters import LSB, AnalogToDigital, DigitalToAnalog
from hil.joint_card.firmware_slot import FirmwareSlot
from hil.joint_card.image import validate_image
from hil.joint_card.scaling import AxisScale
from hil.joint_card.transfer import DownloadService
from hil.memory import (
    AlgorithmControl,
    CardFault,
    CardState,
    ControlMode,
    GlobalMemory,
    ServoRequest,
    Snapshot,
)
from hil.servo_drive import objects as od
from hil.servo_drive.cia402 import State, state_of

log = logging.getLogger("hil.card")

SYNC_ID = int(FunctionCode.SYNC)
NMT_ID = int(FunctionCode.NMT)
NMT_START = int(NmtCommand.START)
HEARTBEAT_BASE = int(FunctionCode.HEARTBEAT)
NMT_OPERATIONAL = int(NmtState.OPERATIONAL)
COUNTER_HALF = od.COUNTER_MODULUS // 2
#: a counter change of this many counts or more in one TPDO is not motion (the drive moves at most a few
#: hundred counts per sample) but a lost base, e.g. a restarted drive: the card waits for the absolute position
COUNTER_PLAUSIBLE = od.COUNTER_MODULUS // 4

CW_DISABLE_VOLTAGE = 0x0000
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007  # also "disable operation" from OPERATION ENABLED
CW_ENABLE = 0x000F
CW_FAULT_RESET = 0x0080

#: mailbox card -> host message code for a drive EMCY: arg = alarm number (EMCY manufacturer byte 0),
#: value = error code | error register << 16
MSG_DRIVE_EMCY = 0x0E01

LOCKSTEP_FEEDBACK = 0.25  # of T: a card whose drive did not answer computes at k*T + T/4
PACED_FEEDBACK = 0.6  # of T: on the wall clock TPDOs may come late; the RPDO must still beat the next SYNC
ECHO_MISSES = 5  # consecutive SYNCs not received back before the producer takes them as sent
NAME_FIELD = 8  # characters of status.algorithm_name
RUN_MODES = frozenset({ControlMode.POSITION, ControlMode.VELOCITY, ControlMode.TRAJECTORY, ControlMode.VOLTAGE})
FAULT_STATES = frozenset({State.FAULT, State.FAULT_REACTION_ACTIVE})
CONTROLWORD_REFRESH = 0.1  # s: the controlword RPDO is sent on change and at least this often
PDO_SETS = (od.DRIVE_PDOS, od.DRIVE_FD_PDOS)  # the TPDO layouts the card reads (told apart by length)


@dataclass(frozen=True)
class _Feedback:
    """Where the card finds its values in one TPDO layout (-1: not mapped)."""

    layout: PdoLayout
    statusword: int
    position: int  # 0x6064, absolute
    counter: int  # 0x2103, 16 bits
    monitor: int  # 0x2101, mV
    per_sample: bool  # synchronous: this SYNC's feedback

    @classmethod
    def of(cls, layout: PdoLayout) -> _Feedback:
        keys = layout.keys

        def at(index: int) -> int:
            return keys.index((index, 0)) if (index, 0) in keys else -1

        return cls(layout, at(od.STATUSWORD), at(od.POSITION_ACTUAL), at(od.ENCODER_COUNTER), at(od.SPEED_MONITOR),
                   layout.synchronous and at(od.SPEED_MONITOR) >= 0)


def _feedback_table(sets: Sequence[PdoSet], node: int) -> dict[tuple[int, int], _Feedback]:
    """(COB-ID, frame length) -> the layout of every TPDO of ``sets`` that carries what the card reads."""
    table: dict[tuple[int, int], _Feedback] = {}
    for pdos in sets:
        for tpdo in pdos.tpdos:
            fb = _Feedback.of(tpdo)
            if max(fb.statusword, fb.position, fb.counter, fb.monitor) < 0:
                continue
            key = (tpdo.cob_id(node), tpdo.frame_size)
            if key in table and table[key].layout.keys != tpdo.keys:
                raise ValueError(f"two TPDO layouts of {tpdo.frame_size} bytes on 0x{key[0]:03X}")
            table[key] = fb
    return table


def status_name(model_name: str) -> str:
    """The model name as the 8-character status field shows it (truncated)."""
    return model_name[:NAME_FIELD]


@functools.lru_cache(maxsize=64)
def _status_name_field(model_name: str) -> bytes:
    # the record writer's fast path takes a str field as bytes; a str costs the checked path every sample
    return status_name(model_name).encode("ascii", errors="replace")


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


class _Stopped(Exception):
    pass


class JointCard:
    """One joint controller card (see the module docstring)."""

    def __init__(
        self,
        bus: can.BusABC,
        memory: GlobalMemory,
        axis: int,
        drive_node_id: int | None = None,
        period: float | None = None,
        *,
        sync_producer: bool = False,
        node_id: int | None = None,
        heartbeat_period: float = 0.1,
        scale: AxisScale | None = None,
        scales: dict[int, AxisScale] | None = None,
        feedback_timeout: float | None = None,
        sync_timeout: float | None = None,
        adc: AnalogToDigital | None = None,
        dac: DigitalToAnalog | None = None,
        timebase: Timebase | None = None,
        download_thread: bool = True,
    ) -> None:
        if not 1 <= axis <= memory.axes:
            raise ConfigError(f"axis {axis} does not exist: memory {memory.name!r} has axes 1..{memory.axes}")
        self.bus = bus
        self.mem = memory
        self.axis = axis
        self.index = axis - 1
        self.drive_node = axis if drive_node_id is None else drive_node_id
        if not 1 <= self.drive_node <= 127:
            raise ConfigError(f"drive node id must be 1..127, got {self.drive_node}")
        if node_id is not None and not 1 <= node_id <= 127:
            raise ConfigError(f"card node id must be 1..127, got {node_id}")
        if node_id is not None and node_id == self.drive_node:
            raise ConfigError(f"card node id {node_id} is the drive's")
        self.node_id = node_id
        self.period = float(memory.sample_period if period is None else period)
        if not (math.isfinite(self.period) and self.period > 0):
            raise ConfigError(f"period must be positive, got {period!r}")
        self.sync_producer = sync_producer
        self.heartbeat_every = max(1, round(heartbeat_period / self.period)) if heartbeat_period > 0 else 0
        if feedback_timeout is None:  # lock-step: a fixed instant of the schedule; paced: room for a loaded host
            lockstep = getattr(bus, "mode", None) == "lockstep"
            feedback_timeout = self.period * (LOCKSTEP_FEEDBACK if lockstep else PACED_FEEDBACK)
        self.feedback_timeout = feedback_timeout
        self.sync_timeout = 3 * self.period if sync_timeout is None else sync_timeout
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.scale = scale if scale is not None else AxisScale.for_axis(axis)
        self.scales = {n: AxisScale.for_axis(n) for n in range(1, memory.axes + 1)}
        if scales:
            self.scales.update(scales)
        self.scales[axis] = self.scale
        self.adc = adc if adc is not None else AnalogToDigital()
        self.dac = dac if dac is not None else DigitalToAnalog()
        self.slot = FirmwareSlot(card_period=self.period)
        self.stats = CardStats()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.waiting = False  # True while blocked in the bus (a signal handler may interrupt)

        window = memory.card(self.index)
        self._status = window.status
        self._exchange = window.exchange
        self._log = window.log
        self._mailbox = window.mailbox
        self._commands = [memory.card(n).command for n in range(memory.axes)]
        self._others = [(n, memory.card(n).exchange) for n in range(memory.axes) if n != self.index]
        self.service = DownloadService(memory, self.index, self._offer, self._note_error) if download_thread else None
        self._use_thread = download_thread

        # drive feedback
        self.statusword: int | None = None  # the last one the drive sent (its TPDO on change)
        self.drive_state: State | None = None
        self.position_counts = 0  # unwrapped from the 16-bit counter, based on the absolute position
        self.has_base = False  # an absolute position came (the counter alone gives no base)
        self._counter: int | None = None  # the last 16-bit counter value
        self.monitor_volts = 0.0
        self._got_feedback = False  # this SYNC's per-sample TPDO
        self.last_emcy: tuple[int, int, int] | None = None  # code, register, alarm number
        # card state
        self.servo_active = False
        self.model_running = False
        self.sample_counter = 0
        self.overrun_count = 0
        self.controlword = CW_DISABLE_VOLTAGE
        self._controlword_sent: int | None = None
        self._controlword_age = 0  # samples since the controlword RPDO was last sent
        self._refresh_samples = max(1, round(CONTROLWORD_REFRESH / self.period))
        self._reset_seen: int | None = None
        self._reset_pending = False
        self._algo_seen: int = AlgorithmControl.NONE
        self._prev_sp_vel: list[float] | None = None
        self.last_inputs: SampleInputs | None = None
        self.last_outputs: SampleOutputs | None = None
        self.last_sync: float | None = None
        self._pending_sync: can.Message | None = None
        self._next_sync: float | None = None
        self._echo = True
        self._echo_misses = 0
        self._started = False
        self._uses_dac = False
        self._scale_list = [self.scales[n + 1] for n in range(memory.axes)]

        # the PDOs, from the drive's default declaration; frames built once and reused
        node = self.drive_node
        pdos = od.DRIVE_PDOS
        self._command_pdo = pdos.rpdo(od.ANALOG_COMMAND)
        self._control_pdo = pdos.rpdo(od.CONTROLWORD)
        self._command_msg = self._command_pdo.message(node, 0)
        self._control_msg = self._control_pdo.message(node, CW_DISABLE_VOLTAGE)
        self._sync = can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=b"")
        self._nmt_start = can.Message(arbitration_id=NMT_ID, is_extended_id=False, data=bytes([NMT_START, node]))
        self._heartbeat = (can.Message(arbitration_id=HEARTBEAT_BASE + node_id, is_extended_id=False,
                                       data=bytes([NMT_OPERATIONAL])) if node_id is not None else None)
        self._feedback = _feedback_table(PDO_SETS, node)
        self._emcy_id = EMCY_BASE + node
        self._heartbeat_id = HEARTBEAT_BASE + node
        # Acceptance filter: SYNC and this card's own drive. The other axes' traffic then never reaches
        # the card (nor, in lock-step time, wakes it), as a CAN controller's acceptance mask would do.
        listens = sorted({SYNC_ID, self._emcy_id, self._heartbeat_id, *(cob for cob, _ in self._feedback)})
        self.bus.set_filters([{"can_id": cob, "can_mask": 0x7FF, "extended": False} for cob in listens])
        set_wake = getattr(self.bus, "set_wake_filters", None)  # the hil bus: see docs/architecture.md
        if set_wake is not None and not self.sync_producer:
            # SYNC does not wake the card: the drive's feedback to it follows SYNC at once, so the card
            # wakes once per sample, with SYNC already in its queue (or at SYNC + feedback_timeout)
            set_wake([{"can_id": cob, "can_mask": 0x7FF, "extended": False} for cob in listens if cob != SYNC_ID])

    # -- control -----------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current sample (thread-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _offer(self, data: bytes) -> ImageErrorCode:
        result = validate_image(data)  # the slow part (a 16 KiB image: ~4 ms), outside the loop's lock
        if isinstance(result, FirmwareError):
            log.warning("card %d: image of %d bytes refused: %s", self.axis, len(data), result)
        with self._lock:
            return self.slot.accept(result, servo_on=self.servo_active)

    def _note_error(self, code: ImageErrorCode) -> None:
        with self._lock:
            self.slot.last_error = code

    def offer_image(self, data: bytes) -> ImageErrorCode:
        """Hand an image to the slot directly (what a completed transfer does)."""
        return self._offer(data)

    # -- life cycle --------------------------------------------------------------------------------
    def start(self) -> None:
        """Announce the card: status BOOT, NMT start of the drive, own boot-up, the download service."""
        if self._started:
            return
        self._started = True
        model_names()  # load third-party models (entry points) now, not during the first download
        self._publish_status(CardState.BOOT, 0)
        cmd = self._commands[self.index].read()
        self._reset_seen = cmd.reset_request
        self._algo_seen = int(cmd.algorithm_control)
        self._send_nmt_start()
        if self.node_id is not None:  # boot-up
            self._send(can.Message(arbitration_id=HEARTBEAT_BASE + self.node_id, is_extended_id=False, data=b"\x00"))
        if self.service is not None and self._use_thread:
            self.service.start()
        now = self.timebase.now()
        self._next_sync = (math.floor(now / self.period + 1e-9) + 1) * self.period
        self.last_sync = None

    def run(self, samples: int | None = None, until: float | None = None) -> CardStats:
        """Run samples until :meth:`stop`, for ``samples`` samples, or until bus time ``until``."""
        self.start()
        done = 0
        try:
            while not self._stop.is_set():
                if samples is not None and done >= samples:
                    break
                if until is not None and self.timebase.now() >= until:
                    break
                if self.sample():
                    done += 1
        except _Stopped:
            pass
        finally:
            self.shutdown()
        return self.stats

    def shutdown(self) -> None:
        """Leave cleanly: servo off (shutdown controlword), status OFF, the download service stopped."""
        if self.service is not None:
            self.service.stop()
        if not self._started:
            return
        self._started = False
        with contextlib.suppress(can.CanError):
            self._send_command(0)
            self._send_controlword(CW_SHUTDOWN)
        try:
            self._publish_status(CardState.OFF, 0)
            self._exchange.overwrite(sample_counter=self.sample_counter & 0xFFFFFFFF,
                                     position=self._clamp32(self.position_counts), velocity=0,
                                     card_state=int(CardState.OFF))
        except Exception:  # the memory may be gone (hil down removed it): nothing left to tell
            log.debug("card %d: final status not written", self.axis, exc_info=True)

    # -- bus helpers -------------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def _send_nmt_start(self) -> None:
        self._send(self._nmt_start)
        self.stats.nmt_starts += 1

    def _send_command(self, code: int) -> None:
        """RPDO1: the D/A code (the prebuilt frame, new data)."""
        self._command_msg.data = bytearray(self._command_pdo.pack(code))
        self._send(self._command_msg)

    def _send_controlword(self, controlword: int) -> None:
        """The controlword RPDO (event-driven: the drive applies it on receipt)."""
        self._control_msg.data = bytearray(self._control_pdo.pack(controlword))
        self._send(self._control_msg)
        self._controlword_sent = controlword
        self._controlword_age = 0

    def _recv_until(self, deadline: float) -> can.Message | None:
        if self._stop.is_set():
            raise _Stopped
        self.waiting = True
        try:
            return self.timebase.recv_until(deadline)
        finally:
            self.waiting = False

    def _handle(self, msg: can.Message) -> bool:
        """Take one frame that is not this sample's SYNC; True for this SYNC's per-sample TPDO."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return False
        cob = msg.arbitration_id
        data = msg.data
        fb = self._feedback.get((cob, len(data)))
        if fb is not None:
            return self._take_tpdo(fb, data)
        if cob == self._emcy_id and len(data) == EMCY_LAYOUT.size:
            code, register, manu = EMCY_LAYOUT.unpack(bytes(data))
            self.last_emcy = (code, register, manu[0])
            self.stats.emcys += 1
            log.info("card %d: drive EMCY 0x%04X register 0x%02X alarm %d", self.axis, code, register, manu[0])
            try:
                self._mailbox.send(MSG_DRIVE_EMCY, manu[0], code | register << 16)
            except Exception:
                log.debug("card %d: EMCY not posted", self.axis, exc_info=True)
            return False
        if cob == self._heartbeat_id and len(data) == 1 and data[0] != NMT_OPERATIONAL:
            self._send_nmt_start()  # boot-up (0x00), pre-operational or stopped: start it again
        return False

    def _take_tpdo(self, fb: _Feedback, data: bytearray) -> bool:
        values = fb.layout.unpack(data)
        if fb.statusword >= 0:
            sw = int(values[fb.statusword])
            self.statusword = sw
            self.drive_state = state_of(sw)
        if fb.position >= 0:  # absolute: the counter's base
            position = int(values[fb.position])
            self.position_counts = position
            self._counter = position % od.COUNTER_MODULUS
            self.has_base = True
        if fb.counter >= 0:
            counter = int(values[fb.counter])
            if self._counter is not None:  # the up/down counter's change, in -32768..32767
                delta = (counter - self._counter + COUNTER_HALF) % od.COUNTER_MODULUS - COUNTER_HALF
                if -COUNTER_PLAUSIBLE < delta < COUNTER_PLAUSIBLE:
                    self.position_counts += delta
                elif self.has_base:
                    self.has_base = False
                    log.warning("card %d: encoder counter jumped by %d counts: waiting for the absolute position",
                                self.axis, delta)
            self._counter = counter
        if fb.monitor >= 0:
            self.monitor_volts = od.monitor_volts(int(values[fb.monitor]))
        if fb.per_sample:
            self._got_feedback = True
        return fb.per_sample

    # -- one sample --------------------------------------------------------------------------------
    def _take_sync(self) -> can.Message | None:
        """Wait for this sample's SYNC (sending it first when producing); None on a SYNC loss."""
        if self._pending_sync is not None:
            pending, self._pending_sync = self._pending_sync, None
            return pending
        msg: can.Message | None
        if self.sync_producer:
            assert self._next_sync is not None
            target = self._next_sync
            while (msg := self._recv_until(target)) is not None:
                if msg.arbitration_id == SYNC_ID and not msg.is_extended_id:
                    continue  # another producer's SYNC (or a late echo): not ours
                self._handle(msg)
            now = self.timebase.now()
            late = math.floor((now - target) / self.period + 1e-9)
            if late > 0:  # paced and late: skip the missed instants, the grid does not drift
                self.stats.late_samples += late
                target += late * self.period
            self._next_sync = target + self.period
            self._send(self._sync)
            if not self._echo:
                return self._sync_stamped(self.timebase.now())
            give_up = target + self.feedback_timeout
            while (msg := self._recv_until(give_up)) is not None:
                if msg.arbitration_id == SYNC_ID and not msg.is_extended_id and len(msg.data) <= 1:
                    self._echo_misses = 0
                    return msg
                self._handle(msg)
            self.stats.sync_losses += 1
            self._echo_misses += 1
            if self._echo_misses >= ECHO_MISSES:  # this bus does not deliver our own frames
                self._echo = False
                log.warning("card %d: the bus does not echo our SYNC; taking it at the send instant", self.axis)
            return self._sync_stamped(target)
        base = self.timebase.now()
        give_up = base + self.sync_timeout
        # SYNC does not wake the card: look for it when its feedback would be overdue (the next SYNC
        # on the grid + feedback_timeout), a period later again while it does not come
        look = give_up if self.last_sync is None else max(base, self.last_sync + self.period + self.feedback_timeout)
        while True:
            msg = self._recv_until(min(look, give_up))
            if msg is None:
                if self.timebase.now() >= give_up:
                    break
                look += self.period
                continue
            if msg.arbitration_id == SYNC_ID and not msg.is_extended_id and len(msg.data) <= 1:
                return msg
            self._handle(msg)
        self.stats.sync_losses += 1
        return None

    @staticmethod
    def _sync_stamped(t: float) -> can.Message:
        return can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=b"", timestamp=t)

    def sample(self) -> bool:
        """One sample (SYNC to heartbeat); False when SYNC did not come (status then shows CAN)."""
        sync = self._take_sync()
        if sync is None:
            self._publish_status(self._card_state(), int(CardFault.CAN))
            return False
        t_sync = float(sync.timestamp)
        self.last_sync = t_sync
        # at SYNC: the host's commands and the other cards' exchange (both written at other instants)
        commands = [c.read() for c in self._commands]
        others = [(n, e.read()) for n, e in self._others]
        self._await_feedback(t_sync)
        t0 = time.perf_counter()
        fault = 0
        if not (self._got_feedback and self.has_base):
            self.stats.feedback_missing += 1
            fault |= CardFault.CAN
        # A/D: conversion started at SYNC, input sampled 10 us later; the drive's monitor output (a
        # zero-order hold) changed to this SYNC's value when the drive took SYNC, before the sampling.
        adc = self.adc.quantise(self.monitor_volts)
        if adc.saturated or adc.code in (-2048, 2047):
            fault |= CardFault.AD_RANGE
        own = commands[self.index]
        inputs = self._inputs(commands, others, adc.volts)
        controlword = self._handshake(own)
        if self.drive_state in FAULT_STATES:
            fault |= CardFault.DRIVE_ALARM
        out, cycles, fault = self._run_model(inputs, own, fault)
        dac = self.dac.write_volts(self._command_volts(out, own))
        if dac.saturated:
            fault |= CardFault.DA_SATURATED
        self._send_commands(controlword, dac.code)
        self._publish(own, inputs, t_sync, fault, adc.code, dac.code, cycles)
        self.last_inputs = inputs
        self.last_outputs = out
        self.stats.samples += 1
        spent = time.perf_counter() - t0
        self.stats.compute_s += spent
        if spent > self.stats.compute_max_s:
            self.stats.compute_max_s = spent
        return True

    # -- the phases of a sample ------------------------------------------------------------------------
    def _await_feedback(self, t_sync: float) -> None:
        """This SYNC's per-sample TPDO (and the absolute position while the card has none: the drive
        sends it with the TPDOs of its first SYNC), until SYNC + feedback_timeout; other frames on the way."""
        self._got_feedback = False
        deadline = t_sync + self.feedback_timeout
        while not (self._got_feedback and self.has_base):
            msg = self._recv_until(deadline)
            if msg is None:
                return
            if msg.arbitration_id == SYNC_ID and not msg.is_extended_id and not self.sync_producer:
                self._pending_sync = msg  # the next SYNC came first: this sample goes without feedback
                return
            self._handle(msg)

    def _inputs(self, commands: list[Snapshot], others: list[tuple[int, Snapshot]], volts: float) -> SampleInputs:
        """The model's inputs: own feedback in joint units, every joint's setpoints and exchange."""
        scale = self.scale
        period = self.period
        index = self.index
        position = scale.from_counts(self.position_counts)
        velocity = scale.velocity_from_volts(volts)
        scales = self._scale_list
        # setpoints of every joint (the host's command blocks), accelerations by backward difference
        sp_pos = [sc.from_counts(c.setpoint_position) for sc, c in zip(scales, commands, strict=True)]
        sp_vel = [sc.from_counts(c.setpoint_velocity) for sc, c in zip(scales, commands, strict=True)]
        prev = self._prev_sp_vel
        sp_acc = [0.0] * len(sp_vel) if prev is None else [(v - p) / period for v, p in zip(sp_vel, prev, strict=True)]
        self._prev_sp_vel = sp_vel
        inputs = SampleInputs(self.sample_counter, period, sp_pos[index], sp_vel[index], sp_acc[index], position,
                              velocity, self.axis)
        if self.mem.axes > 1:
            jp = [0.0] * self.mem.axes
            jv = [0.0] * self.mem.axes
            for n, e in others:
                sc = scales[n]
                jp[n] = sc.from_counts(e.position)
                jv[n] = sc.from_counts(e.velocity)
            jp[index] = position
            jv[index] = velocity
            inputs.joint_positions = tuple(jp)
            inputs.joint_velocities = tuple(jv)
            inputs.joint_setpoint_positions = tuple(sp_pos)
            inputs.joint_setpoint_velocities = tuple(sp_vel)
            inputs.joint_setpoint_accelerations = tuple(sp_acc)
        return inputs

    def _handshake(self, own: Snapshot) -> int | None:
        """The servo handshake (CiA 402): this sample's controlword from the request and the drive's state."""
        state = self.drive_state
        self.servo_active = state is State.OPERATION_ENABLED
        if own.reset_request != self._reset_seen:
            self._reset_seen = own.reset_request
            self._reset_pending = True
        return self._controlword(state, own.servo_request == ServoRequest.ON)

    def _run_model(self, inputs: SampleInputs, own: Snapshot, fault: int) -> tuple[SampleOutputs | None, int, int]:
        """The firmware model at the sample boundary: (outputs or None, declared cycles, fault bits)."""
        algo = own.algorithm_control
        run_model = (self.servo_active and self.has_base and own.control_mode in RUN_MODES
                     and algo != AlgorithmControl.STOP)
        out: SampleOutputs | None = None
        with self._lock:
            slot = self.slot
            if slot.boundary(inputs, servo_on=self.servo_active):
                self.stats.switches += 1
            if algo != self._algo_seen:
                if algo == AlgorithmControl.RESET_STATE and slot.active is not None:
                    slot.active.model.reset()
                self._algo_seen = algo
            active = slot.active
            if run_model and active is not None:
                if not self.model_running:
                    active.model.reset()  # a clean start after servo-on or a mode change
                out = slot.step(inputs, servo_on=True)
            else:
                slot.last_command = 0.0
            self.model_running = run_model and active is not None
            cycles = active.model.cycle_cost() if (active is not None and self.model_running) else 0
            self._uses_dac = active is not None and active.model.uses_dac
        if out is not None and out.overrun:
            fault |= CardFault.OVERRUN
            self.stats.model_overruns += 1
            self.overrun_count += 1
        return out, cycles, fault

    def _command_volts(self, out: SampleOutputs | None, own: Snapshot) -> float:
        """The D/A voltage: the model's command plus the host's feedforward; 0 V unless enabled."""
        if not self.servo_active:
            return 0.0
        volts = out.command_volts if out is not None and self._uses_dac else 0.0
        mode = own.control_mode
        if mode != ControlMode.IDLE and (mode in RUN_MODES or mode == ControlMode.CURRENT):
            volts += own.feedforward * LSB
        return volts

    def _send_commands(self, controlword: int | None, code: int) -> None:
        """RPDO1 (the D/A code) every sample; the controlword when it changed or is due a refresh."""
        self._send_command(code)
        self.stats.rpdos += 1
        self._controlword_age += 1
        if controlword is None:
            return  # the drive's state is not known yet: no command to its state machine
        if controlword != self._controlword_sent or self._controlword_age >= self._refresh_samples:
            self._send_controlword(controlword)
        self.controlword = controlword

    def _publish(self, own: Snapshot, inputs: SampleInputs, t_sync: float, fault: int, adc_code: int, dac_code: int,
                 cycles: int) -> None:
        """Status, exchange and log entries; the CANopen heartbeat."""
        if self.slot.last_error != ImageErrorCode.OK:
            fault |= CardFault.DOWNLOAD
        if self.timebase.now() - t_sync > self.period:
            fault |= CardFault.OVERRUN
            self.overrun_count += 1
        self.sample_counter = counter = (self.sample_counter + 1) & 0xFFFFFFFF
        vel_counts = self.scale.velocity_to_counts(inputs.velocity)
        card_state = self._card_state()
        position = self._clamp32(self.position_counts)
        self._publish_status(card_state, fault, vel_counts=vel_counts, adc_code=adc_code, dac_code=dac_code,
                             cycles=cycles)
        self._exchange.overwrite(sample_counter=counter, position=position, velocity=vel_counts,
                                 card_state=int(card_state))
        if not self._log.append(sample_counter=counter, position=position, setpoint_position=own.setpoint_position,
                                velocity=vel_counts, dac_code=dac_code, adc_code=adc_code):
            self.stats.log_dropped += 1
        if self._heartbeat is not None and self.heartbeat_every and counter % self.heartbeat_every == 0:
            self._send(self._heartbeat)

    # -- pieces --------------------------------------------------------------------------------------
    def _controlword(self, state: State | None, servo_on: bool) -> int | None:
        """None while the drive's state is unknown (no statusword yet): nothing to command."""
        if self.statusword is None:
            return None
        if self._reset_pending:
            self._reset_pending = False
            return CW_FAULT_RESET  # a rising edge of bit 7 (the previous controlword never has it)
        if state is None or state is State.NOT_READY_TO_SWITCH_ON:
            return CW_DISABLE_VOLTAGE
        if state is State.SWITCH_ON_DISABLED:
            return CW_SHUTDOWN
        if servo_on:
            return CW_ENABLE  # READY -> 3+4, SWITCHED ON -> 4, OPERATION ENABLED stays; ignored in FAULT
        if state is State.READY_TO_SWITCH_ON:
            return CW_SWITCH_ON
        return CW_SWITCH_ON  # servo off = disable operation (5); SWITCHED ON stays

    def _card_state(self) -> CardState:
        if self.drive_state in FAULT_STATES:
            return CardState.FAULT
        if self.service is not None and self.service.active:
            return CardState.DOWNLOADING
        if self.slot.active is None:
            return CardState.IDLE
        return CardState.RUNNING if self.model_running else CardState.READY

    @staticmethod
    def _clamp32(v: int) -> int:
        return max(-(1 << 31), min((1 << 31) - 1, v))

    def _publish_status(
        self,
        card_state: CardState,
        fault: int,
        *,
        vel_counts: int = 0,
        adc_code: int | None = None,
        dac_code: int | None = None,
        cycles: int = 0,
    ) -> None:
        st = self.slot.status()
        self._status.overwrite(
            card_state=int(card_state),
            fault_bits=int(fault),
            drive_state=self.statusword or 0,
            download_error=int(st.last_error),
            position=self._clamp32(self.position_counts),
            velocity=vel_counts,
            dac_code=self.dac.last.code if dac_code is None else dac_code,
            adc_code=self.adc.last.code if adc_code is None else adc_code,
            encoder_count=self.position_counts & 0xFFFF,
            cycles_used=min(cycles, 0xFFFF),
            sample_counter=self.sample_counter & 0xFFFFFFFF,
            overrun_count=self.overrun_count & 0xFFFFFFFF,
            heartbeat=self.sample_counter & 0xFFFF,
            algorithm_version=st.model_version,
            algorithm_crc=st.crc32,
            algorithm_name=_status_name_field(st.model_name),
        )


def run_in_thread(card: JointCard, **kwargs: object) -> threading.Thread:
    """Start ``card.run(**kwargs)`` in a daemon thread (tests, scripts); stop with ``card.stop()``."""
    target: Callable[..., object] = card.run
    thread = threading.Thread(target=target, kwargs=kwargs, name=f"card{card.axis}", daemon=True)
    thread.start()
    return thread
