"""The launcher's CPU placement (hil/host/placement.py): which CPU each node of a system runs on."""

from __future__ import annotations

import dataclasses
import os

import pytest
from support import unique_name

from hil.host.placement import cpu_plan
from hil.host.processes import build_nodes
from hil.host.session import Host
from hil.host.system import CpuPlacement, SystemFileError, load_system, loads_system, resolve


def test_spread_puts_each_axis_on_one_cpu_and_the_axes_round_robin() -> None:
    system = load_system("scara")
    nodes = build_nodes(system, True, None)
    plan = cpu_plan(nodes, [a.axis for a in system.axes], [0, 1])
    assert {plan[f"drive{a}"] for a in (1, 3)} == {plan[f"card{a}"] for a in (1, 3)} == {0}
    assert {plan[f"drive{a}"] for a in (2, 4)} == {plan[f"card{a}"] for a in (2, 4)} == {1}
    assert plan["sync"] == 0 and plan["plant"] == 1
    assert "bus" not in plan  # the server and the tools are the scheduler's
    # the CPUs are the ones given, in the order given (an affinity mask need not start at 0)
    plan = cpu_plan(nodes, [a.axis for a in system.axes], [2, 5, 7])
    assert [plan[f"card{a}"] for a in (1, 2, 3, 4)] == [2, 5, 7, 2] and plan["plant"] == 5


def test_uniq_axes_are_spread_and_its_vme_modules_left_alone() -> None:
    system = load_system("uniq")
    nodes = build_nodes(system, True, None)
    plan = cpu_plan(nodes, [a.axis for a in system.axes], [0, 1])
    per_axis = {n.name: plan.get(n.name) for n in nodes if n.axis is not None}
    assert per_axis and all(cpu == (n.axis - 1) % 2 for n in nodes if n.axis is not None for cpu in [per_axis[n.name]])
    assert not any(name.startswith("vme") for name in plan)


@pytest.mark.parametrize("cpus", [[0], []])
def test_one_cpu_pins_nothing(cpus: list[int]) -> None:
    system = load_system("scara")
    assert cpu_plan(build_nodes(system, True, None), [a.axis for a in system.axes], cpus) == {}


def test_auto_spreads_in_lockstep_time_only() -> None:
    system = load_system("scara")
    nodes, axes = build_nodes(system, True, None), [a.axis for a in system.axes]
    assert system.supervise.cpus is CpuPlacement.AUTO
    assert cpu_plan(nodes, axes, [0, 1], CpuPlacement.AUTO, lockstep=True) == cpu_plan(nodes, axes, [0, 1])
    assert cpu_plan(nodes, axes, [0, 1], CpuPlacement.AUTO, lockstep=False) == {}
    assert cpu_plan(nodes, axes, [0, 1], CpuPlacement.SPREAD, lockstep=False) == cpu_plan(nodes, axes, [0, 1])


def test_none_pins_nothing_and_a_bad_value_is_a_clear_error() -> None:
    _, text = resolve("scara")
    system = loads_system(text.replace("[supervise]", '[supervise]\ncpus = "none"'))
    assert system.supervise.cpus is CpuPlacement.NONE
    assert cpu_plan(build_nodes(system, True, None), [a.axis for a in system.axes], [0, 1], system.supervise.cpus) == {}
    with pytest.raises(SystemFileError, match=r"supervise\.cpus.*auto, spread, none"):
        loads_system(text.replace("[supervise]", '[supervise]\ncpus = "all"'))


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="one CPU: nothing is pinned")
def test_a_launched_system_runs_where_its_plan_says() -> None:
    system = dataclasses.replace(load_system("scara", name=unique_name("pin")), axes=load_system("scara").axes[:2])
    with Host.up(system, download=False) as host:
        assert host.launcher is not None
        for node in host.launcher.nodes:
            want = host.launcher.cpus.get(node.name)
            if want is not None and node.pid:
                assert os.sched_getaffinity(node.pid) == {want}, node.name
