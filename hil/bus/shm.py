"""The shared-memory side of the emulated bus: one anonymous shared file per bus (``memfd``).

The bus server creates it and hands its descriptor to each local client with the WELCOME of its
connection (SCM_RIGHTS over the Unix socket), so only connected clients can map it and nothing is
left behind when any process, the server included, is killed.

Declared once here, as ctypes structures laid over the mapping (named fields, native speed):

    BusHeader   magic, layout version, time mode, the PI lock word, the lock-step clock (now,
                quantum, running count, hold), the routing generation, frame counter, segment
                names, fault rules and the fault log
    Slot[64]    one per attached client: name, pid, timed, filters, wake filters, joined segments,
                lock-step state (blocked, wake_at, due_at), its futex word, its ring's head/tail
    rings       one receive ring per slot: RING_RECORDS records of RECORD_SIZE bytes

A record is one delivered frame: ``t`` (bus time in ns at which it is delivered), ``seq`` (global
frame number when paced; the sender's own frame number in lock-step, for the tie-break), the
identifier, flags, DLC, global segment id, the sender's slot, data length and 64 data bytes.

Who writes what (all under the bus lock except where said): the server creates the file, hands
out and frees slots; a sender writes records into the rings of the slots that accept the frame
and advances their heads; a receiver advances its own ring's tail (lock-free: only it writes it);
the lock-step clock fields change only under the lock (docs/architecture.md, "Time").
"""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import os
import struct

MAGIC = 0x48494C42  # "HILB"
VERSION = 3
MAX_SLOTS = 64
MAX_SEGMENTS = 16
MAX_FILTERS = 16
MAX_RULES = 32
FAULT_LOG = 64
NAME_SIZE = 48
RING_RECORDS = 16384  # per client: 1.5 MiB, about 1 s of a fully loaded 1 Mbit/s wire
#: one delivered frame, field by field (name, struct code); RECORD and RECORD_OFFSETS derive from it
RECORD_FIELDS = (("t", "q"), ("seq", "Q"), ("arb", "I"), ("flags", "B"), ("dlc", "B"), ("gseg", "B"),
                 ("sender", "B"), ("length", "B"), ("", "7x"), ("data", "64s"))
RECORD = struct.Struct("<" + "".join(code for _, code in RECORD_FIELDS))
RECORD_OFFSETS = {name: struct.calcsize("<" + "".join(c for _, c in RECORD_FIELDS[:i]))
                  for i, (name, _) in enumerate(RECORD_FIELDS) if name}
RECORD_SIZE = RECORD.size
DATA_SIZE = 64
RING_BYTES = RING_RECORDS * RECORD_SIZE
ACCEPT_ALL = -1  # nfilters / nwake: no filter, every frame

# time modes (the server's Mode names them)
PACED, LOCKSTEP = 0, 1
# slot states
FREE, ACTIVE = 0, 1
# record flag: this frame ends the receiver's wait (its wake filter accepts it)
WAKES = 0x80
NEVER = -1  # wake_at / due_at unset


class Filter(ctypes.Structure):
    _fields_ = [("can_id", ctypes.c_uint32), ("can_mask", ctypes.c_uint32), ("extended", ctypes.c_int32)]


class Rule(ctypes.Structure):
    """A fault rule (hil.bus.faults.FaultRule) as the senders apply it."""

    _fields_ = [
        ("active", ctypes.c_uint32),
        ("action", ctypes.c_uint32),  # index into faults.FaultAction
        ("can_id", ctypes.c_uint32),
        ("can_mask", ctypes.c_uint32),
        ("extended", ctypes.c_int32),  # -1 either
        ("count", ctypes.c_int32),
        ("delay_ns", ctypes.c_int64),
        ("sender", ctypes.c_char * NAME_SIZE),  # empty: any sender
        ("segment", ctypes.c_int32),  # global segment id; -1 every segment
    ]


