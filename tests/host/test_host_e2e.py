"""End to end: the 4-axis SCARA from its system file as real processes in lock-step time.

The seed 000 §5 experiment (1 rad step on joints 1 and 2, 2 kg payload, 1 ms) with PID, then with
the adaptive computed-torque controller, each downloaded by the host; then PID once more, to check
that the same system file gives bit-identical CAN logs and logged signals.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.io import loadmat

from hil.host.experiment import STEP_JOINTS, StepRun, compare, run_step
from hil.host.system import load_system

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, StepRun]:
    out = tmp_path_factory.mktemp("e2e")
    system = load_system("scara", name=f"e2e{os.getpid()}")
    done = {}
    # the repeated run is the adaptive one: it reads the other cards' exchange every sample, so it is the
    # one a race between cards would make differ
    for tag, controller in (("pid", "pid"), ("adaptive", "adaptive"), ("adaptive-again", "adaptive")):
        done[tag] = run_step(system, controller, out, tag=tag)
    return done


@pytest.mark.timeout(400)
def test_both_controllers_settle(runs: dict[str, StepRun]) -> None:
    for tag in ("pid", "adaptive"):
        for joint in STEP_JOINTS:
            m = runs[tag].metrics[joint]
            assert m.settled, f"{tag} joint {joint} does not settle: {m}"
            assert m.settling_time < 1.8 and m.final_error < 0.02, f"{tag} joint {joint}: {m}"
            assert 0.05 < m.rise_time < 1.0 and m.overshoot < 30.0, f"{tag} joint {joint}: {m}"
        cols = runs[tag].columns
        assert np.all(np.abs(cols["error3"]) < 1e-3) and np.all(np.abs(cols["error4"]) < 0.05), tag  # held


JOINT1_FINDING = (
    "honest finding, not the seed's: on joint 1 the adaptive controller is no better than a PID tuned to the same "
    "bandwidth (omega_n 7.07 rad/s, zeta 1): max error after the transient 0.0054 vs 0.0047 rad, rms 0.3068 vs "
    "0.3047 rad, only the final error is smaller (0.00073 vs 0.00090 rad). Joint 1 is dominated by its own inertia "
    "(H11 = 6.1 kg m^2 with the reflected rotor), so decoupling gains little there; joint 2, which joint 1's "
    "acceleration disturbs through H12, is where the adaptive law wins (see docs/host.md)"
)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("joint", [pytest.param(1, marks=pytest.mark.xfail(strict=True, reason=JOINT1_FINDING)), 2])
def test_adaptive_error_smaller_than_pid_under_the_payload(runs: dict[str, StepRun], joint: int) -> None:
    """Seed 000 Fig. 8 and 10: the adaptive controller's position error is smaller than PID's."""
    r = compare({"pid": runs["pid"], "adaptive": runs["adaptive"]})[joint]
    assert r["final"] < 1.0, f"joint {joint}: adaptive final error x{r['final']:.3f} of PID's"
    assert r["rms"] < 1.0, f"joint {joint}: adaptive rms error x{r['rms']:.3f} of PID's"
    assert r["max"] < 1.0, f"joint {joint}: adaptive max error after the transient x{r['max']:.3f} of PID's"


@pytest.mark.timeout(400)
def test_same_system_file_twice_is_bit_identical(runs: dict[str, StepRun]) -> None:
    first, again = runs["adaptive"], runs["adaptive-again"]
    assert first.can_log is not None and again.can_log is not None
    a, b = first.can_log.read_bytes(), again.can_log.read_bytes()
    # every SYNC, PDO and EMCY of 2.1 s: per sample SYNC, 4 RPDO1 and 4 TPDO1 (18,900), the rest on change
    assert len(a) > 400_000 and a.count(b"\n") > 18_900
    assert a == b, "the CAN logs of two runs differ"
    assert first.csv is not None and again.csv is not None
    assert first.csv.read_bytes() == again.csv.read_bytes(), "the logged signals differ"
    assert first.mat is not None and again.mat is not None
    ma, mb = loadmat(first.mat), loadmat(again.mat)
    names = [str(np.ravel(n)[0]) for n in np.ravel(ma["signals"])]
    assert "position1" in names and "error2" in names
    for name in names:
        assert np.array_equal(ma[name], mb[name]), name
    # and the controllers' runs really differ (the comparison is not between copies)
    assert runs["pid"].can_log is not None and runs["pid"].can_log.read_bytes() != a


def test_logged_columns_are_consistent(runs: dict[str, StepRun]) -> None:
    cols = runs["pid"].columns
    assert np.allclose(cols["error1"], cols["setpoint1"] - cols["position1"])
    dt = np.diff(cols["t"])
    assert np.allclose(dt, 0.001) and cols["t"][0] == pytest.approx(runs["pid"].t_step)
    assert Path(runs["pid"].mat or "").exists() and Path(runs["pid"].csv or "").exists()
