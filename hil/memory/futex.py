"""Sleep until a 32-bit word of the shared mapping changes: Linux futexes on the file mapping.

A futex on a ``MAP_SHARED`` file mapping is keyed by (inode, offset), so independent processes
that map the same memory file wait on and wake the same word without any other channel. The wait
happens in the kernel, inside a ctypes call (which releases the GIL): no core is burnt. Where the
futex syscall is unavailable (not Linux, or an unknown architecture) :func:`wait` falls back to
short sleeps, with a latency of about the sleep step.
"""

from __future__ import annotations

import ctypes
import errno
import os
import platform
import sys
import time

_SYS_FUTEX = {"x86_64": 202, "amd64": 202, "aarch64": 98, "arm64": 98, "i686": 240, "i386": 240}
FUTEX_WAIT = 0
FUTEX_WAKE = 1
POLL_STEP = 0.0002  #: fallback sleep step (s)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load() -> tuple[object | None, int | None]:
    if not sys.platform.startswith("linux") or os.environ.get("HIL_NO_FUTEX"):
        return None, None
    nr = _SYS_FUTEX.get(platform.machine().lower())
    if nr is None:
        return None, None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.syscall
    except (OSError, AttributeError):
        return None, None
    fn.restype = ctypes.c_long
    # futex(uaddr, op, val, timeout | val2, uaddr2, val3): fixed argument types make each call cheap
    fn.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_void_p,
                   ctypes.c_void_p, ctypes.c_uint32]
    return fn, nr


_syscall, _nr = _load()
_NR: int = _nr or 0
AVAILABLE = _syscall is not None


def wait(address: int, expected: int, timeout: float) -> None:
    """Sleep while the u32 at ``address`` equals ``expected``, at most ``timeout`` seconds.

    Returns early on a wake-up, a changed value, a signal or a spurious wake-up: callers re-check
    their condition in a loop with their own deadline.
    """
    if timeout <= 0:
        return
    if _syscall is None:
        time.sleep(min(timeout, POLL_STEP))
        return
    sec = int(timeout)
    ts = _Timespec(sec, int((timeout - sec) * 1e9))
    r = _syscall(_NR, address, FUTEX_WAIT, expected & 0xFFFFFFFF, ctypes.addressof(ts), None, 0)  # type: ignore[operator]
    if r == -1:
        err = ctypes.get_errno()
        if err not in (errno.EAGAIN, errno.ETIMEDOUT, errno.EINTR):
            raise OSError(err, f"futex wait: {os.strerror(err)}")


def wake(address: int, waiters: int = 0x7FFFFFFF) -> None:
    """Wake the processes waiting on the u32 at ``address``."""
    if _syscall is None:
        return
    _syscall(_NR, address, FUTEX_WAKE, waiters, None, None, 0)  # type: ignore[operator]
