"""hil.realtime in real child processes: SCHED_FIFO, 1 ns timer slack, locked memory and the CPU idle
latency request where permitted; exactly one warning line naming what failed where not; off when asked or in lock-step;
the absolute sleep never returns early."""

from __future__ import annotations

import ctypes
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.realtime import PM_QOS_CPU_LATENCY, PRIORITY, AbsoluteSleeper, Role, rt_throttling

CHILD = """
import ctypes, json, logging, os, sys
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
from hil.realtime import apply_realtime
first = apply_realtime(sys.argv[1])
again = apply_realtime(sys.argv[1])  # idempotent: no second warning
locked = [line.split()[1] for line in open("/proc/self/status") if line.startswith("VmLck:")][0]
print(json.dumps({"status": first.as_dict(), "same": again is first, "policy": os.sched_getscheduler(0),
                  "priority": os.sched_getparam(0).sched_priority, "vmlck_kb": int(locked),
                  "slack": ctypes.CDLL(None).prctl(30, 0, 0, 0, 0),  # PR_GET_TIMERSLACK
                  "qos": [os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")
                          if os.path.islink(f"/proc/self/fd/{fd}")].count("/dev/cpu_dma_latency")}))
"""

CAP_SYS_NICE, CAP_IPC_LOCK = 23, 14
PR_CAPBSET_DROP = 24


def child(role: str, env: dict[str, str] | None = None,
          preexec: Callable[[], None] | None = None) -> tuple[dict[str, object], list[str]]:
    proc = subprocess.run([sys.executable, "-c", CHILD, role], capture_output=True, text=True, timeout=60,
                          env={**os.environ, **(env or {})}, preexec_fn=preexec)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), [line for line in proc.stderr.splitlines() if line.strip()]


def permitted() -> bool:
    status = Path("/proc/self/status").read_text().splitlines()
    caps = int(next(line for line in status if line.startswith("CapEff:")).split()[1], 16)
    soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    return bool(caps & (1 << CAP_SYS_NICE)) or soft == resource.RLIM_INFINITY or soft >= max(PRIORITY.values())


def unprivileged() -> None:
    """In the child before exec: no CAP_SYS_NICE / CAP_IPC_LOCK (root loses them from the bounding
    set, so not even exec gives them back), RLIMIT_RTPRIO 0 and a 64 KiB RLIMIT_MEMLOCK."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_SYS_NICE, CAP_IPC_LOCK):
        libc.prctl(PR_CAPBSET_DROP, ctypes.c_ulong(cap), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))


@pytest.mark.skipif(not permitted(), reason="this user may not use SCHED_FIFO (the warning test covers it)")
def test_applied_where_permitted() -> None:
    if (rt_throttling() or 0) < 0:
        pytest.skip("RT throttling is off on this machine: SCHED_FIFO is refused by design")
    out, stderr = child("drive")
    assert stderr == []
    status = out["status"]
    assert isinstance(status, dict)
    assert status["policy"] == "SCHED_FIFO" and status["priority"] == PRIORITY[Role.DRIVE] == 50
    assert out["policy"] == os.SCHED_FIFO and out["priority"] == 50 and out["same"] is True
    assert status["timer_slack_ns"] == 1 and status["memory_locked"] is True and status["failed"] == []
    assert isinstance(out["vmlck_kb"], int) and out["vmlck_kb"] > 1000  # the interpreter's pages are locked
    assert rt_throttling() == 950000 or (rt_throttling() or 0) > 0  # and throttling is still on
    if os.access(PM_QOS_CPU_LATENCY, os.W_OK):  # the CPU idle latency request, held open for the process's life
        assert status["idle_latency_us"] == 0 and out["qos"] == 1


def test_one_warning_line_and_best_effort_where_not_permitted() -> None:
    out, stderr = child("sync", preexec=unprivileged if os.geteuid() == 0 else None)
    assert len(stderr) == 1, stderr  # exactly one line, naming what failed
    line = stderr[0]
    assert line.startswith("WARNING hil.realtime: sync: real-time scheduling not fully permitted")
    assert "SCHED_FIFO 60: EPERM" in line and "no CAP_SYS_NICE" in line and "RLIMIT_RTPRIO 0" in line
    assert "mlockall: skipped (RLIMIT_MEMLOCK 65536 bytes, no CAP_IPC_LOCK)" in line or os.geteuid() != 0
    assert "best effort" in line
    status = out["status"]
    assert isinstance(status, dict)
    assert status["policy"] == "SCHED_OTHER" and out["policy"] == os.SCHED_OTHER
    assert status["timer_slack_ns"] == 1 and out["slack"] == 1  # the timer slack still applied on its own
    assert out["same"] is True


@pytest.mark.parametrize("value", ["0", "off"])
def test_switched_off_by_the_environment(value: str) -> None:
    out, stderr = child("card", env={"HIL_REALTIME": value})
    assert stderr == []
    status = out["status"]
    assert isinstance(status, dict)
    assert status["disabled"] == f"HIL_REALTIME={value}" and out["policy"] == os.SCHED_OTHER
    assert status["idle_latency_us"] is None and out["qos"] == 0
    assert status["timer_slack_ns"] is None and out["slack"] != 1


def test_priorities_follow_the_sample_order() -> None:
    order = [Role.SYNC, Role.DRIVE, Role.CARD, Role.PLANT, Role.BUS, Role.HOST]
    prios = [PRIORITY[r] for r in order]
    assert prios == sorted(prios, reverse=True) and len(set(prios)) == len(prios)
    assert PRIORITY[Role.DRIVE] == 50 and max(prios) < 99  # ros2_control's 50; never the kernel's 99


@pytest.mark.parametrize("native", [True, False])
def test_sleep_until_never_wakes_early_and_does_not_drift(native: bool) -> None:
    sleeper = AbsoluteSleeper(native=native)
    assert sleeper.native is native
    period = 1_000_000
    start = time.monotonic_ns()
    cpu = time.process_time()
    early = []
    for k in range(1, 201):
        target = start + k * period
        sleeper.until(target)
        now = time.monotonic_ns()
        if now < target:
            early.append(target - now)
    assert early == []
    assert time.process_time() - cpu < 0.1  # it slept: 200 ms of spinning would cost ~0.2 s of CPU
    # absolute targets: a wake made late (here by spinning past three of them) does not move the next
    # ones; the targets already passed return at once, without a sleep each
    spin_until = start + 203 * period
    while time.monotonic_ns() < spin_until:
        pass
    switches = resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw  # a sleep is a voluntary switch
    for k in range(201, 204):
        sleeper.until(start + k * period)
    sleeper.until(start)
    assert resource.getrusage(resource.RUSAGE_THREAD).ru_nvcsw == switches
