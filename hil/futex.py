"""Linux futexes on shared file mappings: sleep until a word changes, wake its sleepers, and a
priority-inheriting lock that independent processes share.

A futex on a ``MAP_SHARED`` file mapping is keyed by (inode, offset), so processes that map the
same file wait on, wake and lock the same word with no other channel. Every call goes through
:data:`native` when the compiled accelerator ``hil._native`` is installed (built from
``hil/_native.c`` by ``pip install``), else through ctypes ``syscall`` (the pure-Python path, about
1 µs per call here). Both speak the kernel's own protocol, so processes of either kind share a
lock:

* :func:`lock` / :func:`unlock` are a PI futex (``FUTEX_LOCK_PI``): the word holds the owner's
  thread id, the kernel takes it atomically when it is 0 and boosts the owner's priority while a
  real-time waiter blocks on it (no priority inversion between SCHED_FIFO nodes). The accelerator
  takes an uncontended lock with one compare-and-swap and no system call.
* A lock whose owner died is reported by the kernel (ESRCH/EOWNERDEAD); :func:`lock` then waits
  for :func:`repair` (run by the bus server, which learns of the death from its socket).
"""

from __future__ import annotations

import ctypes
import errno
import os
import platform
import sys
import threading
import time
from collections.abc import Callable
from types import ModuleType

from hil import compiled

_SYS_FUTEX = {"x86_64": 202, "amd64": 202, "aarch64": 98, "arm64": 98}
FUTEX_WAIT = 0
FUTEX_WAKE = 1
FUTEX_LOCK_PI = 6
FUTEX_UNLOCK_PI = 7
FUTEX_WAIT_BITSET = 9
FUTEX_WAKE_BITSET = 10
FUTEX_TID_MASK = 0x3FFFFFFF
POLL_STEP = 0.0002  #: sleep step (s) where there is no futex at all

#: loads are not reordered with other loads nor stores with other stores (x86-64 TSO), so a reader
#: that sees a ring's head also sees the records before it without taking the lock.
ORDERED_MEMORY = platform.machine().lower() in ("x86_64", "amd64")


class _ThreadIds(threading.local):
    tid = 0


_thread_ids = _ThreadIds()


def _forget_thread_ids() -> None:
    global _thread_ids
    _thread_ids = _ThreadIds()  # a forked child's thread has its own id


os.register_at_fork(after_in_child=_forget_thread_ids)


def thread_id() -> int:
    """The calling thread's kernel id (what a PI lock word holds), without a system call per use."""
    ids = _thread_ids
    tid = ids.tid
    if not tid:
        tid = ids.tid = threading.get_native_id()
    return tid


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_syscall() -> tuple[object | None, int]:
    if not sys.platform.startswith("linux") or os.environ.get("HIL_NO_FUTEX"):
        return None, 0
    nr = _SYS_FUTEX.get(platform.machine().lower())
    if nr is None:
        return None, 0
    try:
        fn = ctypes.CDLL(None, use_errno=True).syscall
    except (OSError, AttributeError):
        return None, 0
    fn.restype = ctypes.c_long
    fn.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_void_p,
                   ctypes.c_void_p, ctypes.c_uint32]
    return fn, nr


def _load_native() -> ModuleType | None:
    if os.environ.get("HIL_NO_FUTEX"):
        return None
    return compiled.load("hil._native")


_syscall, _NR = _load_syscall()
native = _load_native()
AVAILABLE = _syscall is not None


def _call(address: int, op: int, value: int, timeout: float | None = None, bitset: int = 0) -> int:
    """One futex syscall through ctypes: 0 or the errno it failed with (``timeout`` absolute on
    CLOCK_MONOTONIC for FUTEX_WAIT_BITSET, relative otherwise)."""
    ts = None
    if timeout is not None:
        sec = int(timeout)
        ts = ctypes.byref(_Timespec(sec, int((timeout - sec) * 1e9)))
    assert _syscall is not None
    r = _syscall(_NR, address, op, value & 0xFFFFFFFF, ts, None, bitset)  # type: ignore[operator]
    return 0 if r != -1 else ctypes.get_errno()


