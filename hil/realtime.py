"""Real-time scheduling of one node process in paced mode, and a precise absolute sleep.

    from hil.realtime import Role, apply_realtime, sleep_until
    status = apply_realtime(Role.DRIVE)     # SCHED_FIFO 50, timer slack 1 ns, mlockall; or one warning line
    sleep_until(t_ns)                       # clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME): no spinning

**Why.** A 1 kHz Python loop under the default scheduler wakes milliseconds late on a loaded
machine (measured here: p99 2.9 ms beside three CPU hogs); under SCHED_FIFO with 1 ns timer slack
the same loop held p99 31 us and missed no sample. This is what the field does: ros2_control runs
its controller manager at SCHED_FIFO 50.

**Priorities** (:data:`PRIORITY`, SCHED_FIFO 1..99; higher runs first). They follow the order in
which one sample's work must happen, so that when the CPUs are contended the piece that others wait
for runs first:

* ``sync`` 60: the time reference. It does almost nothing (one frame per period), so running it
  above everything costs the others nothing, and a SYNC sent late shifts every node's sample.
* ``drive`` 50: the drives answer SYNC with their TPDOs, which the cards wait for (the field's
  value for a control loop, ros2_control's 50).
* ``card`` 49: computes the command from the drive's feedback; its deadline is the next SYNC.
* ``plant`` 48: sends the shaft state at the boundary and then integrates for the rest of the
  period; it has almost a whole period of slack.
* ``bus`` 45: the emulated wire. On the ring transport (the default) frames do not pass through it
  (senders write into the receivers' rings); on the relay transport every frame does, but it only
  relays: it wakes when a node has sent, so below the nodes it still runs as soon as that node blocks.
* ``host`` 40: commands and logging at (k + 1/2) T; a late host delays nothing the others need.

Processes above 50 are rare on a desktop (threaded IRQs run at 50; ours stay close to them, not
at 99 where the kernel's own watchdogs live).

**Safety.** A real-time process here never spins: it sleeps on its timer (:func:`sleep_until`) or
on a wake-up (a frame, a futex). The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``,
950000 of every 1000000 us by default) stays on: a runaway RT loop then leaves 5 % of each CPU to
everyone else, so a bug cannot freeze the machine. This module never changes it, and refuses
SCHED_FIFO when it finds throttling switched off (``-1``).

**CPU idle.** Each real-time process also asks the kernel's PM QoS for a CPU wake-up latency of 0 us
(``/dev/cpu_dma_latency``, held open for the process's life, as cyclictest does): an idle CPU then
polls in the kernel's idle loop instead of halting, so a timer or a futex wake-up does not first pay
the exit from a sleep state. Measured here (a Firecracker guest, its halt-polling off): a bare 1 kHz
SCHED_FIFO loop woke 63-77 us late at the median without it, 23-29 us with it. The request ends with
the process (the kernel drops it when the file closes). It costs power on bare metal, and the idle
vCPUs of a virtual machine show as busy to its host; ``--no-realtime``, ``HIL_REALTIME=0`` or
``HIL_CPU_IDLE=sleep`` leave it. Where the file cannot be opened (it is root's), the summary says so and
nothing else changes. The launcher holds the same request while a system runs, lock-step too
(``[supervise] cpu_idle``, hil.host.launcher): there the clock moves on a chain of wake-ups.

**When.** Only in paced mode (:func:`apply_for_bus`): in lock-step time there is no deadline, and
real-time priority would only let a system that runs flat out starve the machine. ``HIL_REALTIME=0``
(or ``off``/``no``/``false``) or a node's ``--no-realtime`` turns it off.

**The collector.** Both modes first move what the process allocated at start-up (the modules of
numpy, scipy, construct, the object dictionary: ~56 k objects) out of the cyclic collector's view
(:func:`settle_heap`): a full collection would otherwise walk all of it at some random sample
(15-270 ms here, the machine quiet or loaded) -- a missed deadline in paced time, wasted CPU in
lock-step. Young objects are still collected as usual.

**Not permitted** (EPERM: no CAP_SYS_NICE and RLIMIT_RTPRIO below the priority, or a container
without an RT budget): one warning line naming what failed, then best effort: timer slack 1 ns and
mlockall still apply on their own when they can. ``mlockall(MCL_FUTURE)`` is skipped when
RLIMIT_MEMLOCK is finite and the process lacks CAP_IPC_LOCK: every later allocation beyond the limit
would then fail, which is worse than page faults.
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import gc
import logging
import os
import resource
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from hil.bus.modes import TimeMode

log = logging.getLogger("hil.realtime")

ENV = "HIL_REALTIME"  # "0", "off", "no", "false": do not apply
OFF_VALUES = frozenset({"0", "off", "no", "false"})


class Role(Enum):
    """The timed processes of a system, by the job they do in a sample."""

    SYNC = "sync"
    DRIVE = "drive"
    CARD = "card"
    PLANT = "plant"
    BUS = "bus"
    HOST = "host"


#: SCHED_FIFO priority per role (see the module docstring for the order).
PRIORITY: dict[Role, int] = {
    Role.SYNC: 60,
    Role.DRIVE: 50,
    Role.CARD: 49,
    Role.PLANT: 48,
    Role.BUS: 45,
    Role.HOST: 40,
}

TIMER_SLACK_NS = 1
THREAD_STACK_BYTES = 512 * 1024  # threads a node starts once it is locked (Python frames live on the heap)
PR_SET_TIMERSLACK = 29  # linux/prctl.h
MCL_CURRENT = 1  # sys/mman.h
MCL_FUTURE = 2
CLOCK_MONOTONIC = 1  # time.h (linux)
TIMER_ABSTIME = 1
CAP_IPC_LOCK = 14  # linux/capability.h
CAP_SYS_NICE = 23
RT_RUNTIME = Path("/proc/sys/kernel/sched_rt_runtime_us")
PM_QOS_CPU_LATENCY = Path("/dev/cpu_dma_latency")  # an int32 of us, held while the file is open
IDLE_LATENCY_US = 0


@dataclass
class RealtimeStatus:
    """What :func:`apply_realtime` did in this process."""

    role: str
    requested_priority: int
    policy: str = "SCHED_OTHER"  # SCHED_FIFO once applied
    priority: int = 0
    timer_slack_ns: int | None = None  # 1 once applied; None: the default (50 us) stays
    memory_locked: bool = False
    idle_latency_us: int | None = None  # 0 once the PM QoS request is held; None: the CPUs may sleep deeper
    failed: list[str] = field(default_factory=list)  # one short phrase per step that did not work
    disabled: str | None = None  # why it was not attempted at all (lock-step, HIL_REALTIME=0, --no-realtime)

    @property
    def realtime(self) -> bool:
        return self.policy == "SCHED_FIFO"

    def summary(self) -> str:
        """One line: ``SCHED_FIFO 50, timer slack 1 ns, memory locked`` or why not."""
        if self.disabled is not None:
            return f"off ({self.disabled})"
        parts = [f"{self.policy} {self.priority}" if self.realtime else "SCHED_OTHER",
                 f"timer slack {self.timer_slack_ns} ns" if self.timer_slack_ns is not None else "default timer slack",
                 "memory locked" if self.memory_locked else "memory not locked",
                 f"CPU idle latency {self.idle_latency_us} us" if self.idle_latency_us is not None
                 else "CPU idle latency not held"]
        return ", ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "summary": self.summary()}


_applied: RealtimeStatus | None = None  # one process, one application: a second call returns the first


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)  # the C library the interpreter itself is linked with


def _caps() -> int:
    """The effective capability mask of this process (0 when it cannot be read)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return int(line.split()[1], 16)
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _limit_text(value: int) -> str:
    return "unlimited" if value == resource.RLIM_INFINITY else str(value)


