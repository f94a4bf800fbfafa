"""The bus server's side of the ring transport (hil/bus/ring.py): the bus file, the slots, the gateway.

:class:`RingHosting` is mixed into :class:`hil.bus.server.BusServer`: it creates the bus file, hands
out and frees client slots (repairing the lock a killed client held), arms fault rules in the
file, answers ``info`` from it and, while relay (TCP) clients are attached, runs the gateway slot
through which they and the rings see each other. :class:`Client` is the server's record of one
connection, which both transports use.
"""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from hil import futex
from hil.bus import shm
from hil.bus.faults import FaultAction, FaultRule
from hil.bus.modes import TimeMode
from hil.bus.ring import RingPort
from hil.bus.shared_bus import SharedBus, store_filters
from hil.bus.wire import OWN
from hil.errors import ConfigError, ProtocolError

log = logging.getLogger("hil.bus")


@dataclass
class Client:
    cid: int
    sock: socket.socket
    name: str = "?"
    ready: bool = False  # HELLO received
    segments: list[int] = field(default_factory=list)  # global segment id per local index
    timed: bool = False
    receive_own: bool = False
    filters: list[tuple[int, int, bool | None]] | None = None
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    partial: int = 0  # bytes at the head of outbuf that finish a packet already partly sent
    want_write: bool = False
    blocked: bool = True
    wake_at: int | None = None
    stalled_since: float | None = None
    submitted: int = 0
    delivered: int = 0
    busoff: bool = False
    overrun_at: float | None = None  # disconnected as overrun: only its ERROR packet is still to go out
    tx_errors: int = 0
    rx_errors: int = 0
    slot: int | None = None  # ring transport: its slot in the bus file
    tcp: bool = False
    holds_clock: bool = False  # a session that keeps the lock-step clock between its runs (the host)
    pid: int | None = None  # the peer process (SO_PEERCRED), for a Unix-socket client

    def accepts(self, arbitration_id: int, extended: bool) -> bool:
        if self.filters is None:
            return True
        for can_id, can_mask, ext in self.filters:
            if ext is not None and ext != extended:
                continue
            if (arbitration_id ^ can_id) & can_mask == 0:
                return True
        return False