class Slot(ctypes.Structure):
    _fields_ = [
        ("state", ctypes.c_uint32),
        ("generation", ctypes.c_uint32),
        ("pid", ctypes.c_int32),
        ("timed", ctypes.c_uint32),
        ("receive_own", ctypes.c_uint32),
        ("blocked", ctypes.c_uint32),  # lock-step: a timed client waiting for the clock
        ("waiting", ctypes.c_uint32),  # asleep on its futex (any client)
        ("futex", ctypes.c_uint32),  # bumped by whoever wakes it
        ("overrun", ctypes.c_uint32),
        ("busoff", ctypes.c_uint32),
        ("nfilters", ctypes.c_int32),
        ("nwake", ctypes.c_int32),
        ("tx_errors", ctypes.c_uint32),
        ("rx_errors", ctypes.c_uint32),
        ("segments", ctypes.c_uint64),  # bit g: joined global segment g
        ("wake_at", ctypes.c_int64),
        ("due_at", ctypes.c_int64),
        ("submitted", ctypes.c_uint64),
        ("delivered", ctypes.c_uint64),
        ("head", ctypes.c_uint64),
        ("tail", ctypes.c_uint64),
        ("full_since", ctypes.c_int64),  # monotonic ns a sender first found the ring full; 0 once it drained
        ("name", ctypes.c_char * NAME_SIZE),
        ("filters", Filter * MAX_FILTERS),
        ("wake", Filter * MAX_FILTERS),
    ]


class BusHeader(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("hold", ctypes.c_uint32),
        ("lock", ctypes.c_uint32),
        ("running", ctypes.c_uint32),
        ("generation", ctypes.c_uint32),  # bumped when a slot joins, leaves or changes its filters
        ("nsegments", ctypes.c_uint32),
        ("epoch_ns", ctypes.c_int64),
        ("now_ns", ctypes.c_int64),
        ("quantum_ns", ctypes.c_int64),
        ("stall_ns", ctypes.c_int64),
        ("frames", ctypes.c_uint64),
        ("nrules", ctypes.c_uint32),
        ("fault_log_next", ctypes.c_uint32),
        # lock-step: timed clients wait on clock_words[slot // 32] for bit slot % 32, so one
        # FUTEX_WAKE_BITSET wakes every client due at an instant at once (not one after the other)
        ("clock_words", ctypes.c_uint32 * 2),
        ("segment_names", (ctypes.c_char * 32) * MAX_SEGMENTS),
        ("rules", Rule * MAX_RULES),
        ("fault_log", (ctypes.c_char * 120) * FAULT_LOG),
        ("slots", Slot * MAX_SLOTS),
    ]


RINGS_OFFSET = (ctypes.sizeof(BusHeader) + mmap.PAGESIZE - 1) // mmap.PAGESIZE * mmap.PAGESIZE
FILE_SIZE = RINGS_OFFSET + MAX_SLOTS * RING_BYTES
SLOT_OFFSET = BusHeader.slots.offset
SLOT_SIZE = ctypes.sizeof(Slot)


def ring_offset(slot: int) -> int:
    return RINGS_OFFSET + slot * RING_BYTES


class Mapping:
    """The bus file mapped into this process, with its header and slots as ctypes views.

    ``Mapping(name=...)`` creates a new one (the server); ``Mapping(fd=...)`` maps the one a
    server handed over. ``fd`` stays open (the server passes it on to every client).
    """

    def __init__(self, *, name: str | None = None, fd: int | None = None) -> None:
        create = fd is None
        if create:
            fd = os.memfd_create(f"hil-bus-{name}", os.MFD_CLOEXEC)
            os.ftruncate(fd, FILE_SIZE)  # sparse: a ring's pages exist once written
        assert fd is not None
        self.fd = fd
        if os.fstat(fd).st_size != FILE_SIZE:
            raise OSError("not a hil bus file of this layout version")
        self.mm = mmap.mmap(fd, FILE_SIZE, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        self.header = BusHeader.from_buffer(self.mm)
        if not create and (self.header.magic != MAGIC or self.header.version != VERSION):
            self.close()
            raise OSError(f"not a hil bus file of layout version {VERSION}")
        self.slots = [Slot.from_buffer(self.mm, SLOT_OFFSET + i * SLOT_SIZE) for i in range(MAX_SLOTS)]
        base = ctypes.addressof(self.header)
        self.lock_address = base + BusHeader.lock.offset
        self.futex_addresses = [base + SLOT_OFFSET + i * SLOT_SIZE + Slot.futex.offset for i in range(MAX_SLOTS)]
        self.clock_word_addresses = [base + BusHeader.clock_words.offset + 4 * g for g in range(2)]

    def close(self) -> None:
        # the ctypes views export the buffer: drop them before the mapping closes
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
        self.slots = []
        self.header = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):  # a view still alive elsewhere: the mapping goes with the process
            self.mm.close()
