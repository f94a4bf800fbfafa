"""Where a system's nodes run: the launcher's CPU placement (``[supervise] cpus``, docs/architecture.md).

``auto`` (the default) is ``spread`` in lock-step time and ``none`` when paced. ``spread`` gives each node
that works at the same instants as others a CPU of its own where there are enough: an axis's nodes (its drive
and card, or amplifier and UNIQ card) share one CPU, the axes go round-robin over the CPUs the launcher may
use, SYNC starts on the first and the plant on the second. In one sample the drives all work at one instant
and the cards at the next: spread, each CPU takes its share of both, and a node keeps its caches and never
migrates. Measured on this 2-CPU machine (the 4-axis SCARA in lock-step, compiled loops): 15-30 % more
emulated seconds per wall second than the kernel's own placement. The bus server, the host, the recorder and
the VME modules are left to the scheduler. Paced, the nodes run SCHED_FIFO, and the real-time scheduler moves
a woken node to a CPU that runs something less urgent; pinned, it would wait behind whatever its own CPU runs
(measured: 10 s paced runs missed 514 and 904 samples spread, 444 and 363 not pinned, alternating, the same
minutes). With one CPU, or ``cpus = "none"``, nothing is pinned."""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

from hil.host.processes import Node, Role
from hil.host.system import CpuPlacement

log = logging.getLogger("hil.host")


def cpu_plan(nodes: Sequence[Node], axes: Sequence[int], cpus: Sequence[int],
             placement: CpuPlacement = CpuPlacement.SPREAD, lockstep: bool = True) -> dict[str, int]:
    """node name -> the CPU it runs on, for the nodes that are pinned (``axes``: the system's axis numbers in
    order, ``cpus``: the CPUs to use; ``lockstep``: the system's time mode, for ``auto``)."""
    if placement is CpuPlacement.AUTO:
        placement = CpuPlacement.SPREAD if lockstep else CpuPlacement.NONE
    if placement is CpuPlacement.NONE or len(cpus) < 2:
        return {}
    slot = {axis: k for k, axis in enumerate(axes)}
    plan: dict[str, int] = {}
    for node in nodes:
        if node.axis is not None and node.axis in slot:
            plan[node.name] = cpus[slot[node.axis] % len(cpus)]
        elif node.role is Role.SYNC:
            plan[node.name] = cpus[0]
        elif node.role is Role.PLANT:
            plan[node.name] = cpus[1]
    return plan


def available_cpus() -> list[int]:
    """The CPUs this process may run on (its affinity), in order."""
    return sorted(os.sched_getaffinity(0))


def pin(pid: int, cpu: int, name: str) -> None:
    """Run process ``pid`` on ``cpu`` alone; where that is refused, it runs where the kernel puts it."""
    try:
        os.sched_setaffinity(pid, {cpu})
    except OSError as exc:  # the process is gone already, or a cgroup forbids the CPU
        log.debug("%s: not pinned to CPU %d: %s", name, cpu, exc)
