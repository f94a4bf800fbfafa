"""The CSA12-style servo drive on a python-can bus: :class:`ServoDrive`, the drive's process loop.

:class:`ServoDrive` is a :class:`~hil.servo_drive.node.DriveNode` with its receive loop. It opens
nothing itself (give it a python-can bus), reads frames with ``hil.bus.timebase_for(bus).recv_until(deadline)``
so the same loop runs paced and lock-step, keeps the bus's acceptance filter on what the node listens
to, and stops on :meth:`ServoDrive.stop` (thread-safe; the CLI calls it on SIGTERM).

The node (:mod:`hil.servo_drive.node`), its parameters (:mod:`hil.servo_drive.params`) and its
physics (:mod:`hil.servo_drive.amplifier`) live in modules of their own.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable

import can

from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.od import Value
from hil.canopen.protocol import COB_ID_MASK
from hil.loopstats import LoopStats
from hil.servo_drive.compiled import CompiledDriveLoop
from hil.servo_drive.link import ShaftLink
from hil.servo_drive.node import DriveNode

__all__ = ["ServoDrive"]


class ServoDrive(DriveNode):
    """A drive node on a python-can bus, with its own receive loop.

    ``ServoDrive(bus, node_id).run()`` serves until :meth:`stop`; ``step()`` runs one iteration
    (for callers with their own loop).
    """

    SLICE = 0.05  # s of bus time between checks of the stop flag

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        link: ShaftLink | None = None,
        axis: int | None = None,
        params: dict[tuple[int, int], Value] | None = None,
        timebase: Timebase | None = None,
    ) -> None:
        self.bus = bus
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self._stop = threading.Event()
        self._stopped = False  # _stop.is_set() as a plain bool for the loop (is_set is a Python call)
        # deque's append and popleft are atomic: thread-safe without a lock, and its truth test is no call
        self._calls: deque[Callable[[DriveNode], None]] = deque()
        self._filtered: tuple[tuple[int, ...], tuple[bool, ...]] | None = None
        self._filtered_generation = -1  # the node's listen_generation the filters were computed for
        super().__init__(node_id, bus.send, link, axis, params)
        self.fast: CompiledDriveLoop | None = None  # run()'s compiled loop, where it has one

    def _update_filters(self) -> None:
        """Keep the bus's acceptance filter on what this node listens to (it changes with PDO
        remapping and NMT resets); other nodes' traffic then never reaches, or wakes, the drive."""
        self._filtered_generation = self.listen_generation
        ids = self.accepted_ids() + self.link.accepted_ids()
        key = (ids, tuple(r.valid and r.synchronous for r in self.rpdos))  # a changed transmission type too
        if key != self._filtered:
            self._filtered = key
            self.bus.set_filters([{"can_id": i, "can_mask": COB_ID_MASK} for i in ids])
            set_wake = getattr(self.bus, "set_wake_filters", None)  # the hil bus: see docs/architecture.md
            if set_wake is not None:
                # a synchronous RPDO is applied at the next SYNC and the shaft state comes with SYNC:
                # neither needs to wake the drive before then
                later = {r.cob_id for r in self.rpdos if r.valid and r.synchronous} | set(self.link.accepted_ids())
                set_wake([{"can_id": i, "can_mask": COB_ID_MASK} for i in ids if i not in later])

    def call_soon(self, fn: Callable[[DriveNode], None]) -> None:
        """Run ``fn(drive)`` in the drive's loop (thread-safe; e.g. ``lambda d: d.inject(alarm)``)."""
        self._calls.append(fn)

    def stop(self) -> None:
        self._stop.set()
        self._stopped = True

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def step(self, on_wake: Callable[[], None] | None = None,
             on_sample: Callable[[float], None] | None = None) -> None:
        """One iteration. ``on_wake()`` when frames arrived; ``on_sample(t)`` after a SYNC stamped ``t``
        was processed (hil.loopstats measures the loop between the two)."""
        self._step(None, on_wake, on_sample)

    def _step(self, now: float | None, on_wake: Callable[[], None] | None,
              on_sample: Callable[[float], None] | None) -> float:
        """:meth:`step` from ``now`` (None: read the clock); returns the bus time its wait ended at. In
        :meth:`run` that is the next step's ``now``: lock-step, the clock stands still while the drive
        works; paced, it is earlier by the step's work, which only shortens the stop-flag slice (a
        deadline already past is a wait of 0 either way)."""
        tb = self.timebase
        if not self.started:
            self.start(tb.now())
            now = None
        if now is None:
            now = tb.now()
        deadline = now + self.SLICE
        due = self.next_deadline()
        if due is not None and due < deadline:
            deadline = due if due > now else now
        if self._filtered_generation != self.listen_generation:
            self._update_filters()
        msg = tb.recv_until(deadline)
        now = tb.now()
        if on_wake is not None and msg is not None:
            on_wake()
        syncs = self.counters.syncs
        calls = self._calls
        while calls:
            self._now = now
            calls.popleft()(self)
        frames: list[can.Message] = []  # the CANopen frames of this wake, in arrival order
        if msg is not None:
            # Everything that arrived with it: the plant's shaft state and SYNC come at the same instant,
            # and the shaft must be latched before SYNC samples it (else TPDO k carries state k-1), so
            # link frames are taken as they come and the CANopen frames handled after them all.
            link = self.link
            segment = link.segment
            recv = self.bus.recv
            while msg is not None:
                if segment is not None and msg.channel == segment:  # link.offer(msg), inline
                    link.accept(msg)
                else:
                    frames.append(msg)
                msg = recv(timeout=0)
            handle = self.handle
            for frame in frames:
                handle(frame, now)
        self.poll(now)
        if on_sample is not None and self.counters.syncs != syncs:
            # one sample per SYNC taken; two in one batch means the first was taken late, not missed
            sync_cob = self._sync_cob
            for m in frames:
                if m.arbitration_id == sync_cob:
                    on_sample(float(m.timestamp))
        return now

    def run(self, duration: float | None = None, on_wake: Callable[[], None] | None = None,
            on_sample: Callable[[float], None] | None = None, *, loop: LoopStats | None = None,
            compiled: bool = True) -> None:
        """Serve until :meth:`stop` (or ``duration`` seconds of bus time); the hooks as in :meth:`step`, or
        ``loop``'s. ``compiled``: the steady state's steps in hil/servo_drive/_loop.c where it can run
        (:class:`~hil.servo_drive.compiled.CompiledDriveLoop`: the same frames and state, bit for bit)."""
        if loop is not None:
            on_wake, on_sample = loop.begin, loop.end
        tb = self.timebase
        end = None if duration is None else tb.now() + duration
        late_after = loop.late_after if loop is not None else math.inf
        self.fast = fast = CompiledDriveLoop.build(self, late_after) if compiled else None
        now = None
        while not self._stopped and (end is None or tb.now() < end):
            if fast is not None and self.started and fast.run(end, on_sample, loop):
                now = None
                continue
            now = self._step(now, on_wake, on_sample)
