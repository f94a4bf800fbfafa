"""End to end: the 4-axis SCARA from its system file as real processes in lock-step time.

The seed 000 §5 experiment (1 rad step on joints 1 and 2, 2 kg payload, 1 ms) as the demo runs it
(hil.host.experiment, PID), and as campaigns/seed000.toml's quick subset runs it (hil.campaign: PID,
then the adaptive computed-torque law with the converging gains and its estimates 30 % low, twice,
to check that the same parameters give bit-identical CAN logs). The comparison asserts what the
seed000 campaign found (docs/host.md, "Campaigns"): where the adaptive law wins, and by how much.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.campaign.params import READY_TIMEOUT
from hil.campaign.run import can_log_hash, run_isolated
from hil.campaign.spec import load_campaign
from hil.host.experiment import STEP_JOINTS, StepRun, run_step
from hil.host.system import load_system

pytestmark = pytest.mark.slow
SEED000 = Path(__file__).resolve().parents[2] / "campaigns" / "seed000.toml"


@pytest.fixture(scope="module")
def demo_pid(tmp_path_factory: pytest.TempPathFactory) -> StepRun:
    system = load_system("scara", name=f"e2e{os.getpid()}")
    # as long to start as a campaign run gets: the suite loads the machine (30 s were too short beside it)
    system = dataclasses.replace(system, supervise=dataclasses.replace(system.supervise, ready_timeout=READY_TIMEOUT))
    return run_step(system, "pid", tmp_path_factory.mktemp("e2e"))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("seed000")
    specs = {s.params["controller"]: dataclasses.replace(s, keep_logs=True)
             for s in load_campaign(SEED000, quick=True).runs}
    rows = {c: run_isolated(s, out) for c, s in specs.items()}
    # the repeated run is the adaptive one: it reads the other cards' exchange every sample, so it is the
    # one a race between cards would make differ
    again = out / "again"
    rows["adaptive-again"] = run_isolated(specs["adaptive"], again)
    rows["logs"] = {"adaptive": out / "runs" / specs["adaptive"].run_id / "can.log",
                    "adaptive-again": again / "runs" / specs["adaptive"].run_id / "can.log",
                    "pid": out / "runs" / specs["pid"].run_id / "can.log"}
    return rows


@pytest.mark.timeout(600)
def test_both_controllers_settle(campaign: dict[str, Any]) -> None:
    for tag in ("pid", "adaptive"):
        row = campaign[tag]
        assert row["status"] == "ok", row["error"]
        for joint in STEP_JOINTS:
            assert row[f"settling_time.{joint}"] < 1.8 and row[f"final_error.{joint}"] < 0.02, (tag, joint, row)
            assert row[f"overshoot.{joint}"] < 30.0, (tag, joint, row)


@pytest.mark.timeout(600)
def test_the_demo_path_settles_and_holds_the_other_axes(demo_pid: StepRun) -> None:
    for joint in STEP_JOINTS:
        m = demo_pid.metrics[joint]
        assert m.settled and m.settling_time < 1.8 and m.final_error < 0.02, (joint, m)
        assert 0.05 < m.rise_time < 1.0 and m.overshoot < 30.0, (joint, m)
    cols = demo_pid.columns
    assert np.all(np.abs(cols["error3"]) < 1e-3) and np.all(np.abs(cols["error4"]) < 0.05)  # held


def ratio(campaign: dict[str, Any], metric: str) -> float:
    return float(campaign["adaptive"][metric]) / float(campaign["pid"][metric])


# What the seed000 campaign's quick point found (2 kg, the estimates 30 % low, the demo's gains; docs/host.md,
# "Campaigns"): joint 2, which joint 1's acceleration disturbs through H12, is where the adaptive law wins
# (max error after the transient x0.09 of PID's, rms x0.91, settling 0.76 vs 1.18 s); on joint 1, dominated
# by its own inertia (H11 = 6.1 kg m^2 with the reflected rotor), the rms error is level with a PID of the same
# bandwidth (omega_n 7.07 rad/s, zeta 1: x1.01), the final error smaller (x0.04), but the overshoot larger (max
# error after the transient x2.7): the seed's claim holds for joint 2, not for joint 1.
WINS = {2: {"max_error": 0.25, "rms_error": 0.95, "settling_time": 0.8}}  # adaptive / PID below these
LEVEL = {1: {"rms_error": (0.97, 1.05)}}  # adaptive / PID within these
LOSES = {1: {"max_error": 1.5}}  # adaptive / PID above these: where the adaptive law does not win
ALSO_WINS = {1: {"final_error": 0.5}}


@pytest.mark.timeout(600)
def test_where_the_adaptive_error_is_smaller_than_pid(campaign: dict[str, Any]) -> None:
    """Seed 000 Fig. 10 (joint 2), and joint 1's final error: the adaptive law's error is smaller than PID's."""
    for table in (WINS, ALSO_WINS):
        for joint, limits in table.items():
            for metric, most in limits.items():
                r = ratio(campaign, f"{metric}.{joint}")
                assert r < most, f"joint {joint}: adaptive {metric} x{r:.3f} of PID's (must be below {most})"


