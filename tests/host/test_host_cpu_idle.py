"""The launcher's CPU idle request ([supervise] cpu_idle, hil.realtime.CpuIdleRequest): with "poll" (the
default) it holds /dev/cpu_dma_latency at 0 us while the system runs and lets go when it stops; with "sleep"
it holds nothing and tells the nodes (HIL_CPU_IDLE=sleep) not to ask either."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
from support import unique_name

from hil.host.session import Host
from hil.host.system import CpuIdle, System, SystemFileError, load_system, loads_system, resolve
from hil.realtime import IDLE_ENV, PM_QOS_CPU_LATENCY

needs_qos = pytest.mark.skipif(not os.access(PM_QOS_CPU_LATENCY, os.W_OK),
                               reason=f"{PM_QOS_CPU_LATENCY} is not writable here (it is root's)")


def requests_held() -> int:
    """How many PM QoS CPU latency requests this process holds open."""
    fds = Path("/proc/self/fd")
    return sum(1 for fd in fds.iterdir() if fd.is_symlink() and os.readlink(fd) == str(PM_QOS_CPU_LATENCY))


def test_poll_is_the_default_sleep_is_parsed_and_a_bad_value_is_a_clear_error() -> None:
    _, text = resolve("scara")
    assert load_system("scara").supervise.cpu_idle is CpuIdle.POLL
    assert loads_system(text.replace("[supervise]", '[supervise]\ncpu_idle = "sleep"')).supervise.cpu_idle \
        is CpuIdle.SLEEP
    with pytest.raises(SystemFileError, match=r"supervise\.cpu_idle.*poll, sleep"):
        loads_system(text.replace("[supervise]", '[supervise]\ncpu_idle = "spin"'))


def two_axes(tag: str, idle: CpuIdle) -> System:
    base = load_system("scara", name=unique_name(tag))
    return dataclasses.replace(base, axes=base.axes[:2], supervise=dataclasses.replace(base.supervise, cpu_idle=idle))


@needs_qos
def test_poll_holds_the_request_while_the_system_runs() -> None:
    before = requests_held()
    with Host.up(two_axes("idlep", CpuIdle.POLL), download=False) as host:
        assert host.launcher is not None and host.launcher.idle.held
        assert requests_held() == before + 1
        host.run(0.01)
    assert requests_held() == before


def test_sleep_holds_nothing_and_tells_the_nodes() -> None:
    before = requests_held()
    with Host.up(two_axes("idles", CpuIdle.SLEEP), download=False) as host:
        assert host.launcher is not None and not host.launcher.idle.held
        assert requests_held() == before
        for node in host.launcher.nodes:
            if node.pid:
                environ = Path(f"/proc/{node.pid}/environ").read_bytes().split(b"\0")
                assert f"{IDLE_ENV}=sleep".encode() in environ, node.name
