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
boundary. The per-sample path keeps plain ints and prebuilt objects (docs/card.md "Cost per sample").
"""

from __future__ import annotations

import contextlib
import logging
import math
import operator
import threading
import time

import can

from firmware_models import SampleInputs, SampleOutputs, model_names
from firmware_models.errors import FirmwareError, ImageErrorCode
from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.node import EMCY_LAYOUT
from hil.canopen.protocol import COB_ID_MASK, EMCY_BASE, NODE_IDS, FunctionCode, NmtCommand, NmtState, State, cob_id
from hil.errors import ConfigError
from hil.joint_card import status
from hil.joint_card.codes import (
    _ALGO_RESET_STATE,
    _ALGO_STOP,
    _IMAGE_OK,
    _SERVO_ON,
    FEEDFORWARD_MODES,
    RUN_MODES,
    SYNC_ID,
)
from hil.joint_card.compiled import CompiledCardLoop
from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB, AnalogToDigital, DigitalToAnalog
from hil.joint_card.feedback import PDO_SETS, DriveFeedback, FeedbackLayout, feedback_table
from hil.joint_card.firmware_slot import FirmwareSlot
from hil.joint_card.handshake import CONTROLWORD_REFRESH, DISABLE_VOLTAGE, SHUTDOWN, Handshake
from hil.joint_card.image import validate_image
from hil.joint_card.inputs import InputBuilder
from hil.joint_card.reads import SampleReads
from hil.joint_card.scaling import AxisScale
from hil.joint_card.status import INT32_MAX, INT32_MIN, CardRecords, CardStats, clamp32, status_name
from hil.joint_card.sync import CardSync
from hil.joint_card.transfer import DownloadService
from hil.loopstats import LoopStats
from hil.memory import AlgorithmControl, GlobalMemory
from hil.servo_drive import objects as od

log = logging.getLogger("hil.card")

NMT_ID = int(FunctionCode.NMT)
NMT_START = int(NmtCommand.START)
HEARTBEAT_BASE = int(FunctionCode.HEARTBEAT)
NMT_OPERATIONAL = int(NmtState.OPERATIONAL)

#: mailbox card -> host message code for a drive EMCY: arg = alarm number (EMCY manufacturer byte 0),
#: value = error code | error register << 16
MSG_DRIVE_EMCY = 0x0E01

LOCKSTEP_FEEDBACK = 0.25  # of T: a card whose drive did not answer computes at k*T + T/4
PACED_FEEDBACK = 0.6  # of T: on the wall clock TPDOs may come late; the RPDO must still beat the next SYNC
#: the own command block's fields the sample reads, in the order JointCard.sample unpacks them
OWN_COMMAND = ("servo_request", "reset_request", "control_mode", "algorithm_control", "feedforward",
               "setpoint_position")
ADC_RAILS = (CODE_MIN, CODE_MAX)  # an A/D code at a rail: the input may be beyond it

__all__ = ["CONTROLWORD_REFRESH", "PDO_SETS", "CardStats", "JointCard", "status_name"]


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
        for what, nid in (("drive", self.drive_node), ("card", node_id)):
            if nid is not None and nid not in NODE_IDS:
                raise ConfigError(f"{what} node id must be {NODE_IDS.start}..{NODE_IDS.stop - 1}, got {nid}")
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
        self._stopping = False  # set by stop() from any thread (one store: atomic)
        self.waiting = False  # True while blocked in the bus (a signal handler may interrupt)

        window = memory.card(self.index)
        self._records = CardRecords(window, self.slot)
        self._exchange = window.exchange
        self._command = window.command
        self._mailbox = window.mailbox
        self._reads = reads = SampleReads(memory, self.index, axis, self.stats)
        own_at = reads.commands[self.index]
        self._own_command = operator.itemgetter(*(own_at + reads.command_fields[n] for n in OWN_COMMAND))
        self.service = DownloadService(memory, self.index, self._offer, self._note_error) if download_thread else None
        self._use_thread = download_thread

        self.feedback = DriveFeedback(axis)
        self.handshake = Handshake(self.period)
        self.last_emcy: tuple[int, int, int] | None = None  # code, register, alarm number
        # card state
        self.servo_active = False
        self.model_running = False
        self.sample_counter = 0
        self.overrun_count = 0
        self._algo_seen: int = AlgorithmControl.NONE
        self.last_inputs: SampleInputs | None = None
        self.last_outputs: SampleOutputs | None = None
        self.last_sync: float | None = None
        # every sample is recorded here when set: the instant is its SYNC, the loop time the card's own
        # compute time of it (from the drive's feedback to the last frame sent)
        self.loop: LoopStats | None = None
        self._pending_sync: can.Message | None = None
        # the SYNC wait's (look, give_up) where the compiled loop handed a sample back before its SYNC came
        self._sync_wait: tuple[float, float] | None = None
        self.fast: CompiledCardLoop | None = None  # run()'s compiled loop, where it has one
        self._producer = CardSync(axis, self.period, self.feedback_timeout, self.timebase, self.stats,
                                  self.bus, self._recv_until, self._handle) if sync_producer else None
        self._started = False
        self._uses_dac = False
        self._cycles: tuple[object, int] = (None, 0)  # (the model, its cycle_cost()): fixed by its parameters
        self._inputs = InputBuilder(axis, self.period, [self.scales[n + 1] for n in range(memory.axes)], reads)

        # the PDOs, from the drive's default declaration; frames built once and reused
        node = self.drive_node
        pdos = od.DRIVE_PDOS
        self._command_pdo = pdos.rpdo(od.ANALOG_COMMAND)
        self._control_pdo = pdos.rpdo(od.CONTROLWORD)
        self._command_msg = self._command_pdo.message(node, 0)
        # RPDO1's struct straight (PdoLayout.pack pads only an FD frame)
        self._pack_command = self._command_pdo.pack if self._command_pdo.fd else self._command_pdo.layout.pack
        self._control_msg = self._control_pdo.message(node, DISABLE_VOLTAGE)
        self._nmt_start = can.Message(arbitration_id=NMT_ID, is_extended_id=False, data=bytes([NMT_START, node]))
        self._heartbeat = (can.Message(arbitration_id=cob_id(HEARTBEAT_BASE, node_id), is_extended_id=False,
                                       data=bytes([NMT_OPERATIONAL])) if node_id is not None else None)
        self._feedback: dict[tuple[int, int], FeedbackLayout] = feedback_table(PDO_SETS, node)
        self._emcy_id = cob_id(EMCY_BASE, node)
        self._heartbeat_id = cob_id(HEARTBEAT_BASE, node)
        # Acceptance filter: SYNC and this card's own drive. The other axes' traffic then never reaches
        # the card (nor, in lock-step time, wakes it), as a CAN controller's acceptance mask would do.
        listens = sorted({SYNC_ID, self._emcy_id, self._heartbeat_id, *(cob for cob, _ in self._feedback)})
        self.bus.set_filters([{"can_id": cob, "can_mask": COB_ID_MASK, "extended": False} for cob in listens])
        set_wake = getattr(self.bus, "set_wake_filters", None)  # the hil bus: see docs/architecture.md
        if set_wake is not None and not self.sync_producer:
            # SYNC does not wake a card: the drive's feedback follows SYNC at once, so it wakes once
            # per sample, with SYNC already in its queue (or at SYNC + feedback_timeout). It then reads
            # the other cards' exchange at the instant they write it: each entry keeps its sample before
            set_wake([{"can_id": cob, "can_mask": COB_ID_MASK, "extended": False} for cob in listens if cob != SYNC_ID])

    # -- control -----------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end after the current sample (thread-safe)."""
        self._stopping = True

    @property
    def stopping(self) -> bool:
        return self._stopping

    # what the drive's feedback said (kept by :attr:`feedback`)
    @property
    def statusword(self) -> int | None:
        return self.feedback.statusword

    @property
    def drive_state(self) -> State | None:
        return self.feedback.drive_state

    @property
    def position_counts(self) -> int:
        return self.feedback.position_counts

    @property
    def has_base(self) -> bool:
        return self.feedback.has_base

    @property
    def monitor_volts(self) -> float:
        return self.feedback.monitor_volts

    @property
    def controlword(self) -> int:
        return self.handshake.controlword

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
        self._publish_status(status.S_BOOT, 0)
        cmd = self._command.read()
        self.handshake.start(cmd.reset_request)
        self._algo_seen = int(cmd.algorithm_control)
        self._send_nmt_start()
        if self.node_id is not None:  # boot-up
            self.bus.send(can.Message(arbitration_id=cob_id(HEARTBEAT_BASE, self.node_id), is_extended_id=False,
                                      data=bytes([NmtState.INITIALISING])))
        if self.service is not None and self._use_thread:
            self.service.start()
        now = self.timebase.now()
        if self._producer is not None:
            self._producer.start(now)
        self.last_sync = None

    def run(self, samples: int | None = None, until: float | None = None, *, compiled: bool = True) -> CardStats:
        """Run samples until :meth:`stop`, for ``samples`` samples, or until bus time ``until``. ``compiled``:
        the steady state's samples in hil/joint_card/_loop.c where it can run (:class:`CompiledCardLoop`: the
        same frames, records and state, bit for bit; not for a count of ``samples``)."""
        self.start()
        done = 0
        self.fast = fast = CompiledCardLoop.build(self) if compiled and samples is None else None
        try:
            while not self._stopping:
                if samples is not None and done >= samples:
                    break
                if until is not None and self.timebase.now() >= until:
                    break
                if fast is not None and fast.run(until, self.loop):
                    continue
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
            self._send_controlword(SHUTDOWN)
        try:
            self._publish_status(status.S_OFF, 0)
            self._records.write_exchange(self.sample_counter & 0xFFFFFFFF, self._sync_index(self.timebase.now()),
                                         clamp32(self.feedback.position_counts), 0, status.S_OFF)
        except Exception:  # the memory may be gone (hil down removed it): nothing left to tell
            log.debug("card %d: final status not written", self.axis, exc_info=True)

    # -- bus helpers -------------------------------------------------------------------------------
    def _send_nmt_start(self) -> None:
        self.bus.send(self._nmt_start)
        self.stats.nmt_starts += 1

    def _send_command(self, code: int) -> None:
        """RPDO1: the D/A code (the prebuilt frame, new data)."""
        self._command_msg.data = bytearray(self._pack_command(code))
        self.bus.send(self._command_msg)

    def _send_controlword(self, controlword: int) -> None:
        """The controlword RPDO (event-driven: the drive applies it on receipt)."""
        self._control_msg.data = bytearray(self._control_pdo.pack(controlword))
        self.bus.send(self._control_msg)
        self.handshake.was_sent(controlword)

    def _recv_until(self, deadline: float) -> can.Message | None:
        if self._stopping:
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
            return self.feedback.take(fb, data)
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

    # -- one sample --------------------------------------------------------------------------------
    def sample(self) -> bool:
        """One sample (SYNC to heartbeat); False when SYNC did not come (status then shows CAN)."""
        sync = self._pending_sync  # the next SYNC, come while the last sample waited for its feedback
        if sync is not None:
            self._pending_sync = None
        else:
            sync = self._producer.produce() if self._producer is not None else self._consume_sync()
        if sync is None:
            self._publish_status(self._card_state(), status.F_CAN)
            return False
        t_sync = float(sync.timestamp)
        self.last_sync = t_sync
        sync_index = self._sync_index(t_sync)
        values = self._reads.read()
        self._await_feedback(t_sync)
        t0 = time.perf_counter()
        feedback = self.feedback
        fault = 0 if feedback.got_sample and feedback.has_base else self._feedback_missing()
        # the A/D: the conversion started at SYNC and sampled the input 10 us later; the drive's monitor
        # output (a zero-order hold) changed to this SYNC's value when the drive took SYNC, before that
        adc_code, saturated = self.adc.convert_volts(feedback.monitor_volts)
        if saturated or adc_code in ADC_RAILS:
            fault |= status.F_AD_RANGE
        servo_request, reset_request, mode, algo, feedforward, setpoint = self._own_command(values)
        inputs = self._inputs.build(self.sample_counter, values, feedback.position_counts,
                                    adc_code * LSB, sync_index)  # the code's volts (ConverterCode.volts)
        # the servo handshake (CiA 402): this sample's controlword from the request and the drive's state
        self.servo_active = servo = feedback.enabled
        controlword = self.handshake.command(feedback.drive_state, feedback.statusword is not None,
                                             servo_request == _SERVO_ON, reset_request)
        if feedback.faulted:
            fault |= status.F_DRIVE_ALARM
        out, cycles, fault = self._run_model(inputs, mode, algo, fault)
        # the D/A voltage: the model's command plus the host's feedforward; 0 V unless enabled
        volts = 0.0
        if servo:
            volts = out.command_volts if out is not None and self._uses_dac else 0.0
            if mode in FEEDFORWARD_MODES:
                volts += feedforward * LSB
        dac_code, saturated = self.dac.latch_volts(volts)
        if saturated:
            fault |= status.F_DA_SATURATED
        self._send_commands(controlword, dac_code)
        self._publish(setpoint, inputs, t_sync, sync_index, fault, adc_code, dac_code, cycles)
        self.last_inputs = inputs
        self.last_outputs = out
        spent = time.perf_counter() - t0
        stats = self.stats
        stats.samples += 1
        stats.compute_s += spent
        if spent > stats.compute_max_s:
            stats.compute_max_s = spent
        if self.loop is not None:
            self.loop.record(t_sync, spent)
        return True

    # -- the phases of a sample ------------------------------------------------------------------------
    def _consume_sync(self) -> can.Message | None:
        """A consumer: SYNC within ``sync_timeout``. SYNC does not wake the card: it looks for it when
        the feedback would be overdue (the next SYNC on the grid + feedback_timeout), a period later
        again while it does not come."""
        resume, self._sync_wait = self._sync_wait, None
        if resume is not None:  # the compiled loop waited for this SYNC until now
            look, give_up = resume
        else:
            base = self.timebase.now()
            give_up = base + self.sync_timeout
            if self.last_sync is None:
                look = give_up
            else:  # max(base, ...) and min(look, give_up) below, without a builtin's call per sample
                due = self.last_sync + self.period + self.feedback_timeout
                look = base if base >= due else due
        while True:
            msg = self._recv_until(look if look <= give_up else give_up)
            if msg is None:
                if self.timebase.now() >= give_up:
                    break
                look += self.period
                continue
            if msg.arbitration_id == SYNC_ID and not msg.is_extended_id and len(msg.data) <= 1:  # _is_sync
                return msg
            self._handle(msg)
        self.stats.sync_losses += 1
        return None

    def _await_feedback(self, t_sync: float) -> None:
        """This SYNC's per-sample TPDO (and the absolute position while the card has none: the drive
        sends it with the TPDOs of its first SYNC), until SYNC + feedback_timeout; other frames on the way."""
        feedback = self.feedback
        feedback.got_sample = False
        deadline = t_sync + self.feedback_timeout
        while not (feedback.got_sample and feedback.has_base):  # feedback.complete
            msg = self._recv_until(deadline)
            if msg is None:
                return
            if msg.arbitration_id == SYNC_ID and not msg.is_extended_id and not self.sync_producer:
                self._pending_sync = msg  # the next SYNC came first: this sample goes without feedback
                return
            self._handle(msg)

    def _feedback_missing(self) -> int:
        self.stats.feedback_missing += 1
        return status.F_CAN

    def _run_model(self, inputs: SampleInputs, mode: int, algo: int,
                   fault: int) -> tuple[SampleOutputs | None, int, int]:
        """The firmware model at the sample boundary: (outputs or None, declared cycles, fault bits);
        ``mode`` and ``algo``: the command block's control_mode and algorithm_control."""
        servo = self.servo_active
        run_model = servo and self.feedback.has_base and mode in RUN_MODES and algo != _ALGO_STOP
        out: SampleOutputs | None = None
        with self._lock:
            slot = self.slot
            if slot.pending is not None and slot.boundary(inputs, servo_on=servo):
                self.stats.switches += 1
            if algo != self._algo_seen:
                if algo == _ALGO_RESET_STATE and slot.active is not None:
                    slot.active.model.reset()
                self._algo_seen = algo
            active = slot.active
            if run_model and active is not None:
                model = active.model
                if not self.model_running:
                    model.reset()  # a clean start after servo-on or a mode change
                out = slot.run(inputs)
                self.model_running = True
                if self._cycles[0] is not model:  # the base class too takes the cost as fixed (its _overrun)
                    self._cycles = (model, model.cycle_cost())
                cycles = self._cycles[1]
                self._uses_dac = model.uses_dac
            else:
                slot.last_command = 0.0
                self.model_running = False
                cycles = 0
                self._uses_dac = active is not None and active.model.uses_dac
        if out is not None and out.overrun:
            fault |= status.F_OVERRUN
            self.stats.model_overruns += 1
            self.overrun_count += 1
        return out, cycles, fault

    def _send_commands(self, controlword: int | None, code: int) -> None:
        """RPDO1 (the D/A code) every sample; the controlword when it changed or is due a refresh."""
        msg = self._command_msg
        msg.data = bytearray(self._pack_command(code))  # (the prebuilt frame, new data: _send_command)
        self.bus.send(msg)
        self.stats.rpdos += 1
        if self.handshake.due(controlword):
            assert controlword is not None
            self._send_controlword(controlword)

    def _publish(self, setpoint: int, inputs: SampleInputs, t_sync: float, sync_index: int, fault: int,
                 adc_code: int, dac_code: int, cycles: int) -> None:
        """Status, exchange and log entries (``setpoint``: the command's setpoint_position); the CANopen heartbeat."""
        if self.slot.last_error != _IMAGE_OK:
            fault |= status.F_DOWNLOAD
        if self.timebase.now() - t_sync > self.period:
            fault |= status.F_OVERRUN
            self.overrun_count += 1
        self.sample_counter = counter = (self.sample_counter + 1) & 0xFFFFFFFF
        vel_counts = self.scale.velocity_to_counts(inputs.velocity)
        card_state = self._card_state()
        position_counts = self.feedback.position_counts
        # clamp32 called only beyond 32 bits (no call per sample)
        position = position_counts if INT32_MIN <= position_counts <= INT32_MAX else clamp32(position_counts)
        records = self._records
        records.write_status(card_state, fault, self.feedback.statusword, position_counts, position, counter,
                             self.overrun_count, vel_counts, adc_code, dac_code, cycles)
        records.write_exchange(counter, sync_index, position, vel_counts, card_state)
        if not records.append_log(counter, position, setpoint, vel_counts, dac_code, adc_code):
            self.stats.log_dropped += 1
        if self._heartbeat is not None and self.heartbeat_every and counter % self.heartbeat_every == 0:
            self.bus.send(self._heartbeat)

    # -- pieces --------------------------------------------------------------------------------------
    def _sync_index(self, t: float) -> int:
        """The SYNC at bus time ``t`` on the period grid, as the exchange entries count it."""
        return round(t / self.period) & 0xFFFFFFFF

    def _card_state(self) -> int:
        """The card's :class:`~hil.memory.CardState`, as its value."""
        if self.feedback.faulted:
            return status.S_FAULT
        if self.service is not None and self.service.active:
            return status.S_DOWNLOADING
        if self.slot.active is None:
            return status.S_IDLE
        return status.S_RUNNING if self.model_running else status.S_READY

    def _publish_status(self, card_state: int, fault: int) -> None:
        """The status block outside a sample (boot, a lost SYNC, shutdown): the last codes, no velocity."""
        feedback = self.feedback
        counts = feedback.position_counts
        self._records.write_status(card_state, fault, feedback.statusword, counts, clamp32(counts),
                                   self.sample_counter, self.overrun_count, 0, self.adc.code, self.dac.code, 0)
