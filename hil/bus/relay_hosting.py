"""The bus server's relay transport (every frame through the server process): frames in, the
global order, delivery to the subscribers, the bit-timing model's wire arbitration and the
lock-step clock of relay clients.

:class:`RelayHosting` is mixed into :class:`hil.bus.server.BusServer` beside
:class:`~hil.bus.ring_hosting.RingHosting`; with the ring transport it carries only the relay (TCP)
clients' frames to each other and, through the gateway slot, to the rings.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from hil.bus import wire
from hil.bus.faults import FaultAction, FaultRules
from hil.bus.modes import TimeMode
from hil.bus.ring import RingPort
from hil.bus.ring_hosting import Client
from hil.bus.timing import TimingModel, priority
from hil.bus.wire import ERROR_FRAME, ERROR_FRAME_ID, EXTENDED, HEADER, OWN, REMOTE, Kind
from hil.errors import ProtocolError


@dataclass(order=True)
class Scheduled:
    """A frame on its way: ordered by delivery time, then arbitration, then sender."""

    time: int
    prio: tuple[int, int, int, int]
    sender_name: str
    sender_seq: int
    flags: int = field(compare=False)
    dlc: int = field(compare=False)
    segment: int = field(compare=False)
    arbitration_id: int = field(compare=False)
    data: bytes = field(compare=False)
    sender: int = field(compare=False)



class RelayHosting:
    """The relay-transport part of the bus server (``self`` is the :class:`BusServer`)."""

    # what it uses of the server (declared here for the type checker)
    mode: TimeMode
    now_ns: int
    quantum_ns: int
    seq: int
    _read_time: int
    hold: bool
    timing: TimingModel
    faults: FaultRules
    gateway: RingPort | None
    clients: dict[int, Client]
    subscribers: dict[int, list[tuple[Client, int]]]
    scheduled: list[Scheduled]
    pending: list[Scheduled]
    wire_free_at: int
    busy_ns: int
    running: set[int]
    dirty: dict[int, Client]

    if TYPE_CHECKING:
        def clock_ns(self) -> int: ...
        def _send(self, client: Client, packet: bytes) -> None: ...

    # ------------------------------------------------------------------ frames in
    def _on_frame(self, client: Client, flags: int, dlc: int, seg: int, arb: int, data: bytes) -> None:
        if not client.ready:
            raise ProtocolError("FRAME before HELLO")
        if seg >= len(client.segments):
            raise ProtocolError(f"frame for segment {seg}, the client joined {len(client.segments)}")
        if arb >= (1 << 29 if flags & EXTENDED else 1 << 11) and not flags & ERROR_FRAME:
            raise ProtocolError(f"arbitration id 0x{arb:X} out of range")
        client.submitted += 1
        if self.gateway is not None:  # a relay client of a ring bus: to the other relay clients and the rings
            gseg = client.segments[seg]
            self._deliver(client.cid, flags, dlc, gseg, arb, data, self.clock_ns())
            self.gateway.send(gseg, arb, flags, dlc, data)
            return
        if client.busoff:
            self.faults.note(f"{client.name} is bus-off: frame 0x{arb:X} not sent")
            return
        gseg = client.segments[seg]
        now = self.now_ns if self.mode == TimeMode.LOCKSTEP else self._read_time
        delay_ns = 0
        if self.faults.rules:
            action = self.faults.match(arb, bool(flags & EXTENDED), client.name, gseg)
            if action is not None:
                kind, delay_ns = action
                if kind == FaultAction.DROP:
                    return
                if kind == FaultAction.ERROR:
                    client.tx_errors += 8
                    if client.tx_errors > 255:
                        client.busoff = True
                        self.faults.note(f"{client.name} went bus-off (transmit error counter {client.tx_errors})")
                    flags, dlc, arb, data = ERROR_FRAME | EXTENDED, 8, ERROR_FRAME_ID, bytes(8)
        immediate = self.mode == TimeMode.PACED and not self.timing.enabled and not delay_ns
        if immediate:
            self._deliver(client.cid, flags, dlc, gseg, arb, data, now)
            return
        latency = self.quantum_ns if self.mode == TimeMode.LOCKSTEP and not self.timing.enabled else 0
        prio = priority(arb, bool(flags & EXTENDED), bool(flags & REMOTE))
        item = Scheduled(now + delay_ns + latency, prio, client.name, client.submitted,
                         flags, dlc, gseg, arb, data, client.cid)
        if self.timing.enabled:
            self.pending.append(item)
        else:
            heapq.heappush(self.scheduled, item)

    def _deliver_error_to(self, client: Client) -> None:
        self.seq += 1
        packet = HEADER.pack(wire.FRAME, ERROR_FRAME | EXTENDED, 8, 0, ERROR_FRAME_ID, self.clock_ns(),
                             self.seq, 8) + bytes(8)
        self._send(client, packet)

    # ------------------------------------------------------------------ frames out
    def _deliver(self, sender: int, flags: int, dlc: int, gseg: int, arb: int, data: bytes, t: int) -> None:
        self.seq += 1
        extended = bool(flags & EXTENDED)
        tail = HEADER.pack(wire.FRAME, flags, dlc, 0, arb, t, self.seq, len(data)) + data
        for client, local in self.subscribers.get(gseg, ()):
            if client.cid == sender:
                if not client.receive_own:
                    continue
                packet = HEADER.pack(wire.FRAME, flags | OWN, dlc, local, arb, t, self.seq, len(data)) + data
            elif client.filters is not None and not client.accepts(arb, extended):
                continue
            elif local:
                packet = HEADER.pack(wire.FRAME, flags, dlc, local, arb, t, self.seq, len(data)) + data
            else:
                packet = tail
            client.outbuf += packet
            self.dirty[client.cid] = client
            client.delivered += 1
            if client.timed:
                client.blocked = False
                self.running.add(client.cid)

    def _next_event_ns(self) -> int | None:
        times = []
        if self.scheduled:
            times.append(self.scheduled[0].time)
        if self.pending:
            times.append(max(self.wire_free_at, min(p.time for p in self.pending)))
        return min(times) if times else None

    def _start_transmissions(self, now: int) -> None:
        """With a bit rate: when the wire is free, the lowest ID among ready frames wins it."""
        while self.pending and self.wire_free_at <= now:
            ready = [p for p in self.pending if p.time <= now]
            if not ready:
                return
            winner = min(ready, key=lambda p: (p.prio, p.sender_name, p.sender_seq))
            self.pending.remove(winner)
            start = max(now, self.wire_free_at)
            duration = self.timing.duration_ns(wire.decode_frame(winner.flags, winner.dlc, winner.arbitration_id, 0,
                                                                 winner.data, None))
            self.busy_ns += duration
            self.wire_free_at = start + duration
            winner.time = self.wire_free_at
            heapq.heappush(self.scheduled, winner)

    def _deliver_due(self, now: int) -> None:
        while self.scheduled and self.scheduled[0].time <= now:
            item = heapq.heappop(self.scheduled)
            self._deliver(item.sender, item.flags, item.dlc, item.segment, item.arbitration_id, item.data, item.time)

    def _run_paced(self) -> None:
        now = self.clock_ns()
        for _ in range(1000):
            if self.timing.enabled:
                self._start_transmissions(now)
            before = self.seq
            self._deliver_due(now)
            if self.seq == before:
                break

    # ------------------------------------------------------------------ lock-step
    def _can_advance(self) -> bool:
        return not self.hold and not self.running

    def _has_work(self) -> bool:
        return bool(self.scheduled or self.pending) or any(
            c.wake_at is not None for c in self.clients.values() if c.timed and c.ready)

    def _advance(self) -> bool:
        """Move the clock to the next event and run it; False when there is nothing to do."""
        if self.timing.enabled:
            self._start_transmissions(self.now_ns)
        candidates = [c.wake_at for c in self.clients.values() if c.timed and c.ready and c.wake_at is not None]
        nxt = self._next_event_ns()
        if nxt is not None:
            candidates.append(nxt)
        if not candidates:
            return False
        now = self.now_ns = max(self.now_ns, min(candidates))
        self._deliver_due(now)  # wakes the timed clients that receive a frame
        for client in self.clients.values():
            if client.timed and client.ready and client.wake_at is not None and client.wake_at <= now:
                client.blocked = False
                self.running.add(client.cid)
        tick = wire.encode_control(Kind.TICK, time_ns=now)
        for cid in self.running:
            client = self.clients[cid]
            client.wake_at = None
            self._send(client, tick)
        return not self.running