class RingHosting:
    """The ring-transport part of the bus server (``self`` is the :class:`BusServer`)."""

    # what it uses of the server (declared here for the type checker)
    name: str
    mode: TimeMode
    hold: bool
    epoch_ns: int
    quantum_ns: int
    stall_timeout: float
    seq: int
    transport: str
    shared: SharedBus | None
    gateway: RingPort | None
    clients: dict[int, Client]
    segment_ids: dict[str, int]

    if TYPE_CHECKING:
        def clock_ns(self) -> int: ...
        def stalled_s(self, client: Client) -> float: ...
        def _deliver(self, sender: int, flags: int, dlc: int, gseg: int, arb: int, data: bytes, t: int) -> None: ...

    def _create_shared(self) -> None:
        mapping = shm.Mapping(name=self.name)
        h = mapping.header
        h.magic, h.version = shm.MAGIC, shm.VERSION
        h.mode = shm.LOCKSTEP if self.mode == TimeMode.LOCKSTEP else shm.PACED
        h.hold = int(self.hold)
        h.epoch_ns = self.epoch_ns
        h.quantum_ns = self.quantum_ns
        h.stall_ns = round(self.stall_timeout * 1e9)
        self.shared = SharedBus(mapping, on_owner_died=self._repair_lock)

    def _attach_slot(self, client: Client) -> int:
        shared = self.shared
        assert shared is not None
        with shared.locked():
            for index, slot in enumerate(shared.slots):  # noqa: B007 - the loop finds the index
                if slot.state == shm.FREE:
                    break
            else:
                raise ProtocolError(f"bus {self.name} has no free slot (at most {shm.MAX_SLOTS} local clients)")
            slot.generation += 1
            slot.pid = 0
            slot.timed = int(client.timed)
            slot.receive_own = int(client.receive_own)
            slot.blocked = slot.waiting = slot.overrun = slot.busoff = 0
            slot.tx_errors = slot.rx_errors = 0
            slot.nfilters = store_filters(slot.filters, client.filters)
            slot.nwake = shm.ACCEPT_ALL
            slot.segments = sum(1 << g for g in client.segments)
            slot.wake_at = slot.due_at = shm.NEVER
            slot.submitted = slot.delivered = 0
            slot.head = slot.tail = 0
            slot.name = client.name.encode()[: shm.NAME_SIZE - 1]
            slot.state = shm.ACTIVE
            if client.timed:
                shared.header.running += 1  # it runs at the current instant until it first waits
            shared.header.generation += 1
        return index

    def _free_slot(self, client: Client) -> None:
        shared = self.shared
        if shared is None or client.slot is None:
            return
        index, client.slot = client.slot, None
        self._repair_lock()
        with shared.locked():
            slot = shared.slots[index]
            if slot.timed and not slot.blocked:
                shared.header.running -= 1
            slot.timed = 0
            slot.state = shm.FREE
            shared.header.generation += 1
            if self.mode == TimeMode.LOCKSTEP:
                shared.advance()

    def _repair_lock(self) -> None:
        """A client killed while holding the bus lock leaves its thread id in the word: free it."""
        if self.shared is None:
            return
        header = self.shared.header
        owner = futex.owner(header.lock)
        if owner and not futex.thread_alive(owner):
            log.warning("bus %s: the bus lock's owner (thread %d) died holding it; released", self.name, owner)
            header.lock = 0
        elif owner:
            time.sleep(0.0005)  # exiting: the kernel reports it dead a moment later

    def _shared_info(self) -> dict[str, Any]:
        shared = self.shared
        assert shared is not None
        header = shared.header
        clients = []
        for c in self.clients.values():
            if not c.ready:
                continue
            entry = {"id": c.cid, "name": c.name, "timed": c.timed, "submitted": c.submitted,
                     "delivered": c.delivered, "busoff": c.busoff, "tx_errors": c.tx_errors,
                     "rx_errors": c.rx_errors, "transport": "ring" if c.slot is not None else "relay",
                     "segments": [n for n, g in self.segment_ids.items() if g in c.segments]}
            entry["stalled_s"] = self.stalled_s(c)
            entry["pid"] = c.pid
            if c.slot is not None:
                slot = shared.slots[c.slot]
                entry.update(submitted=int(slot.submitted), delivered=int(slot.delivered),
                             busoff=bool(slot.busoff), tx_errors=int(slot.tx_errors), queued=int(slot.head - slot.tail),
                             overrun=bool(slot.overrun))
            clients.append(entry)
        names = {g: n for n, g in self.segment_ids.items()}
        rules = [_describe_rule(r, names) for r in header.rules if r.active]
        return {"name": self.name, "mode": self.mode, "transport": self.transport, "now_ns": self.clock_ns(),
                "frames": int(header.frames) + self.seq, "hold": bool(header.hold), "bitrate": None,
                "data_bitrate": None, "load": None, "faults": rules, "injected": shared.fault_log()[-50:],
                "clients": clients}

    def _arm_shared(self, rule: FaultRule) -> None:
        shared = self.shared
        assert shared is not None
        with shared.locked():
            for r in shared.header.rules:
                if not r.active:
                    break
            else:
                raise ConfigError(f"at most {shm.MAX_RULES} fault rules armed at once")
            r.action = list(FaultAction).index(rule.action)
            r.can_id, r.can_mask = rule.can_id & 0x1FFFFFFF, rule.can_mask & 0x1FFFFFFF
            r.extended = -1 if rule.extended is None else int(rule.extended)
            r.count = rule.count
            r.delay_ns = round(rule.delay * 1e9)
            r.sender = (rule.sender or "").encode()[: shm.NAME_SIZE - 1]
            r.segment = rule.segment_id
            r.active = 1
            shared.header.nrules = sum(1 for x in shared.header.rules if x.active)
            shared.note_fault(f"armed: {rule.describe()}")

    def _ensure_gateway(self, segments: list[int]) -> None:
        """The server's own slot, through which relay (TCP) clients and the rings see each other."""
        shared = self.shared
        assert shared is not None
        bits = sum(1 << g for g in segments)
        if self.gateway is None:
            gateway = Client(0, socket.socket(socket.AF_UNIX), name=f"gateway-{self.name}", segments=sorted(
                set(segments)))
            gateway.sock.close()
            index = self._attach_slot(gateway)
            names = {g: n for n, g in self.segment_ids.items()}
            self.gateway = RingPort(shared, index, names, timed=False, alive=lambda: None)
            self._gateway_client = gateway
            return
        with shared.locked():
            slot = shared.slots[self.gateway.index]
            if slot.segments | bits != slot.segments:
                slot.segments |= bits
                shared.header.generation += 1
        self.gateway.segment_names.update({g: n for n, g in self.segment_ids.items()})

    def _drop_gateway_if_unused(self) -> None:
        if self.gateway is None or any(c.slot is None and c.ready for c in self.clients.values()):
            return
        gateway, self.gateway = self.gateway, None
        self._gateway_client.slot = gateway.index
        self._free_slot(self._gateway_client)

    def _pump_gateway(self) -> None:
        gateway = self.gateway
        if gateway is None:
            return
        for _ in range(10_000):
            try:
                rec = gateway.take()
            except Exception as exc:  # an overrun of the gateway: the relay clients lose the rings' frames
                log.warning("bus %s: gateway: %s", self.name, exc)
                return
            if rec is None:
                return
            t, _seq, arb, flags, dlc, gseg, _sender, length, data = rec
            self._deliver(-1, flags & 0x7F & ~OWN, dlc, gseg, arb, data[:length], t)



def _describe_rule(rule: Any, segment_names: dict[int, str]) -> str:
    action = list(FaultAction)[rule.action]
    return FaultRule(action, can_id=rule.can_id, can_mask=rule.can_mask,
                     extended=None if rule.extended < 0 else bool(rule.extended), count=rule.count,
                     delay=rule.delay_ns / 1e9, sender=rule.sender.decode() or None,
                     segment=None if rule.segment < 0 else segment_names.get(rule.segment, str(rule.segment)),
                     segment_id=rule.segment).describe()