def wait(address: int, expected: int, timeout: float) -> None:
    """Sleep while the u32 at ``address`` equals ``expected``, at most ``timeout`` seconds.

    Returns early on a wake-up, a changed value, a signal or a spurious wake-up: callers re-check
    their condition in a loop with their own deadline.
    """
    if timeout <= 0:
        return
    if native is not None:
        native.wait(address, expected & 0xFFFFFFFF, timeout)
        return
    if _syscall is None:
        time.sleep(min(timeout, POLL_STEP))
        return
    err = _call(address, FUTEX_WAIT, expected, timeout)
    if err not in (0, errno.EAGAIN, errno.ETIMEDOUT, errno.EINTR):
        raise OSError(err, f"futex wait: {os.strerror(err)}")


def wait_bits(address: int, expected: int, bits: int, timeout: float) -> None:
    """:func:`wait`, woken only by :func:`wake_bits` calls whose bits share one of ``bits``."""
    if timeout <= 0:
        return
    if native is not None:
        native.wait(address, expected & 0xFFFFFFFF, timeout, bits & 0xFFFFFFFF)
        return
    if _syscall is None:
        time.sleep(min(timeout, POLL_STEP))
        return
    err = _call(address, FUTEX_WAIT_BITSET, expected, time.monotonic() + timeout, bits & 0xFFFFFFFF)
    if err not in (0, errno.EAGAIN, errno.ETIMEDOUT, errno.EINTR):
        raise OSError(err, f"futex wait: {os.strerror(err)}")


def wake_bits(address: int, bits: int) -> None:
    """Wake every process waiting on the u32 at ``address`` with one of ``bits``, in one call."""
    if native is not None:
        native.wake(address, 0x7FFFFFFF, bits & 0xFFFFFFFF)
    elif _syscall is not None:
        _call(address, FUTEX_WAKE_BITSET, 0x7FFFFFFF, None, bits & 0xFFFFFFFF)


def wake(address: int, waiters: int = 0x7FFFFFFF) -> None:
    """Wake the processes waiting on the u32 at ``address``."""
    if native is not None:
        native.wake(address, waiters)
    elif _syscall is not None:
        _call(address, FUTEX_WAKE, waiters)


class OwnerDiedError(OSError):
    """The lock's owner died holding it and nobody repaired it in time."""


def lock(address: int, patience: float = 10.0, on_owner_died: Callable[[], None] | None = None) -> None:
    """Take the PI lock at ``address`` (the calling thread's id goes into the word).

    If its owner died holding it, ``on_owner_died`` runs (the bus server repairs the word there);
    other callers wait up to ``patience`` seconds for that repair."""
    if native is not None:
        if native.lock(address, thread_id()) == 0:
            return
    elif _syscall is None:
        raise OSError(errno.ENOSYS, "no futex on this platform: the shared-memory bus needs Linux")
    give_up = time.monotonic() + patience
    while True:
        err = _call(address, FUTEX_LOCK_PI, 0)
        if err == 0:
            return
        if err == errno.EINTR:
            continue
        if err == errno.EAGAIN:  # the owner is exiting right now
            time.sleep(0.0001)
            continue
        if err in (errno.ESRCH, errno.EOWNERDEAD):
            if on_owner_died is not None:
                on_owner_died()
                continue
            if time.monotonic() > give_up:
                raise OwnerDiedError(err, "the bus lock's owner died and the bus server did not repair it")
            time.sleep(0.001)  # the bus server repairs it when it sees the owner's socket close
            continue
        if err == errno.EDEADLK:
            raise OSError(err, "bus lock taken twice by the same thread")
        raise OSError(err, f"futex lock: {os.strerror(err)}")


def unlock(address: int) -> None:
    """Release the PI lock at ``address`` (taken by this thread)."""
    if native is not None:
        native.unlock(address, thread_id())
        return
    err = _call(address, FUTEX_UNLOCK_PI, 0)
    if err:
        raise OSError(err, f"futex unlock: {os.strerror(err)}")


def owner(value: int) -> int:
    """The thread id a lock word names (0: free)."""
    return value & FUTEX_TID_MASK


def thread_alive(tid: int) -> bool:
    """False once the thread is gone or a zombie (its process exited but was not reaped yet)."""
    try:
        stat = open(f"/proc/{tid}/stat").read()  # noqa: SIM115 - one read
    except OSError:
        return False
    state = stat.rpartition(")")[2].split()[0]
    return state not in ("Z", "X", "x")
