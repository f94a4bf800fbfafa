"""``hil host move`` on a running seed 002 system: the host's request through the VME region's request record,
the trajectory module's pretest and answer (hil/vme/mover.py), on one running ``hil up uniq``-like system
(every node its own process) shared by the module's tests."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Iterator

import pytest
from support import unique_name, wait_for

from hil.cli import uniq_move
from hil.errors import ConfigError
from hil.host.launcher import Launcher
from hil.host.processes import log_path
from hil.host.session import Host
from hil.host.system import RestartPolicy, System, load_system
from hil.memory import layout as L
from hil.memory.layout import MoveKind, MoveRefusal, MoveState
from hil.vme.request import Answer, record_view
from hil.vme.split import RECORD, ModuleKind

pytestmark = pytest.mark.slow  # one running uniq system for the module, moved several times

ELBOW = 3


@pytest.fixture(scope="module")
def system() -> Iterator[System]:
    base = load_system("uniq", name=unique_name("uqmv"))
    s = dataclasses.replace(base, supervise=dataclasses.replace(base.supervise, restart=RestartPolicy.NEVER,
                                                                ready_timeout=120.0))
    launcher = Launcher(s, with_cards=True)
    try:
        launcher.start(release=True)
        answer = record_view(launcher.memory, L.VME_ANSWER_RECORD, L.VME_ANSWER)
        wait_for(lambda: launcher.memory.view(f"vme{RECORD[ModuleKind.CONTROLLER]}").seq > 10, 120,
                 "the cage running")
        assert Answer.of(answer.read()).state is MoveState.IDLE
        yield s
    finally:
        launcher.stop()


def answer(host: Host) -> Answer:
    return Answer.of(record_view(host.mem, L.VME_ANSWER_RECORD, L.VME_ANSWER).read())


def desired(host: Host) -> list[float]:
    got = host.mem.view(f"vme{RECORD[ModuleKind.TRAJECTORY]}").read()
    return [getattr(got, f"qd{n}") * 1e-6 for n in range(L.VME_AXES)]


def test_a_move_commanded_to_the_running_system_arrives_within_tolerance(system: System) -> None:
    hil = [sys.executable, "-m", "hil.cli.main", "host", "move", "--system", "uniq", "--name", system.name]
    out = subprocess.run([*hil, f"{ELBOW}=0.3", "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    got = json.loads(out.stdout)
    elbow = got["axes"][str(ELBOW)]
    assert got["ok"] and got["kind"] == "joint" and elbow["target"] == pytest.approx(0.3, abs=1e-6)
    assert abs(elbow["position"] - 0.3) <= 0.005 and elbow["within_tolerance"], elbow
    assert 0 < elbow["max_tracking_error"] < 0.02, elbow  # it moved, and followed the path
    assert abs(got["axes"]["2"]["position"] + 1.5707963) <= 0.005  # the shoulder held
    # hil status shows the trajectory generator's answer (its loop figures carry it, refreshed every second)
    status = [sys.executable, "-m", "hil.cli.main", "status", system.name]
    wait_for(lambda: "move request " in (shown := subprocess.run(status, capture_output=True, text=True,
                                                                 timeout=60).stdout)
             and ": done" in shown, 30, "the answer in hil status")


def test_a_move_beyond_a_joint_stop_is_refused_the_pose_held_and_the_reason_given(system: System) -> None:
    with Host.attach(system) as host:
        before = desired(host)
        with pytest.raises(ConfigError, match=r"axis 3 would reach 2\.70\d* rad .* beyond its stops -2\.7\.\.2\.7"):
            uniq_move.run(host, uniq_move.joint_move(system, {ELBOW: 3.0}))
        ans = answer(host)
        assert ans.state is MoveState.REFUSED and ans.reason is MoveRefusal.STOPS and ans.axis == ELBOW, ans
        host.run(0.05)
        assert desired(host) == before  # nothing moves: the pose held to the micro-radian


def test_a_malformed_request_and_one_while_a_move_plays_are_refused_and_the_module_runs_on(system: System) -> None:
    with Host.attach(system) as host:
        view = record_view(host.mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
        ok = uniq_move.request(system, uniq_move.joint_move(system, {ELBOW: 0.1}), answer(host).request + 1, 1.0)
        host.tick()
        view.overwrite(**(ok.words() | {"velocity2": 0}))  # a zero velocity limit: no path can keep it
        host.run_until(lambda: answer(host).request == ok.number, 1.0, "the answer")
        ans = answer(host)
        assert ans.state is MoveState.REFUSED and ans.reason is MoveRefusal.MALFORMED, ans
        seq = host.mem.view(f"vme{RECORD[ModuleKind.TRAJECTORY]}").seq
        host.run(0.02)
        assert host.mem.view(f"vme{RECORD[ModuleKind.TRAJECTORY]}").seq >= seq + 15  # the module runs on
        # a good request is played; one that comes while it plays is refused (not queued)
        good = dataclasses.replace(ok, number=ok.number + 1)
        view.overwrite(**good.words())
        host.run_until(lambda: answer(host).request == good.number, 1.0, "the answer")
        assert answer(host).state is MoveState.PLAYING
        busy = dataclasses.replace(ok, number=good.number + 1)
        view.overwrite(**busy.words())
        host.run_until(lambda: answer(host).request == busy.number, 1.0, "the answer")
        ans = answer(host)
        assert ans.state is MoveState.REFUSED and ans.reason is MoveRefusal.BUSY, ans
        host.run_until(lambda: answer(host).state is MoveState.DONE and answer(host).request == good.number, 2.0,
                       "the good move played to its end")
        assert desired(host)[ELBOW - 1] == pytest.approx(0.1, abs=1e-6)
    text = log_path(system.name, "vme-trajectory").read_text()
    assert text.count("refused (malformed)") == 1 and text.count("refused (busy)") == 1, text


def test_a_sine_with_a_lead_in_is_accepted_and_tracked_within_a_bound(system: System) -> None:
    with Host.attach(system) as host:
        move = uniq_move.Move(MoveKind.SINE, (ELBOW,), amplitude=(0.0, 0.0, 0.015), frequency=2.0, duration=0.5,
                              lead_in=1)
        out = uniq_move.run(host, move, settle=0.05, timeout=1.0)
        ans = answer(host)
    elbow = out["axes"][str(ELBOW)]
    assert ans.state is MoveState.DONE and ans.end - ans.start == pytest.approx(1.5), ans  # 1 period in, 1, 1 out
    assert out["ok"], out
    assert elbow["highest"] - elbow["lowest"] > 0.02  # it swung (2 x 0.015 rad, less the error)
    # current control, eq. 1 with the feedforward: 2.1 mrad here, a third of the amplitude the bound
    assert 0 < elbow["max_tracking_error"] < 0.005, elbow
