"""Seed 002's findings from the emulated system (§5-§7): plant, amplifiers, UNIQ cards and the VME cage as
processes in lock-step, the runs of ``hil demo uniq`` (hil/cli/uniq_demo.py; parameters in docs/uniq.md).
Each tracking run is 5.2 s of bus time on shoulder and elbow; every run is made once per module."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.cli import uniq_demo as demo
from hil.cli.uniq_runs import Result, run

Runner = Callable[[str], Result]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Runner]:
    out = tmp_path_factory.mktemp("vme-findings")
    exps = demo.runs()
    done: dict[str, Result] = {}

    def get(key: str) -> Result:
        if key not in done:
            done[key] = run(exps[key], out)
        return done[key]

    yield get


def tracked(runs: Runner, key: str) -> dict[str, Any]:
    mat = runs(key).mat
    assert mat is not None
    return demo.tracking(mat)


@pytest.mark.slow
def test_elbow_tracking_current_control_of_the_order_of_0_0104_rad(runs: Runner) -> None:
    err = tracked(runs, "current")["max_error_rad"]
    assert 0.0104 / 2 <= err <= 0.0104 * 2, err  # Fig. 5


@pytest.mark.slow
def test_the_observer_velocity_follows_the_raw_one_and_is_smoother_under_current_control(runs: Runner) -> None:
    import numpy as np
    from scipy.io import loadmat

    mat = runs("current").mat
    assert mat is not None
    d = loadmat(mat)
    raw, obs = d["w_raw"][:, 1], d["w_observer"][:, 1]
    assert np.abs(raw).max() > 1.0  # the elbow moved
    assert np.sqrt(np.mean((raw - obs) ** 2)) < 0.02  # rad/s: the same velocity
    assert np.std(np.diff(obs)) < np.std(np.diff(raw))  # §4.1: "much smoother"


@pytest.mark.slow
def test_voltage_control_tracks_worse_of_the_order_of_0_0424_rad_and_drops_out_on_negative_torque(
        runs: Runner) -> None:
    v, c = tracked(runs, "voltage"), tracked(runs, "current")
    assert 0.0424 / 2 <= v["max_error_rad"] <= 0.0424 * 2, v["max_error_rad"]  # Fig. 6
    assert v["max_error_rad"] > c["max_error_rad"]
    # Fig. 7: the PWM drops to zero whenever the torque command becomes negative
    assert v["dropouts"] >= 5 and v["negative_fraction"] >= 0.9, (v["dropouts"], v["negative_fraction"])
    assert "dropouts=0 " not in runs("voltage").lines["uniq3"]  # the card saw them too (REGEN_DROPOUT)


@pytest.mark.slow
def test_the_fixed_routine_never_drops_out_and_tracks_better(runs: Runner) -> None:
    f, v = tracked(runs, "fixed"), tracked(runs, "voltage")
    assert f["dropouts"] == 0 and f["dropout_samples"] == 0
    assert "dropouts=0 " in runs("fixed").lines["uniq3"]
    assert f["max_error_rad"] < v["max_error_rad"]


@pytest.mark.slow
def test_gain_x20_drops_out_more_with_an_error_between_current_and_voltage_control(runs: Runner) -> None:
    g, v, c = tracked(runs, "gain20"), tracked(runs, "voltage"), tracked(runs, "current")
    assert g["dropouts"] > v["dropouts"]  # §6: "the number of dropouts increases"
    assert c["max_error_rad"] < g["max_error_rad"] < v["max_error_rad"]  # paper: 0.0234 between 0.0104, 0.0424


def test_pwm_count_for_maximum_torque_at_zero_velocity_is_24_pm_3(runs: Runner) -> None:
    assert 21 <= demo.first_count(runs("pwm24")) <= 27  # §7.2


@pytest.mark.slow
def test_sampled_current_misrepresents_the_true_one_and_2L_5f_cuts_the_ripple_to_a_tenth(runs: Runner) -> None:
    base = demo.current_readings(runs("fig4"))
    pp = demo.ripple_pp(base["duty"])
    assert 0.3 * pp / 12**0.5 < base["rms_error_A"] < 2.0 * pp / 12**0.5, (base, pp)  # Fig. 4: of the ripple's order
    ratio = demo.current_readings(runs("whatif"))["rms_error_A"] / base["rms_error_A"]
    assert 0.07 <= ratio <= 0.14, ratio  # §7.1: "reduced to one-tenth"


@pytest.mark.slow
def test_two_lock_step_runs_of_the_cage_are_bit_identical(tmp_path: Path) -> None:
    from dataclasses import replace

    import numpy as np
    from scipy.io import loadmat

    from hil.memory.layout import MoveKind
    from hil.vme.request import MoveRequest
    from hil.vme.trajectory import Limits

    # the voltage run holding its start pose, and a move the host requests at bus time 0 (the trajectory module
    # takes it at its first period): the same request at the same bus time gives the same run
    lim = (Limits(1.5, 5.0, 50.0),) * 3
    stops = ((-2.9, 2.9), (-1.7, 1.7), (-2.7, 2.7))
    move = MoveRequest(MoveKind.JOINT, (demo.ELBOW,), 1, lim, stops, (0.0, 0.0, -0.3))
    held = ["--mode", "voltage", "--kp", ",".join(repr(k) for k in demo.VOLTAGE_KP)]
    exp = replace(demo.runs()["voltage"], duration=0.4, listen_amp=True, vme=held, request=move.words())
    a = run(replace(exp, name="same-a"), tmp_path)
    b = run(replace(exp, name="same-b"), tmp_path)
    fa = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in a.amp_frames]
    fb = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in b.amp_frames]
    assert len(fa) > 3000 and fa == fb
    assert a.mat is not None and b.mat is not None
    da, db = loadmat(a.mat), loadmat(b.mat)
    for key in ("q", "tau", "pwm", "w_observer"):
        assert np.array_equal(da[key], db[key]), key
    assert da["qd"][-1, 1] - da["qd"][0, 1] > 0.1  # the requested move played (from -0.6 towards -0.3)


@pytest.mark.slow
def test_the_module_processes_follow_the_one_process_cage_to_the_records_rounding(tmp_path: Path) -> None:
    """The six support-module processes (exchanging micro-unit integers through the VME region) against the
    one-process cage (floats): the same run within the rounding's effect, and not bit for bit (the records
    are really what the controller computed on)."""
    from dataclasses import replace

    import numpy as np
    from scipy.io import loadmat

    exp = replace(demo.runs()["current"], duration=0.3)
    split, one = (loadmat(run(replace(exp, name=f"cage-{s}", split=s), tmp_path).mat or Path()) for s in (True, False))
    assert split["q"].shape == one["q"].shape == (299, 2)
    assert np.max(np.abs(split["qd"] - one["qd"])) <= 0.5e-6  # the trajectory's record: 1 urad counts
    assert np.max(np.abs(split["q"] - one["q"])) < 2e-5  # rad
    assert np.max(np.abs(split["tau"] - one["tau"])) < 0.5  # N*m (the hold is ~100 N*m)
    assert not np.array_equal(split["tau"], one["tau"])
