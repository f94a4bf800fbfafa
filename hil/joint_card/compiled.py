"""The card's steady state in hil/joint_card/_loop.c: :class:`CompiledCardLoop` runs JointCard's samples there.

Where it holds, a lock-step card spends its samples in C: a SYNC consumer on its own ring-transport bus, the
drive enabled, the servo on and the model running (no image waiting for the boundary, no download, an ideal
A/D). :meth:`CompiledCardLoop.run` checks that before each batch, sets the loop's constants and state from the
Python objects (the places of every field from the memory's declarations, the feedback layouts from the
drive's PDO declarations), runs up to 256 samples and copies the state back. The model's own step stays Python
(the loop calls ``FirmwareSlot.run`` under the card's lock with the sample's
:class:`~firmware_models.SampleInputs`), except the PID's (firmware_models/pid.py), which has a compiled twin
in the loop: its gains and state come from the model and go back to it after each batch. A sample that is not
the steady state's is handed back where the Python path resumes it exactly (``JointCard._sync_wait`` before
SYNC, ``JointCard._pending_sync`` after), its frames untouched. The frames, records and instants are the
Python path's, bit for bit (tests/card/test_card_compiled.py runs both on one bus)."""

from __future__ import annotations

import itertools
import logging
import struct
from typing import TYPE_CHECKING, Any

from firmware_models import SampleInputs, SampleOutputs
from firmware_models.pid import PidModel
from hil import compiled, futex
from hil.bus import wire
from hil.bus.client import HilBus
from hil.bus.shm import NEVER, WAKES
from hil.canopen.protocol import _STATE_PATTERNS, NmtState, State, state_of
from hil.joint_card import codes as card_module
from hil.joint_card import feedback as fb_module
from hil.joint_card import handshake as hs_module
from hil.joint_card import status
from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB, V_MAX, V_MIN
from hil.joint_card.scaling import RAD_S_PER_RPM
from hil.loopstats import LoopStats, record_rows
from hil.memory.records import RecordView, RecordWriter

if TYPE_CHECKING:
    from hil.joint_card.card import JointCard

log = logging.getLogger(__name__)

#: hil/joint_card/_loop.c (None: not built, or HIL_PURE_PYTHON)
_loop = compiled.load("hil.joint_card._loop")

INTEGER_FORMATS = "bBhHiIqQ"
#: the command block's fields the loop reads (JointCard.sample's OWN_COMMAND and the setpoints of every axis)
OWN_FIELDS = {"own_servo": "servo_request", "own_reset": "reset_request", "own_mode": "control_mode",
              "own_algo": "algorithm_control", "own_feedforward": "feedforward", "own_setpoint": "setpoint_position"}
EXCHANGE_READS = {"x_sync": "sync_index", "x_prev_pos": "previous_position", "x_prev_vel": "previous_velocity",
                  "x_pos": "position", "x_vel": "velocity"}
STATUS_FIELDS = {"s_card_state": "card_state", "s_fault": "fault_bits", "s_drive_state": "drive_state",
                 "s_position": "position", "s_velocity": "velocity", "s_dac": "dac_code", "s_adc": "adc_code",
                 "s_encoder": "encoder_count", "s_cycles": "cycles_used", "s_counter": "sample_counter",
                 "s_overruns": "overrun_count", "s_heartbeat": "heartbeat"}
EXCHANGE_FIELDS = {"e_counter": "sample_counter", "e_sync": "sync_index", "e_pos": "position", "e_vel": "velocity",
                   "e_prev_pos": "previous_position", "e_prev_vel": "previous_velocity", "e_card_state": "card_state"}
LOG_FIELDS = {"l_index": "index", "l_counter": "sample_counter", "l_pos": "position",
              "l_setpoint": "setpoint_position", "l_vel": "velocity", "l_dac": "dac_code", "l_adc": "adc_code"}


def _field(spec: Any, name: str) -> tuple[int, int, bool]:
    """(offset, size, signed) of an integer field of a memory block."""
    f = spec.field(name)
    if f.fmt not in INTEGER_FORMATS:
        raise TypeError(f"{spec.name}.{name}: the compiled card reads it as an integer, it is {f.fmt!r}")
    return f.offset, f.size, f.fmt.islower()