@pytest.mark.timeout(600)
def test_on_joint_1_the_adaptive_law_is_level_with_pid_and_overshoots_more(campaign: dict[str, Any]) -> None:
    """Seed 000 Fig. 8, not reproduced: on joint 1 the adaptive law is level in rms and loses in overshoot."""
    for joint, bounds in LEVEL.items():
        for metric, (lo, hi) in bounds.items():
            r = ratio(campaign, f"{metric}.{joint}")
            assert lo < r < hi, f"joint {joint}: adaptive {metric} x{r:.3f} of PID's (level: {lo}..{hi})"
    for joint, least in LOSES.items():
        for metric, lo in least.items():
            r = ratio(campaign, f"{metric}.{joint}")
            assert r > lo, f"joint {joint}: adaptive {metric} x{r:.3f} of PID's (it was above {lo})"


@pytest.mark.timeout(600)
def test_same_parameters_twice_are_bit_identical(campaign: dict[str, Any]) -> None:
    first, again = campaign["adaptive"], campaign["adaptive-again"]
    assert first["can_hash"] == again["can_hash"], "the CAN logs of two runs differ"
    logs = campaign["logs"]
    a, b = (logs[k].read_bytes() for k in ("adaptive", "adaptive-again"))
    # every SYNC, PDO and EMCY of 2.1 s: per sample SYNC, 4 RPDO1 and 4 TPDO1 (18,900), the rest on change
    assert len(a) > 400_000 and a.count(b"\n") > 18_900
    assert can_log_hash(logs["adaptive"]) == can_log_hash(logs["adaptive-again"])
    assert [ln.split(b" ", 2)[2] for ln in a.splitlines()] == [ln.split(b" ", 2)[2] for ln in b.splitlines()]
    for metric in ("max_error.1", "max_error.2", "rms_error.1", "a1_hat", "j2_hat"):
        assert first[metric] == again[metric], metric
    # and the controllers' runs really differ (the comparison is not between copies)
    assert campaign["pid"]["can_hash"] != first["can_hash"]
    # the recorder joined before every node: the log opens with each card's one NMT start of its
    # drive, then the drives' answers (a card that had seen its drive's boot-up would start it twice)
    frames = [ln.split(b" ", 2)[2] for ln in a.splitlines()]
    nmt = [f for f in frames if f.startswith(b"000#")]
    assert nmt == [b"000#01%02X R" % n for n in range(1, 5)], nmt
    assert frames[:4] == nmt


def test_logged_columns_are_consistent(demo_pid: StepRun) -> None:
    cols = demo_pid.columns
    assert np.allclose(cols["error1"], cols["setpoint1"] - cols["position1"])
    dt = np.diff(cols["t"])
    assert np.allclose(dt, 0.001) and cols["t"][0] == pytest.approx(demo_pid.t_step)
    assert Path(demo_pid.mat or "").exists() and Path(demo_pid.csv or "").exists()