def env_disabled() -> bool:
    return os.environ.get(ENV, "").strip().lower() in OFF_VALUES


def rt_throttling() -> int | None:
    """``sched_rt_runtime_us`` (-1: throttling off), or None where it cannot be read."""
    try:
        return int(RT_RUNTIME.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _set_fifo(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for this thread (threads started later inherit it); why not, or None."""
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO: not available on this platform"
    runtime = rt_throttling()
    if runtime is not None and runtime < 0:
        return "SCHED_FIFO: refused, RT throttling is off (sched_rt_runtime_us = -1): a bug could freeze the machine"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        why = errno.errorcode.get(exc.errno or 0, str(exc.errno))
        detail = []
        if not _caps() & (1 << CAP_SYS_NICE):
            detail.append("no CAP_SYS_NICE")
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        if soft != resource.RLIM_INFINITY and soft < priority:
            detail.append(f"RLIMIT_RTPRIO {soft}")
        return f"SCHED_FIFO {priority}: {why}" + (f" ({', '.join(detail)})" if detail else "")
    return None


def _set_timer_slack(libc: ctypes.CDLL) -> str | None:
    if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(TIMER_SLACK_NS), ctypes.c_ulong(0), ctypes.c_ulong(0),
                  ctypes.c_ulong(0)) != 0:
        return f"timer slack: {errno.errorcode.get(ctypes.get_errno(), '?')}"
    return None


def _lock_memory(libc: ctypes.CDLL) -> str | None:
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    # MCL_FUTURE faults in a new thread's whole stack when it is created: 8 MiB by default, a
    # millisecond of page zeroing in the loop that starts the thread
    threading.stack_size(THREAD_STACK_BYTES)
    if soft != resource.RLIM_INFINITY and not _caps() & (1 << CAP_IPC_LOCK):
        # with MCL_FUTURE every later allocation past the limit would fail: page faults are the lesser evil
        return f"mlockall: skipped (RLIMIT_MEMLOCK {_limit_text(soft)} bytes, no CAP_IPC_LOCK)"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        return f"mlockall: {errno.errorcode.get(ctypes.get_errno(), '?')}"
    return None


IDLE_ENV = "HIL_CPU_IDLE"  # "sleep": no PM QoS request (a launcher with [supervise] cpu_idle = "sleep" sets it)


class CpuIdleRequest:
    """The PM QoS request for a CPU wake-up latency of IDLE_LATENCY_US, held while ``/dev/cpu_dma_latency`` is
    open (see the module docstring, "CPU idle"): a node's for its life, the launcher's for its system's."""

    def __init__(self) -> None:
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def hold(self) -> str | None:
        """Hold the request; None once held, else why not (the file is root's, or HIL_CPU_IDLE=sleep)."""
        if self._fd is not None:
            return None
        if os.environ.get(IDLE_ENV, "").strip().lower() == "sleep":
            return f"{IDLE_ENV}=sleep"
        try:
            fd = os.open(PM_QOS_CPU_LATENCY, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            return f"{PM_QOS_CPU_LATENCY}: {errno.errorcode.get(exc.errno or 0, exc.strerror)}"
        try:
            os.write(fd, IDLE_LATENCY_US.to_bytes(4, sys.byteorder, signed=True))  # the kernel reads an s32
        except OSError as exc:
            os.close(fd)
            return f"{PM_QOS_CPU_LATENCY}: {errno.errorcode.get(exc.errno or 0, exc.strerror)}"
        self._fd = fd
        return None

    def release(self) -> None:
        """Drop the request (the kernel drops it too when the process ends)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


_idle_request = CpuIdleRequest()  # this process's, held by apply_realtime


def settle_heap() -> None:
    """Collect once, then freeze the survivors (gc.freeze): later collections walk only what the
    process allocates from here on."""
    gc.collect()
    gc.freeze()


def apply_realtime(role: Role | str, *, enabled: bool = True) -> RealtimeStatus:
    """Make this process real-time for ``role``: SCHED_FIFO at ``PRIORITY[role]``, timer slack 1 ns,
    ``mlockall(MCL_CURRENT | MCL_FUTURE)``, a CPU idle latency of 0 us held (PM QoS).

    Whatever is not permitted is named in exactly one warning line; the rest still applies. With
    ``enabled=False`` or ``HIL_REALTIME=0`` nothing is attempted. Idempotent: a second call in the
    same process returns the first call's status and logs nothing.
    """
    global _applied
    if _applied is not None:
        return _applied
    settle_heap()
    role = Role(role)
    priority = PRIORITY[role]
    status = RealtimeStatus(role.value, priority)
    if not enabled:
        status.disabled = "--no-realtime"
    elif env_disabled():
        status.disabled = f"{ENV}={os.environ.get(ENV)}"
    if status.disabled is not None:
        log.debug("%s: real-time scheduling off (%s)", role.value, status.disabled)
        _applied = status
        return status
    libc = _libc()
    if (why := _set_fifo(priority)) is None:
        status.policy, status.priority = "SCHED_FIFO", priority
    else:
        status.failed.append(why)
    if (why := _set_timer_slack(libc)) is None:
        status.timer_slack_ns = TIMER_SLACK_NS
    else:
        status.failed.append(why)
    if (why := _lock_memory(libc)) is None:
        status.memory_locked = True
    else:
        status.failed.append(why)
    if (why := _idle_request.hold()) is None:
        status.idle_latency_us = IDLE_LATENCY_US
    else:  # not a failure: the process is real-time without it (the summary says it is not held)
        log.debug("%s: CPU idle latency not held: %s", role.value, why)
    if status.failed:
        log.warning("%s: real-time scheduling not fully permitted: %s; running best effort (%s)",
                    role.value, "; ".join(status.failed), status.summary())
    else:
        log.debug("%s: %s", role.value, status.summary())  # the node's own start-up line shows it
    _applied = status
    return status


def is_lockstep(bus: object) -> bool:
    """Whether ``bus`` runs on an emulated lock-step clock (the hil bus client's ``mode``)."""
    return getattr(bus, "mode", None) == TimeMode.LOCKSTEP


def apply_for_bus(bus: object, role: Role | str, *, enabled: bool = True) -> RealtimeStatus:
    """:func:`apply_realtime` in paced mode; on a lock-step bus nothing (there is no deadline)."""
    global _applied
    if is_lockstep(bus):
        if _applied is None:
            settle_heap()
            _applied = RealtimeStatus(Role(role).value, PRIORITY[Role(role)], disabled="lock-step")
        return _applied
    return apply_realtime(role, enabled=enabled)


def add_argument(parser: argparse.ArgumentParser) -> None:
    """A node's ``--no-realtime`` option (the one declaration of it)."""
    parser.add_argument("--no-realtime", action="store_true",
                        help=f"no real-time scheduling in paced mode (also: {ENV}=0)")


def current() -> RealtimeStatus | None:
    """What :func:`apply_realtime` did in this process, if it was called."""
    return _applied


# ----------------------------------------------------------------------------------------- sleeping


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class AbsoluteSleeper:
    """Sleep until an absolute CLOCK_MONOTONIC time, without spinning.

    ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` through ctypes, with one preallocated
    timespec (nothing is allocated per sleep); where that call is missing, the pure fallback
    ``time.sleep`` of what is left (CPython itself sleeps with clock_nanosleep on Linux). A signal
    interrupts the sleep (EINTR) long enough for Python to run its handler, then it sleeps on.
    """

    def __init__(self, native: bool = True) -> None:
        self._ts = _Timespec()
        self._ref = ctypes.byref(self._ts)
        self._call: Any = None
        if native:
            try:
                fn = _libc().clock_nanosleep
            except AttributeError:
                fn = None
            if fn is not None:
                fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
                fn.restype = ctypes.c_int
                self._call = fn

    @property
    def native(self) -> bool:
        return self._call is not None

    def until(self, t_ns: int) -> None:
        """Return at ``t_ns`` (``time.monotonic_ns()`` scale) or at once if it has passed."""
        if self._call is None:
            left = t_ns - time.monotonic_ns()
            if left > 0:
                time.sleep(left / 1e9)
            return
        ts = self._ts
        ts.tv_sec, ts.tv_nsec = divmod(t_ns, 1_000_000_000)
        while (rc := self._call(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ref, None)) != 0:
            if rc != errno.EINTR:
                raise OSError(rc, f"clock_nanosleep: {os.strerror(rc)}")
            # interrupted: back in Python for a moment so a signal handler runs (and may raise)


_sleeper: AbsoluteSleeper | None = None


def sleep_until(t_monotonic_ns: int) -> None:
    """Sleep until ``time.monotonic_ns()`` reaches ``t_monotonic_ns`` (absolute: no drift, no spin)."""
    global _sleeper
    if _sleeper is None:
        _sleeper = AbsoluteSleeper()
    _sleeper.until(t_monotonic_ns)