def _body(writer: RecordWriter) -> bytes:
    """A writer's record as its next store would write it, seq and CRC left for the loop."""
    return writer._pack(0, *writer.values) + bytes(4)


def _pdo_fields(layout: Any) -> list[tuple[int, int, bool]]:
    """(offset, size, signed) of each entry of a PDO layout."""
    out, offset = [], 0
    for entry in layout.entries:
        fmt = entry.dtype.fmt or ""
        size = struct.calcsize("<" + fmt)
        out.append((offset, size, fmt.islower()))
        offset += size
    return out


class CompiledCardLoop:
    """Runs a :class:`~hil.joint_card.card.JointCard`'s steady-state samples in ``_loop.CardLoop``."""

    def __init__(self, card: JointCard, port: Any, can_gseg: int) -> None:
        assert _loop is not None
        self.card = card
        self.port = port
        self.can_gseg = can_gseg
        reads = card._reads
        group = reads._group
        views: tuple[RecordView, ...] = group._views
        self.loop = c = _loop.CardLoop(base=port.shared.base, index=port.index, tid=futex.thread_id(), never=NEVER,
                                       memory=group._mm, card=card, slot=card.slot,
                                       service=card.service, lock=card._lock, inputs_type=SampleInputs)
        self._done = (_loop.R_BATCH, _loop.R_UNTIL)
        c.wakes_flag = WAKES
        c.reject_flags = wire.EXTENDED | wire.REMOTE | wire.ERROR_FRAME
        c.can_gseg = can_gseg
        # the reads: every axis's command block, then the other cards' exchange entries (SampleReads' order)
        c.reads([(v._a, v._b - v._a) for v in views])
        axes = card.mem.axes
        c.axes, c.index, c.axis = axes, card.index, card.axis
        command = views[card.index]._spec
        for member, name in OWN_FIELDS.items():
            c.field(member, 0, _field(command, name))
        c.own_record = card.index
        c.array("sp_record", list(range(axes)))
        for n in range(axes):
            c.field("sp_pos", n, _field(views[n]._spec, "setpoint_position"))
            c.field("sp_vel", n, _field(views[n]._spec, "setpoint_velocity"))
        c.n_others = len(reads.exchanges)
        c.array("other_axis", [n for n, _ in reads.exchanges])
        c.array("other_record", [axes + k for k in range(len(reads.exchanges))])
        for k, _ in enumerate(reads.exchanges):
            spec = views[axes + k]._spec
            for member, name in EXCHANGE_READS.items():
                c.field(member, k, _field(spec, name))
        c.array("per_unit", list(card._inputs._per_unit))
        # the writes
        records = card._records
        for member, name in STATUS_FIELDS.items():
            c.field(member, 0, _field(records.status._spec, name))
        c.field("s_seq", 0, _field(records.status._spec, "seq"))
        for member, name in EXCHANGE_FIELDS.items():
            c.field(member, 0, _field(records.exchange._spec, name))
        appender = records.log
        entry = appender._slots[0]
        for member, name in LOG_FIELDS.items():
            c.field(member, 0, _field(entry._spec, name))
        c.field("c_head", 0, _field(appender._card._spec, "head"))
        c.field("c_overruns", 0, _field(appender._card._spec, "overruns"))
        host: RecordView = appender._host_side
        c.field("h_tail", 0, _field(host._spec, "tail"))
        c.record("host", host._a, host._b - host._a, bytes(host._b - host._a))
        c.log_capacity = appender.capacity
        # the feedback layouts and the drive's states
        for k, ((cob, length), layout) in enumerate(card._feedback.items()):
            fields = _pdo_fields(layout.layout)
            at = [None if i == fb_module.NOT_MAPPED else fields[i]
                  for i in (layout.statusword, layout.position, layout.counter, layout.monitor)]
            c.layout(k, cob, length, layout.per_sample, *at)
        c.states([(mask, pattern, (1 if state is State.OPERATION_ENABLED else 0)
                   | (2 if state in fb_module.FAULT_STATES else 0)) for state, mask, pattern in _STATE_PATTERNS])
        # constants
        scale = card.scale
        c.period, c.feedback_timeout, c.sync_timeout = card.period, card.feedback_timeout, card.sync_timeout
        c.lsb, c.adc_low, c.v_max, c.code_min, c.code_max = LSB, V_MIN - LSB, V_MAX, CODE_MIN, CODE_MAX
        c.monitor_v_per_rpm, c.rad_s_per_rpm, c.ratio = scale.monitor_v_per_rpm, RAD_S_PER_RPM, scale.ratio
        c.counter_modulus, c.counter_half = fb_module.COUNTER_MODULUS, fb_module.COUNTER_HALF
        c.counter_plausible = fb_module.COUNTER_PLAUSIBLE
        c.sync_cob, c.servo_on, c.algo_stop = card_module.SYNC_ID, card_module._SERVO_ON, card_module._ALGO_STOP
        c.mode_mask = sum(1 << m for m in card_module.RUN_MODES)
        c.feedforward_mask = sum(1 << m for m in card_module.FEEDFORWARD_MODES)
        c.controlword_on = hs_module._WORDS[State.OPERATION_ENABLED][1]
        c.refresh_samples = card.handshake.refresh_samples
        c.heartbeat_every = card.heartbeat_every
        c.has_heartbeat = card._heartbeat is not None
        c.heartbeat_byte = NmtState.OPERATIONAL.value
        c.f_can, c.f_ad_range, c.f_overrun = status.F_CAN, status.F_AD_RANGE, status.F_OVERRUN
        c.f_da_saturated, c.f_download, c.s_running = status.F_DA_SATURATED, status.F_DOWNLOAD, status.S_RUNNING
        c.s_downloading = status.S_DOWNLOADING
        self._routes = [(_loop.K_COMMAND, card._command_msg), (_loop.K_CONTROL, card._control_msg)]
        if card._heartbeat is not None:
            self._routes.append((_loop.K_HEARTBEAT, card._heartbeat))
        self.last_obstacle: str | None = "not run yet"  # why the last batch did not run (None: it ran)
        self.samples = 0  # samples run in the loop
        self.handed = 0  # samples handed back to the Python path

    @classmethod
    def build(cls, card: JointCard) -> CompiledCardLoop | None:
        """The compiled loop for ``card``, or None where only the Python path runs."""
        bus = card.bus
        if _loop is None or not isinstance(bus, HilBus) or card.timebase is not bus or card.sync_producer:
            return None
        port, can_gseg = bus.loop_port(), bus.segment_id(None)
        if port is None or can_gseg is None:
            return None
        if not card.adc._ideal or card.mem.axes > _loop.MAX_AXES:
            return None
        if card._command_pdo.layout.format != "<h" or card._control_pdo.layout.format != "<H":
            return None  # the frames the loop packs: the D/A code and the controlword, 16 bits each
        writers = (card._records.status, card._records.exchange, card._records.log._card, card._records.log._slots[0])
        if any(w._wake or len(_body(w)) > _loop.MAX_BODY for w in writers):
            return None
        slots = card._records.log._slots
        strides = {b._a - a._a for a, b in itertools.pairwise(slots)}
        if len(strides) > 1:
            return None
        try:
            return cls(card, port, can_gseg)
        except TypeError as exc:  # a field the loop reads as an integer is not one
            log.info("card %d: no compiled loop: %s", card.axis, exc)
            return None

    def obstacle(self) -> str | None:
        """Why the card is not in the state the loop runs (None: it is; checked before each batch)."""
        card = self.card
        slot = card.slot
        if not card._started or card._stopping or card.last_sync is None or card._pending_sync is not None:
            return "not started, stopping, or a SYNC to take"
        if not card.model_running or slot.active is None or slot.pending is not None:
            return "the model not running, or an image to switch in"
        if card._cycles[0] is not slot.active.model or not card.feedback.enabled or card.handshake._reset_pending:
            return "a new model, the drive not enabled, or a reset to send"
        if card.service is not None and card.service.active:
            return "a download"
        return None

    def run(self, until: float | None, loop: LoopStats | None) -> bool:
        """Samples in the loop; False when the next sample is the Python path's to run."""
        assert _loop is not None
        obstacle = self.obstacle()
        port, c, card = self.port, self.loop, self.card
        got = port.hand_to_loop([(self.can_gseg, msg.arbitration_id, False) for _, msg in self._routes]) \
            if obstacle is None else None
        if obstacle is None and got is None:
            obstacle = "frames queued for the Python path"
        if obstacle != self.last_obstacle:
            self.last_obstacle = obstacle
            log.debug("card %d: %s", card.axis, obstacle or "compiled samples")
        if got is None:
            return False
        targets, generation = got
        for (kind, msg), frame_targets in zip(self._routes, targets, strict=True):
            c.route(kind, frame_targets, msg.arbitration_id, wire.frame_flags(msg))
        self._to_loop()
        try:
            reason = c.run(until, port._alive, generation)
        finally:
            self._from_loop(targets, generation)
        self.samples += record_rows(c.rows(), loop, None)
        if reason in (_loop.R_BEFORE_SYNC, _loop.R_BLOCK):
            card._sync_wait = (c.resume_look, c.resume_give_up)
        elif reason == _loop.R_AFTER_SYNC:
            card._pending_sync = port.message(c.sync_record())
        elif reason == _loop.R_SYNC_LOST:
            card.stats.sync_losses += 1
            card._publish_status(card._card_state(), status.F_CAN)
        if reason not in self._done and reason != _loop.R_STOPPED:
            self.handed += 1
            log.debug("card %d: a sample handed back at _loop.c:%d", card.axis, c.why_line)
        return reason in self._done

    def _to_loop(self) -> None:
        card, c = self.card, self.loop
        records, appender = card._records, card._records.log
        slot = card.slot
        if records._shown is None or slot.active is not records._shown[0] or slot.last_error != records._shown[1]:
            records._show_slot()
        c.record("status", records.status._a, records.status._b - records.status._a, _body(records.status))
        c.record("exchange", records.exchange._a, records.exchange._b - records.exchange._a, _body(records.exchange))
        card_side = appender._card
        c.record("log_card", card_side._a, card_side._b - card_side._a, _body(card_side))
        entry = appender._slots[0]
        stride = appender._slots[1]._a - entry._a if appender.capacity > 1 else 0
        c.record("log", entry._a, entry._b - entry._a, _body(entry), stride)
        c.log_head, c.log_overruns, c.log_tail = appender.head, appender.overruns, appender._tail
        c.held_ns = self.port.now_ns()
        assert card.last_sync is not None and slot.active is not None
        c.last_sync, c.last_sync_set = card.last_sync, True
        c.algo_seen, c.reset_seen = card._algo_seen, card.handshake._reset_seen
        model = slot.active.model
        c.uses_dac, c.cycles = model.uses_dac, card._cycles[1]
        c.twin = type(model) is PidModel and model.uses_dac  # the model's compiled twin runs it
        if isinstance(model, PidModel) and c.twin:
            c.pid_kp, c.pid_kd, c.pid_ki_t, c.pid_ilim, c.pid_umax = (model._kp, model._kd, model._ki_t, model._ilim,
                                                                       model._umax)
            c.pid_integral, c.pid_overrun = model.integral, model._overrun
            c.pid_samples, c.pid_overruns, c.last_command = model.samples, model.overruns, slot.last_command
        c.download_error = int(slot.last_error) != card_module._IMAGE_OK
        c.late_after = card.loop.late_after if card.loop is not None else float("inf")
        f = card.feedback
        c.statusword, c.has_statusword = f.statusword or 0, f.statusword is not None
        c.enabled, c.faulted, c.position_counts, c.has_base = f.enabled, f.faulted, f.position_counts, f.has_base
        c.counter, c.has_counter = f.counter or 0, f.counter is not None
        c.got_sample, c.monitor_volts = f.got_sample, f.monitor_volts
        prev = card._inputs._prev_sp_vel
        c.has_prev_sp = prev is not None
        if prev is not None:
            c.array("prev_sp_vel", list(prev))
        h = card.handshake
        c.cw_sent, c.cw_has_sent, c.cw_age = h.sent or 0, h.sent is not None, h.age
        c.adc_code, c.dac_code = card.adc.code, card.dac.code
        c.sample_counter, c.overrun_count = card.sample_counter, card.overrun_count
        s = card.stats
        c.samples, c.rpdos, c.log_dropped, c.model_overruns = s.samples, s.rpdos, s.log_dropped, s.model_overruns
        c.compute_s, c.compute_max_s = s.compute_s, s.compute_max_s

    def _from_loop(self, targets: list[Any], generation: int) -> None:
        card, c, port = self.card, self.loop, self.port
        port.resume(c.held_ns)
        routes = {kind: (msg, frame_targets) for (kind, msg), frame_targets in zip(self._routes, targets, strict=True)}
        outbox = []
        for kind, data in c.take_outbox():
            msg, frame_targets = routes[kind]
            outbox.append((frame_targets, self.can_gseg, msg.arbitration_id, wire.frame_flags(msg), len(data), data))
        due, later = c.held()
        port.take_back(outbox, generation, due, later)
        ran = c.samples != card.stats.samples
        records, appender = card._records, card._records.log
        for writer, name in ((records.status, "status"), (records.exchange, "exchange"),
                             (appender._card, "log_card")):
            writer.values[:] = list(writer._spec.body.unpack(c.body(name)[:-4])[1:])
        appender.head, appender.overruns, appender._tail = c.log_head, c.log_overruns, c.log_tail
        if c.twin:
            model = card.slot.active.model if card.slot.active is not None else None
            assert isinstance(model, PidModel)
            model.integral, model.samples, model.overruns = c.pid_integral, c.pid_samples, c.pid_overruns
            card.slot.last_command = c.last_command
        if ran:
            inputs, outputs = c.take_last()
            if isinstance(outputs, tuple):  # the twin's: built here as PidModel._step and step build them
                u, saturated, error, integral = outputs
                outputs = SampleOutputs(u, u, saturated, diagnostics={"error": error, "integral": integral})
                if c.pid_overrun:
                    outputs.overrun = True
            card.last_inputs, card.last_outputs = inputs, outputs
            entry = appender._slots[0]  # the one values list of every slot: the last entry's, as Python leaves it
            appender.values[:] = list(entry._spec.body.unpack(c.body("log")[:-4])[1:])
        f = card.feedback
        f.statusword = c.statusword if c.has_statusword else None
        if f.statusword is not None:
            f.drive_state = state_of(f.statusword)
            f.enabled = f.drive_state is State.OPERATION_ENABLED
            f.faulted = f.drive_state in fb_module.FAULT_STATES
        f.position_counts, f.has_base = c.position_counts, bool(c.has_base)
        f.counter = c.counter if c.has_counter else None
        f.got_sample, f.monitor_volts = bool(c.got_sample), c.monitor_volts
        card.last_sync = c.last_sync
        if ran:
            card._inputs._prev_sp_vel = tuple(c.array("prev_sp_vel")[: card.mem.axes])
            h = card.handshake
            h.controlword = c.controlword_on
            h._state, h._words = State.OPERATION_ENABLED, hs_module._WORDS[State.OPERATION_ENABLED]
        h = card.handshake
        h.sent = c.cw_sent if c.cw_has_sent else None
        h.age = c.cw_age
        card.adc.code, card.dac.code = c.adc_code, c.dac_code
        card.sample_counter, card.overrun_count = c.sample_counter, c.overrun_count
        s = card.stats
        s.samples, s.rpdos, s.log_dropped, s.model_overruns = c.samples, c.rpdos, c.log_dropped, c.model_overruns
        s.compute_s, s.compute_max_s = c.compute_s, c.compute_max_s


__all__ = ["CompiledCardLoop"]
