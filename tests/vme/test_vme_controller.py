"""The VME cage's controller (§5.3): eq. 1 with Ki = 0, the two gain sets switched on the velocity
tolerance, the model's feedforward; eq. 2 in voltage mode with the desired velocity as the command."""

from __future__ import annotations

import pytest

from hil.memory import DriveMode
from hil.uniq.params import TORQUE_LSB, VELOCITY_LSB
from hil.vme.modules import (
    ArmModel,
    Controller,
    ControllerConfig,
    Gains,
    GlobalStorage,
    VelocitySource,
)

REST = (0.0, 0.0, 0.0)  # shoulder and forearm horizontal: the most gravity


def storage(qd: float, q: float, wd: float, w: float) -> GlobalStorage:
    g = GlobalStorage(1)
    g.qd, g.q, g.wd, g.w_observer = [qd], [q], [wd], [w]
    return g


def test_eq1_switches_gain_sets_on_the_velocity_tolerance_and_adds_the_models_torque() -> None:
    model = ArmModel(15.0, REST)
    cfg = ControllerConfig(DriveMode.CURRENT, [Gains(4000.0, 300.0)], [Gains(1000.0, 50.0)], tolerance=0.1,
                           velocity=VelocitySource.OBSERVER)
    ctl = Controller(cfg, model, [2])  # the elbow
    slow = storage(0.01, 0.0, 0.05, 0.0)
    (tau_word, mode, vel), = ctl.run(slow)
    gravity = model.inverse(list(REST), [0.0, 0.0, 0.05], [0.0] * 3)[2]
    assert mode == DriveMode.CURRENT and vel == 0
    assert tau_word * TORQUE_LSB == pytest.approx(1000 * 0.01 + 50 * 0.05 + gravity, abs=TORQUE_LSB)
    assert not slow.high_gains[0] and gravity > 70  # 15 kg at 1 m: the elbow's gravity dominates
    fast = storage(0.01, 0.0, 0.5, 0.4)
    (tau_word, _, _), = ctl.run(fast)
    ff = model.inverse(list(REST), [0.0, 0.0, 0.5], [0.0] * 3)[2]
    assert fast.high_gains[0]
    assert tau_word * TORQUE_LSB == pytest.approx(4000 * 0.01 + 300 * 0.1 + ff, abs=TORQUE_LSB)


def test_eq2_is_kp_alone_with_the_desired_velocity_as_the_command() -> None:
    cfg = ControllerConfig(DriveMode.VOLTAGE, [Gains(300.0, 999.0)], [Gains(300.0, 999.0)])
    ctl = Controller(cfg, ArmModel(15.0, REST), [2])
    (tau_word, mode, vel), = ctl.run(storage(0.02, 0.0, 0.75, 0.0))
    assert mode == DriveMode.VOLTAGE
    assert tau_word * TORQUE_LSB == pytest.approx(300 * 0.02, abs=TORQUE_LSB)  # no Kd, no feedforward
    assert vel * VELOCITY_LSB == pytest.approx(0.75, abs=VELOCITY_LSB)


def test_the_torque_is_clamped_to_the_cards_limit() -> None:
    cfg = ControllerConfig(DriveMode.CURRENT, [Gains(1e5)], [Gains(1e5)], feedforward=False)
    (tau_word, _, _), = Controller(cfg, ArmModel(15.0, REST), [2]).run(storage(-1.0, 0.0, 0.0, 0.0))
    assert tau_word * TORQUE_LSB == pytest.approx(-400.0)
