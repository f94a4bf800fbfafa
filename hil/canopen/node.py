"""A generic CANopen slave (CiA 301): NMT, heartbeat, boot-up, SYNC, EMCY, SDO server, PDOs.

:class:`CanopenSlave` is the seam: its public methods :meth:`~CanopenSlave.handle` (one received
frame), :meth:`~CanopenSlave.poll` (timers) and :meth:`~CanopenSlave.next_deadline` check, count
and dispatch; a device profile subclasses it and overrides the private hooks ``_on_sync``,
``_on_rpdo``, ``_on_write``, ``_on_reset_application``, ``_on_nmt`` and the two supervision
reactions ``_on_rpdo_timeout`` (an RPDO's deadline monitoring, 0x1400+n sub 5) and
``_on_heartbeat_timeout`` (the heartbeat consumer, 0x1016). Nothing a peer sends makes
``handle`` raise: bad frames are counted (:class:`NodeCounters`) and answered with the protocol's
error (an SDO abort, an EMCY 0x8210 for a PDO of the wrong length). The PDO parameter rules an SDO
write must pass are :mod:`hil.canopen.pdo_rules`.

The node never blocks and has no clock of its own: every call carries ``now`` (seconds on the bus
clock), so the same node runs in paced wall-clock mode and in the emulated bus's lock-step mode.

The per-frame path is lean: PDO channels are compiled when their parameters change (a ``struct``
layout, the store keys, a TPDO's reusable frame, the lists of synchronous and event-driven
channels); NMT states and function codes are compared as module globals and plain ints. ``send``
must not keep the frame it is given: a TPDO goes out in the same :class:`can.Message` every time
(python-can buses serialise or copy a frame before ``send`` returns; a collector copies it).
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

import can

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.od import Entry, ObjectDictionary, ObjectStore, Value
from hil.canopen.pdo import (
    ACYCLIC_SYNCHRONOUS,
    COB_ID_INVALID,
    EVENT_MANUFACTURER,
    EVENT_PROFILE,
    INHIBIT_UNIT,
    MAX_BITS,
    MAX_FD_BITS,
    PDO_COUNT,
    Direction,
    PdoChannel,
    fd_length,
    pdo_number,
    pdo_sets_for,
)
from hil.canopen.pdo_rules import check_pdo_write
from hil.canopen.protocol import (
    COB_ID_MASK,
    EMCY_BASE,
    NMT_ALL_NODES,
    NODE_ID_MAX,
    NODE_ID_MIN,
    CommObject,
    EmcyCode,
    ErrorRegister,
    FunctionCode,
    NmtCommand,
    NmtState,
)
from hil.canopen.sdo import IDLE as SDO_IDLE
from hil.canopen.sdo import SdoServer
from hil.canopen.supervision import CONSUMER_HEARTBEAT, HEARTBEAT_COB, HeartbeatConsumer

# re-exported: declared in hil.canopen.protocol
__all__ = ["EMCY_BASE", "EmcyCode", "ErrorRegister", "FunctionCode", "NmtCommand", "NmtState"]

log = logging.getLogger(__name__)

EMCY_LAYOUT = struct.Struct("<HB5s")  # error code, error register, manufacturer-specific bytes
TIME_EPS = 1e-7  # s: a timer is due this close to its instant (bus clocks count whole nanoseconds)


# Communication objects the base class reads (declared by the node type's dictionary).
ERROR_REGISTER = int(CommObject.ERROR_REGISTER)
COB_ID_SYNC = int(CommObject.COB_ID_SYNC)
COB_ID_EMCY = int(CommObject.COB_ID_EMCY)
HEARTBEAT_TIME = int(CommObject.HEARTBEAT_TIME)
COMMUNICATION_RANGE = range(0x1000, 0x2000)
# per-frame comparisons against module globals and plain ints (an Enum class attribute costs a lookup
# through the metaclass, an IntEnum comparison a Python-level call)
NMT_COB = int(FunctionCode.NMT)
OPERATIONAL, STOPPED, INITIALISING = NmtState.OPERATIONAL, NmtState.STOPPED, NmtState.INITIALISING
CLASSICAL_BYTES = MAX_BITS // 8


@dataclass
class NodeCounters:
    frames: int = 0
    bad_frames: int = 0  # malformed NMT/SYNC, PDOs of the wrong length, remote/extended frames for us
    pdo_length_errors: int = 0
    rpdos: int = 0
    tpdos: int = 0
    syncs: int = 0
    emcys: int = 0
    send_failures: int = 0
    internal_errors: int = 0


class CanopenSlave:
    """A CANopen slave over an :class:`ObjectDictionary`; frames out through ``send``."""

    def __init__(
        self,
        od: ObjectDictionary,
        node_id: int,
        send: Callable[[can.Message], None],
        overrides: dict[tuple[int, int], Value] | None = None,
    ) -> None:
        if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
            raise ValueError(f"node id must be {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id}")
        self.od = od
        self.node_id = node_id
        self._send = send
        self.store = ObjectStore(od, node_id)
        self.overrides = dict(overrides or {})  # configured values that replace defaults on every reset
        self.pdo_sets = pdo_sets_for(od)  # alternative default PDO sets of the node type, if any
        self.max_pdo_bits = MAX_BITS
        self._apply_overrides(None)
        self.sdo = SdoServer(self)
        self.counters = NodeCounters()
        self.nmt = NmtState.INITIALISING
        self.rpdos = [PdoChannel(Direction.RX, n) for n in range(1, PDO_COUNT + 1)]
        self.tpdos = [PdoChannel(Direction.TX, n) for n in range(1, PDO_COUNT + 1)]
        self._rpdo_by_cob: dict[int, PdoChannel] = {}
        self._sync_rpdos: list[PdoChannel] = []  # valid RPDOs of types 0..240 (their data waits for SYNC)
        self._sync_tpdos: list[PdoChannel] = []  # valid TPDOs of types 0..240
        self._event_tpdos: list[PdoChannel] = []  # valid TPDOs of type 254/255
        self._watched_rpdos: list[PdoChannel] = []  # valid RPDOs with deadline monitoring (event timer)
        self.heartbeat_consumer = HeartbeatConsumer()  # 0x1016
        #: bumped whenever accepted_ids() or an RPDO's transmission type may have changed (acceptance filters)
        self.listen_generation = 0
        self._next_heartbeat: float | None = None
        self._sync_cob = FunctionCode.SYNC.value
        self._accepted: tuple[int, ...] | None = None  # accepted_ids(), recomputed when a COB-ID changes
        self._sdo_rx = FunctionCode.SDO_RX + node_id
        self._sdo_tx = FunctionCode.SDO_TX + node_id
        self._now = 0.0
        self.started = False

    # --- public ----------------------------------------------------------------------------------
    def start(self, now: float) -> None:
        """Power on: initialise the application and communication, send the boot-up frame."""
        self._now = now
        self._reset(application=True, now=now)
        self.started = True

    def handle(self, msg: can.Message, now: float) -> None:
        """Process one received frame. Never raises for anything a peer can send."""
        self._now = now
        self.counters.frames += 1
        try:
            self._dispatch(msg, now)
            if self._event_tpdos and self.nmt is OPERATIONAL:
                self._service_events(now)
        except Exception:  # the emulator must survive its own bugs too; they are counted and logged
            self.counters.internal_errors += 1
            log.exception("node %d: internal error on frame %s", self.node_id, msg)

    def poll(self, now: float) -> None:
        """Run the timers due at ``now`` (heartbeat, SDO timeout, event-timer TPDOs, hooks)."""
        self._now = now
        try:
            if self._next_heartbeat is not None and now >= self._next_heartbeat:
                self._send_heartbeat()
                period = self.store.get_int(HEARTBEAT_TIME) / 1000.0
                if period > 0:
                    self._next_heartbeat += period
                    if self._next_heartbeat <= now:  # fell behind: skip, never a burst
                        self._next_heartbeat = now + period
                else:
                    self._next_heartbeat = None
            # an idle SDO server has nothing to send and no timer (SdoServer.poll and .deadline)
            if self.sdo.state is not SDO_IDLE and (response := self.sdo.poll(now)) is not None:
                self._transmit(self._sdo_tx, response)
            # supervision: RPDO deadlines (OPERATIONAL) and consumed heartbeats; each reaction runs once
            # per loss, the next frame arms the timer again
            if self.nmt is OPERATIONAL:
                for rpdo in self._watched_rpdos:
                    if now + TIME_EPS >= rpdo.deadline:
                        rpdo.deadline = math.inf
                        self._on_rpdo_timeout(rpdo, now)
            if self.heartbeat_consumer.table:
                for node in self.heartbeat_consumer.expired(now, TIME_EPS):
                    self._on_heartbeat_timeout(node, now)
            self._on_poll(now)
            if self._event_tpdos and self.nmt is OPERATIONAL:
                self._service_events(now)
        except Exception:
            self.counters.internal_errors += 1
            log.exception("node %d: internal error in poll", self.node_id)

    def accepted_ids(self) -> tuple[int, ...]:
        """The 11-bit COB-IDs this node listens to (NMT, SYNC, its SDO and valid RPDOs), for the
        bus's acceptance filter: like a real controller's, it keeps other nodes' traffic away (and,
        in lock-step time, does not wake the node for it)."""
        if self._accepted is None:
            self._accepted = tuple(sorted({FunctionCode.NMT.value, self._sync_cob, self._sdo_rx, *self._rpdo_by_cob,
                                           *self.heartbeat_consumer.table}))
        return self._accepted

    def next_deadline(self) -> float | None:
        """The earliest time :meth:`poll` has something to do, None if nothing is scheduled."""
        # called before every wait: plain comparisons, no min()/max() and no tuple built
        due = self._next_heartbeat
        if self.sdo.state is not SDO_IDLE and (c := self.sdo.deadline) is not None and (due is None or c < due):
            due = c
        c = self._hook_deadline()
        if c is not None and (due is None or c < due):
            due = c
        if self.heartbeat_consumer.table and (c := self.heartbeat_consumer.deadline()) is not None and (
                due is None or c < due):
            due = c
        if self.nmt is OPERATIONAL:
            for rpdo in self._watched_rpdos:
                if rpdo.deadline != math.inf and (due is None or rpdo.deadline < due):
                    due = rpdo.deadline
            for tpdo in self._event_tpdos:
                if tpdo.pending:
                    c = tpdo.inhibit_until
                elif tpdo.event_timer and tpdo.next_event != math.inf:
                    c = tpdo.next_event if tpdo.next_event >= tpdo.inhibit_until else tpdo.inhibit_until  # the later
                else:
                    continue
                if due is None or c < due:
                    due = c
        return due

    def emcy(self, code: int, manufacturer: bytes = b"") -> None:
        """Send one EMCY frame: ``code``, the current error register, up to 5 manufacturer bytes."""
        if self.nmt is NmtState.STOPPED:
            return
        cob = self.store.get_int(COB_ID_EMCY)
        if cob & COB_ID_INVALID:
            return
        data = EMCY_LAYOUT.pack(code, self.store.get_int(ERROR_REGISTER), manufacturer[:5].ljust(5, b"\x00"))
        self.counters.emcys += 1
        self._transmit(cob & COB_ID_MASK, data)

    # --- SDO object access (the SdoServer's ObjectAccess) ----------------------------------------
    def sdo_read(self, index: int, subindex: int) -> bytes:
        entry = self.od.entry(index, subindex)
        if not entry.access.readable:
            raise SdoAbort(AbortCode.WRITE_ONLY, f"0x{index:04X}:{subindex:02X} is write-only")
        value = self._on_read(entry)
        return entry.encode(value)

    def sdo_check_write(self, index: int, subindex: int) -> None:
        entry = self.od.entry(index, subindex)
        if not entry.access.writable:
            raise SdoAbort(AbortCode.READ_ONLY, f"0x{index:04X}:{subindex:02X} is read-only")

    def sdo_size(self, index: int, subindex: int) -> int | None:
        return self.od.entry(index, subindex).dtype.size

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        self.sdo_check_write(index, subindex)
        entry = self.od.entry(index, subindex)
        self.write(entry, entry.decode(data))

    def write(self, entry: Entry, value: Value) -> None:
        """Write one value as an SDO download would (checks, PDO rules, the subclass hook)."""
        entry.check(value)
        if entry.index == CONSUMER_HEARTBEAT and entry.subindex:
            assert isinstance(value, int)
            self.heartbeat_consumer.check_write(self.od, self.store, entry, value)
        which = pdo_number(entry.index)
        if which is not None:
            self._check_pdo_write(entry, value, *which)
        value = self._on_write(entry, value)
        self.store[entry.key] = value
        if which is not None:
            self._compile_pdo(which[0], which[2])
        if entry.index == HEARTBEAT_TIME:
            period = int(value) / 1000.0
            self._next_heartbeat = self._now + period if period > 0 else None
        elif entry.index == COB_ID_SYNC:
            self._sync_cob = int(value) & COB_ID_MASK
            self._accepted = None
            self.listen_generation += 1
        elif entry.index == CONSUMER_HEARTBEAT and entry.subindex:
            self._compile_consumers()

    # --- hooks for the device profile ------------------------------------------------------------
    def _on_sync(self, now: float) -> None:
        """Every SYNC, after the latched synchronous RPDOs were applied, before TPDOs go out."""

    def _on_rpdo(self, pdo: PdoChannel, now: float) -> None:
        """After an RPDO's values were stored (on SYNC for synchronous RPDOs)."""

    def _on_write(self, entry: Entry, value: Value) -> Value:
        """Before an SDO or RPDO value is stored: the value to store; raise SdoAbort to refuse it."""
        return value

    def _on_read(self, entry: Entry) -> Value:
        """The value an SDO upload returns (default: the stored one)."""
        return self.store[entry.key]

    def _on_reset_application(self) -> None:
        """After NMT reset node restored the application objects."""

    def _on_nmt(self, old: NmtState, new: NmtState) -> None:
        """After the NMT state changed."""

    def _on_poll(self, now: float) -> None:
        """On every poll (timers of the profile)."""

    def _on_rpdo_timeout(self, pdo: PdoChannel, now: float) -> None:
        """An RPDO's deadline passed (0x1400+n sub 5): no RPDO within its event time since the last one."""
        log.info("node %d: %s deadline missed", self.node_id, pdo.name)

    def _on_heartbeat_timeout(self, node_id: int, now: float) -> None:
        """A consumed heartbeat (0x1016) did not come within its consumer time: the heartbeat event,
        EMCY 0x8130 with the communication bit of 0x1001 (CiA 301), the lost node in byte 3."""
        log.info("node %d: heartbeat of node %d lost", self.node_id, node_id)
        register = self.store.get_int(ERROR_REGISTER) | ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION
        self.store[(ERROR_REGISTER, 0)] = register
        self.emcy(EmcyCode.HEARTBEAT, bytes([node_id]))

    def _on_heartbeat_resumed(self, node_id: int, now: float) -> None:
        """A lost heartbeat came again: the communication bit cleared, the error reset EMCY (0x0000)."""
        register = self.store.get_int(ERROR_REGISTER) & ~ErrorRegister.COMMUNICATION
        if register == ErrorRegister.GENERIC:
            register = 0
        self.store[(ERROR_REGISTER, 0)] = register
        self.emcy(EmcyCode.NO_ERROR)

    def _hook_deadline(self) -> float | None:
        return None

    # --- internals -------------------------------------------------------------------------------
    def _transmit(self, cob_id: int, data: bytes, fd: bool = False) -> None:
        """Send a new frame (the occasional ones: NMT error control, SDO, EMCY)."""
        self._send_frame(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, is_fd=fd,
                                     bitrate_switch=fd))

    def _send_frame(self, msg: can.Message) -> None:
        try:
            self._send(msg)
        except can.CanError as exc:
            self.counters.send_failures += 1
            log.warning("node %d: send 0x%03X failed: %s", self.node_id, msg.arbitration_id, exc)

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            return
        cob = msg.arbitration_id
        if msg.is_extended_id:
            return  # not CANopen (CiA 301 uses 11-bit identifiers); not ours
        data = bytes(msg.data)
        if cob == NMT_COB:
            self._handle_nmt(msg, data, now)
            return
        nmt = self.nmt
        if nmt is INITIALISING:
            return
        consumer = self.heartbeat_consumer.table
        if consumer and cob in consumer:
            if len(data) == 1 and not msg.is_remote_frame and self.heartbeat_consumer.received(cob, now):
                self._on_heartbeat_resumed(cob - HEARTBEAT_COB, now)
            return
        if cob == self._sync_cob:
            # SYNC clocks the application in every state; PDOs only move in OPERATIONAL
            if msg.is_remote_frame or len(data) > 1:
                self.counters.bad_frames += 1
                return
            self._handle_sync(now)
            return
        if nmt is STOPPED:
            return
        if cob == self._sdo_rx:
            if msg.is_remote_frame:
                self.counters.bad_frames += 1
                return
            response = self.sdo.handle(data, now)
            if response is not None:
                self._transmit(self._sdo_tx, response)
            return
        rpdo = self._rpdo_by_cob.get(cob)
        if rpdo is not None and nmt is OPERATIONAL:
            self._handle_rpdo(rpdo, msg, data, now)

    def _handle_nmt(self, msg: can.Message, data: bytes, now: float) -> None:
        if len(data) != 2 or msg.is_remote_frame:
            self.counters.bad_frames += 1
            return
        command, target = data
        if target not in (NMT_ALL_NODES, self.node_id):
            return
        try:
            cmd = NmtCommand(command)
        except ValueError:
            self.counters.bad_frames += 1
            return
        if cmd is NmtCommand.RESET_NODE:
            self._reset(application=True, now=now)
        elif cmd is NmtCommand.RESET_COMMUNICATION:
            self._reset(application=False, now=now)
        elif cmd is NmtCommand.START:
            self._set_nmt(NmtState.OPERATIONAL)
        elif cmd is NmtCommand.STOP:
            self._set_nmt(NmtState.STOPPED)
        else:
            self._set_nmt(NmtState.PRE_OPERATIONAL)

    def _set_nmt(self, state: NmtState) -> None:
        old, self.nmt = self.nmt, state
        if old is not state:
            for rpdo in self.rpdos:
                rpdo.deadline = math.inf  # deadline monitoring runs in OPERATIONAL only, armed by an RPDO
            for tpdo in self.tpdos:
                tpdo.last_sent = None
                # type 255 goes out on entering OPERATIONAL; type 254 (data sampled at SYNC) at the first SYNC
                tpdo.next_event = math.inf if tpdo.trans_type == EVENT_MANUFACTURER else self._now
                tpdo.inhibit_until = 0.0
                tpdo.pending = False
            self._on_nmt(old, state)

    def _reset(self, application: bool, now: float) -> None:
        """NMT reset node (application=True) or reset communication, then boot-up."""
        old = self.nmt
        self.nmt = NmtState.INITIALISING
        if application:
            self.store.reset()
            self._apply_overrides(None)
            self._apply_pdo_set()
            self._on_reset_application()
        else:
            self.store.reset(COMMUNICATION_RANGE)
            self._apply_overrides(COMMUNICATION_RANGE)
            self._apply_pdo_set()
        self.sdo.reset()
        self._compile_consumers()
        self._sync_cob = self.store.get_int(COB_ID_SYNC) & COB_ID_MASK
        self._accepted = None
        self.listen_generation += 1
        for direction in Direction:
            for n in range(1, PDO_COUNT + 1):
                self._compile_pdo(direction, n)
        self._transmit(FunctionCode.HEARTBEAT + self.node_id, b"\x00")  # boot-up
        period = self.store.get_int(HEARTBEAT_TIME) / 1000.0
        self._next_heartbeat = now + period if period > 0 else None
        self.nmt = NmtState.PRE_OPERATIONAL
        self._on_nmt(old, self.nmt)

    def _apply_overrides(self, indices: range | None) -> None:
        for key, value in self.overrides.items():
            if indices is None or key[0] in indices:
                self.store[key] = value

    def _apply_pdo_set(self) -> None:
        """Install the default PDO set the selector object chooses (configured values still win)."""
        if self.pdo_sets is None:
            return
        chosen = self.pdo_sets.for_value(self.store.get_int(*self.pdo_sets.selector))
        self.max_pdo_bits = MAX_FD_BITS if chosen.fd else MAX_BITS
        if chosen is self.pdo_sets.sets[self.pdo_sets.default]:
            return
        for key, value in chosen.store_values(self.od, self.node_id).items():
            self.store[key] = value
        self._apply_overrides(COMMUNICATION_RANGE)

    def _compile_consumers(self) -> None:
        if self.heartbeat_consumer.compile(self.od, self.store):
            self._accepted = None
            self.listen_generation += 1

    def _send_heartbeat(self) -> None:
        self._transmit(FunctionCode.HEARTBEAT + self.node_id, bytes([self.nmt.value]))

    def _handle_sync(self, now: float) -> None:
        self.counters.syncs += 1
        operational = self.nmt is OPERATIONAL
        if operational:
            for rpdo in self._sync_rpdos:
                if rpdo.latched is not None:
                    values, rpdo.latched = rpdo.latched, None
                    self._apply_rpdo(rpdo, values, now)
        self._on_sync(now)
        if operational:
            store = self.store.values
            for tpdo in self._sync_tpdos:
                if tpdo.trans_type == ACYCLIC_SYNCHRONOUS:
                    data = tpdo.pack_values(store)
                    if data != tpdo.last_sent:
                        self._send_tpdo(tpdo, data)
                else:
                    tpdo.sync_count += 1
                    if tpdo.sync_count >= tpdo.trans_type:
                        tpdo.sync_count = 0
                        self._send_tpdo(tpdo)
            for tpdo in self._event_tpdos:
                if tpdo.next_event == math.inf:
                    tpdo.next_event = now  # the first type-254 TPDO: with this SYNC's data
            # event-driven TPDOs are served by handle() after this frame

    def _service_events(self, now: float) -> None:
        """Send the event-driven TPDOs that are due: changed data (type 255) or an elapsed event
        timer, each no sooner than its inhibit time after its last transmission."""
        values = self.store.values
        for tpdo in self._event_tpdos:
            data = None
            due = False
            if tpdo.trans_type == EVENT_PROFILE:
                mapped = tpdo.mapped_values(values)
                seen = tpdo.seen
                if seen is None or seen[1] is not tpdo.last_sent or seen[0] != mapped:
                    data = tpdo.pack_values(values)
                    due = data != tpdo.last_sent
                    if tpdo.exact:  # unchanged, it keeps the very bytes last sent (the identity tested above)
                        tpdo.seen = (mapped, data if due or tpdo.last_sent is None else tpdo.last_sent)
            if not due and tpdo.event_timer and now + TIME_EPS >= tpdo.next_event:
                due = True
            if not due and not tpdo.pending:
                continue
            if now + TIME_EPS < tpdo.inhibit_until:
                tpdo.pending = True  # sent when the inhibit time ends
                continue
            tpdo.pending = False
            self._send_tpdo(tpdo, data)

    def _send_tpdo(self, tpdo: PdoChannel, data: bytes | None = None) -> None:
        if data is None:
            data = tpdo.pack_values(self.store.values)
        tpdo.last_sent = data
        now = self._now
        if tpdo.event_timer:
            tpdo.next_event = now + tpdo.event_timer / 1000.0
        if tpdo.inhibit_time:
            tpdo.inhibit_until = now + tpdo.inhibit_time * INHIBIT_UNIT
        self.counters.tpdos += 1
        frame = tpdo.frame
        assert frame is not None  # compiled for every valid TPDO
        frame.data[:tpdo.nbytes] = data  # the layout's size; an FD frame's padding stays zero
        try:  # _send_frame, inline: every SYNC
            self._send(frame)
        except can.CanError as exc:
            self.counters.send_failures += 1
            log.warning("node %d: send 0x%03X failed: %s", self.node_id, frame.arbitration_id, exc)

    def _handle_rpdo(self, rpdo: PdoChannel, msg: can.Message, data: bytes, now: float) -> None:
        if msg.is_remote_frame:
            self.counters.bad_frames += 1
            return
        size = rpdo.nbytes
        length = len(data)
        if msg.is_fd and size > CLASSICAL_BYTES and length == fd_length(size):
            data = data[:size]  # FD padding
            length = size
        if length != size:
            self.counters.bad_frames += 1
            self.counters.pdo_length_errors += 1
            code = EmcyCode.PDO_LENGTH if length < size else EmcyCode.PDO_LENGTH_EXCEEDED
            self.emcy(code, bytes([rpdo.number, length]))
            return
        self.counters.rpdos += 1
        if rpdo.event_s:
            rpdo.deadline = now + rpdo.event_s  # deadline monitoring: the next one is due by then
        values = rpdo.layout.unpack(data)
        if rpdo.on_sync:
            rpdo.latched = values
        else:
            self._apply_rpdo(rpdo, values, now)

    def _apply_rpdo(self, rpdo: PdoChannel, values: tuple[int | float, ...], now: float) -> None:
        store = self.store.values
        on_write = self._on_write
        for entry, value in zip(rpdo.entries, values, strict=True):
            try:
                store[entry.key] = on_write(entry, value)
            except SdoAbort as exc:
                log.debug("node %d: %s value refused: %s", self.node_id, rpdo.name, exc)
        self._on_rpdo(rpdo, now)

    # --- PDO parameter rules (CiA 301 §7.4.8 procedure) ------------------------------------------
    def _channel(self, direction: Direction, number: int) -> PdoChannel:
        return (self.rpdos if direction is Direction.RX else self.tpdos)[number - 1]

    def _check_pdo_write(self, entry: Entry, value: Value, direction: Direction, is_map: bool, number: int) -> None:
        check_pdo_write(self.od, self.store, self._channel(direction, number), self.max_pdo_bits,
                        self.nmt is NmtState.OPERATIONAL, entry, value, is_map)

    def _compile_pdo(self, direction: Direction, number: int) -> None:
        channel = self._channel(direction, number)
        channel.compile(self.store, self.od)
        channel.next_event = self._now
        if direction is Direction.RX:
            self._rpdo_by_cob = {c.cob_id: c for c in self.rpdos if c.valid}
            self._sync_rpdos = [c for c in self.rpdos if c.valid and c.synchronous]
            self._watched_rpdos = [c for c in self.rpdos if c.valid and c.event_s]
            self._accepted = None
            self.listen_generation += 1
        else:
            self._sync_tpdos = [c for c in self.tpdos if c.valid and c.synchronous]
            self._event_tpdos = [c for c in self.tpdos if c.valid and c.event_driven]
