"""Every firmware model against an independent reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.linalg import solve_continuous_lyapunov

from firmware_models import FirmwareModel, ImageErrorCode, SampleInputs, cycle_budget, get_model
from firmware_models.adaptive import ESTIMATES, AdaptiveComputedTorqueModel
from firmware_models.current_pi import CurrentPiModel
from firmware_models.errors import ParameterError, SampleRateError, TransferError, UnstableDesignError
from firmware_models.pid import PidModel, ScheduledPdModel
from firmware_models.state_space import StateSpaceModel, design_state_space

T = 1e-3


def random_inputs(rng: np.random.Generator, n: int, scale: float = 0.05) -> list[SampleInputs]:
    out = []
    for k in range(n):
        out.append(
            SampleInputs(
                k,
                T,
                setpoint_position=float(rng.normal(0.0, scale)),
                setpoint_velocity=float(rng.normal(0.0, scale)),
                position=float(rng.normal(0.0, scale)),
                velocity=float(rng.normal(0.0, scale)),
            )
        )
    return out


# --- PID ------------------------------------------------------------------------------------------


def test_pid_against_the_direct_formula() -> None:
    params = {"kp": 37.3, "kd": 1.7, "ki": 12.5, "i_limit": 10.0, "u_max": 10.0}
    model = PidModel(params)
    p = model.p  # the quantised gains the card really has
    assert p["kp"] != params["kp"]  # 37.3 is not a Q16.16 number: quantised
    assert abs(p["kp"] - params["kp"]) <= 2**-17
    rng = np.random.default_rng(1)
    errors: list[float] = []
    for inp in random_inputs(rng, 500):
        out = model.step(inp)
        e = inp.setpoint_position - inp.position
        errors.append(e)
        direct = p["kp"] * e + p["kd"] * (inp.setpoint_velocity - inp.velocity) + p["ki"] * T * sum(errors)
        assert out.command_volts == pytest.approx(direct, rel=1e-12, abs=1e-12)
        assert not out.saturated
    assert model.samples == 500


def test_pid_integral_clamp_and_output_saturation() -> None:
    model = PidModel({"kp": 2.0, "kd": 0.0, "ki": 100.0, "i_limit": 1.5, "u_max": 3.0})
    inp = SampleInputs(0, T, setpoint_position=1.0, position=0.0)
    outs = [model.step(inp) for _ in range(100)]
    # the integral grows by ki*T*e = 0.1 V per sample until the clamp at 1.5 V
    assert [o.diagnostics["integral"] for o in outs[:3]] == pytest.approx([0.1, 0.2, 0.3])
    assert outs[-1].diagnostics["integral"] == 1.5
    # kp*e + I = 2.0 + 1.5 = 3.5 V exceeds u_max = 3.0 V: the output saturates
    assert outs[-1].command_volts == 3.0
    assert outs[-1].saturated
    assert outs[9].command_volts == pytest.approx(2.0 + 1.0) and not outs[9].saturated


def test_pid_output_saturates_at_u_max_both_signs() -> None:
    model = PidModel({"kp": 100.0, "u_max": 4.0})
    hi = model.step(SampleInputs(0, T, setpoint_position=1.0))
    lo = model.step(SampleInputs(1, T, setpoint_position=-1.0))
    assert (hi.command_volts, hi.saturated) == (4.0, True)
    assert (lo.command_volts, lo.saturated) == (-4.0, True)
    mid = model.step(SampleInputs(2, T, setpoint_position=0.01))
    assert mid.command_volts == pytest.approx(1.0) and not mid.saturated


def test_pid_clamp_reference_recursion() -> None:
    params = {"kp": 5.0, "kd": 0.5, "ki": 400.0, "i_limit": 0.75, "u_max": 2.5}
    model = PidModel(params)
    p = model.p
    rng = np.random.default_rng(2)
    integral = 0.0
    clamped = saturated = 0
    for inp in random_inputs(rng, 2000, scale=0.3):
        out = model.step(inp)
        e = inp.setpoint_position - inp.position
        integral = min(p["i_limit"], max(-p["i_limit"], integral + p["ki"] * T * e))
        clamped += abs(integral) == p["i_limit"]
        u = p["kp"] * e + p["kd"] * (inp.setpoint_velocity - inp.velocity) + integral
        saturated += abs(u) > p["u_max"]
        assert out.command_volts == pytest.approx(min(p["u_max"], max(-p["u_max"], u)), abs=1e-12)
    assert clamped > 0 and saturated > 0  # both limits were exercised


def test_pid_bumpless_transfer() -> None:
    old = PidModel({"kp": 30.0, "kd": 1.0, "ki": 50.0, "i_limit": 5.0})
    inp = SampleInputs(0, T, setpoint_position=0.2, position=0.15, velocity=0.1)
    for _ in range(50):
        last = old.step(inp).command_volts
    new = PidModel({"kp": 10.0, "kd": 0.5, "ki": 5.0, "i_limit": 5.0})
    new.transfer(inp, last)
    assert new.step(inp).command_volts == pytest.approx(last, abs=1e-9)
    # without the transfer the new model would jump
    assert abs(PidModel({"kp": 10.0, "kd": 0.5, "ki": 5.0}).step(inp).command_volts - last) > 0.1


# --- PD with two gain sets --------------------------------------------------------------------------


def test_pd_switches_gain_set_at_the_velocity_tolerance() -> None:
    params = {"kp_hi": 60.0, "kd_hi": 3.0, "kp_lo": 20.0, "kd_lo": 0.5, "v_tol": 0.25, "u_max": 10.0}
    model = ScheduledPdModel(params)
    p = model.p
    e, vd = 0.03, 0.4
    for w in (0.0, 0.1, 0.25, -0.25, 0.2500001, 0.3, -0.3, 1.0, -1.0):
        out = model.step(SampleInputs(0, T, setpoint_position=e, setpoint_velocity=vd, velocity=w))
        high = abs(w) > p["v_tol"]
        kp, kd = (p["kp_hi"], p["kd_hi"]) if high else (p["kp_lo"], p["kd_lo"])
        assert out.diagnostics["gain_set"] == (1.0 if high else 0.0), w
        assert out.command_volts == pytest.approx(kp * e + kd * (vd - w), abs=1e-12)


def test_pd_has_no_bumpless_transfer() -> None:
    model = ScheduledPdModel(ScheduledPdModel.example_params())
    with pytest.raises(TransferError) as info:
        model.transfer(SampleInputs(0, T), 1.0)
    assert info.value.code == ImageErrorCode.BUMPLESS_NOT_SUPPORTED


def test_pd_with_a_zero_gain_set_is_refused() -> None:
    params = ScheduledPdModel.example_params() | {"kp_lo": 0.0}
    with pytest.raises(UnstableDesignError) as info:
        ScheduledPdModel(params)
    assert info.value.code == ImageErrorCode.UNSTABLE_DESIGN


# --- state space ------------------------------------------------------------------------------------


def test_state_space_against_dlsim() -> None:
    kp, ki, kd, tau = 40.0, 20.0, 1.5, 0.005
    num, den = [kd + kp * tau, kp + ki * tau, ki], [tau, 1.0, 0.0]
    model = StateSpaceModel(design_state_space(num, den, T))
    a, b, c, d = model.matrices()
    rng = np.random.default_rng(3)
    inputs = random_inputs(rng, 1000, scale=0.002)
    errors = np.array([i.setpoint_position - i.position for i in inputs])
    _, y_ref, _ = signal.dlsim((a, b, c, d, T), errors)
    y = np.array([model.step(i).command_volts for i in inputs])
    assert np.max(np.abs(y_ref[:, 0])) < 10.0  # no saturation: the comparison is linear
    np.testing.assert_allclose(y, y_ref[:, 0], rtol=1e-9, atol=1e-9)


def test_state_space_design_keeps_the_transfer_function() -> None:
    num, den = [0.2, 40.1, 20.0], [0.005, 1.0, 0.0]
    model = StateSpaceModel(design_state_space(num, den, T))
    a, b, c, d = model.matrices()
    # the balanced, quantised realisation against cont2discrete of the transfer function itself
    numd_ref, dend_ref, _ = signal.cont2discrete((num, den), T, method="zoh")
    numd, dend = signal.ss2tf(a, b, c, d)
    np.testing.assert_allclose(dend, dend_ref / dend_ref[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(numd[0], np.ravel(numd_ref) / dend_ref[0], rtol=1e-4, atol=1e-3)
    assert model.stability() is not None and model.stability().stable  # type: ignore[union-attr]


def test_state_space_unstable_design_is_refused() -> None:
    params = design_state_space([1.0], [1.0, -5.0], T)  # pole at s = +5: z = e^{5T} > 1
    with pytest.raises(UnstableDesignError) as info:
        StateSpaceModel(params)
    assert info.value.code == ImageErrorCode.UNSTABLE_DESIGN
    StateSpaceModel(params, check=False)  # the check is what refuses it


def test_state_space_order_limits() -> None:
    with pytest.raises(ParameterError):
        design_state_space([1.0], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0], T)  # order 5
    params = design_state_space([1.0], [1.0, 2.0], T) | {"a22": 0.5}
    with pytest.raises(ParameterError):
        StateSpaceModel(params)  # an entry beyond the order


# --- adaptive computed torque -------------------------------------------------------------------


class NumpyAdaptiveReference:
    """Craig-Hsu-Sastry adaptive computed torque for a planar 2-link arm, written with numpy."""

    def __init__(self, p: dict[str, float], period: float) -> None:
        self.kp = np.diag([p["kp1"], p["kp2"]])
        self.kv = np.diag([p["kv1"], p["kv2"]])
        a = np.block([[np.zeros((2, 2)), np.eye(2)], [-self.kp, -self.kv]])
        self.P = solve_continuous_lyapunov(a.T, -p["q"] * np.eye(4))
        self.B = np.vstack([np.zeros((2, 2)), np.eye(2)])
        self.gamma = np.diag([p[f"gamma_{n}"] for n in ESTIMATES])
        self.nu = np.array([p[f"{n}_hat"] for n in ESTIMATES])
        self.T = period
        self.alpha = period / (p["acc_tau"] + period)
        self.acc = np.zeros(2)
        self.prev: np.ndarray | None = None

    @staticmethod
    def h_matrix(nu: np.ndarray, q2: float) -> np.ndarray:
        a1, a2, a3 = nu[:3]
        return np.array([[a1 + 2 * a2 * np.cos(q2), a3 + a2 * np.cos(q2)], [a3 + a2 * np.cos(q2), a3]])

    @staticmethod
    def regressor(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        c, s = np.cos(q[1]), np.sin(q[1])
        return np.array(
            [
                [qdd[0], c * (2 * qdd[0] + qdd[1]) - s * (2 * qd[0] * qd[1] + qd[1] ** 2), qdd[1], qd[0], 0.0,
                 np.sign(qd[0]), 0.0],
                [0.0, c * qdd[0] + s * qd[0] ** 2, qdd[0] + qdd[1], 0.0, qd[1], 0.0, np.sign(qd[1])],
            ]
        )

    def step(self, q: np.ndarray, qd: np.ndarray, r: np.ndarray, rd: np.ndarray, rdd: np.ndarray) -> np.ndarray:
        e, ed = r - q, rd - qd
        h = self.h_matrix(self.nu, q[1])
        # the torque with estimates: H^ v + n^, where n^ is the regressor at zero acceleration
        v = rdd + self.kv @ ed + self.kp @ e
        tau = h @ v + self.regressor(q, qd, np.zeros(2)) @ self.nu
        if self.prev is not None:
            self.acc = self.acc + self.alpha * ((qd - self.prev) / self.T - self.acc)
        self.prev = qd.copy()
        x = np.concatenate([e, ed])
        w = self.regressor(q, qd, self.acc)
        new = self.nu + self.T * self.gamma @ w.T @ np.linalg.solve(h, self.B.T @ self.P @ x)
        new = np.clip(new, 0.0, 1000.0)
        if new[2] > 0 and new[2] * (new[0] - new[2]) - new[1] ** 2 >= 1e-6:
            self.nu = new
        return tau


def adaptive_inputs(k: int, axis: int, q: np.ndarray, qd: np.ndarray, r: np.ndarray, rd: np.ndarray,
                    rdd: np.ndarray) -> SampleInputs:
    i = axis - 1
    return SampleInputs(
        k, T, float(r[i]), float(rd[i]), float(rdd[i]), float(q[i]), float(qd[i]), axis,
        tuple(map(float, q)), tuple(map(float, qd)),
        tuple(map(float, r)), tuple(map(float, rd)), tuple(map(float, rdd)),
    )


def test_lyapunov_p_solves_the_equation() -> None:
    model = AdaptiveComputedTorqueModel(AdaptiveComputedTorqueModel.example_params())
    p = model.p
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.diag([p["kp1"], p["kp2"]]), -np.diag([p["kv1"], p["kv2"]])]])
    np.testing.assert_allclose(a.T @ model.P + model.P @ a, -p["q"] * np.eye(4), atol=1e-9)
    assert np.all(np.linalg.eigvalsh(model.P) > 0)


def test_adaptive_law_against_numpy_reference() -> None:
    params = AdaptiveComputedTorqueModel.example_params() | {"u_max": 10.0, "k_volt": 0.01}
    cards = [AdaptiveComputedTorqueModel(params), AdaptiveComputedTorqueModel(params)]
    ref = NumpyAdaptiveReference(cards[0].p, T)
    rng = np.random.default_rng(4)
    for k in range(400):
        t = k * T
        r = np.array([0.5 * math.sin(2 * t), 0.4 * math.cos(3 * t)])
        rd = np.array([1.0 * math.cos(2 * t), -1.2 * math.sin(3 * t)])
        rdd = np.array([-2.0 * math.sin(2 * t), -3.6 * math.cos(3 * t)])
        q = r + rng.normal(0, 0.02, 2)
        qd = rd + rng.normal(0, 0.1, 2)
        tau_ref = ref.step(q, qd, r, rd, rdd)
        for axis, card in enumerate(cards, start=1):
            out = card.step(adaptive_inputs(k, axis, q, qd, r, rd, rdd))
            assert out.command == pytest.approx(tau_ref[axis - 1], rel=1e-9, abs=1e-9)
            assert out.command_volts == pytest.approx(
                max(-10.0, min(10.0, card.p["k_volt"] * tau_ref[axis - 1])), rel=1e-9, abs=1e-9
            )
        est = np.array([cards[0].state()[f"{n}_hat"] for n in ESTIMATES])
        np.testing.assert_allclose(est, ref.nu, rtol=1e-9, atol=1e-12)
    assert cards[0].state() == cards[1].state()  # both cards' estimates evolve identically
    assert not np.allclose(ref.nu, [cards[0].p[f"{n}_hat"] for n in ESTIMATES])  # they did adapt


def two_link_plant_rms_error(gamma_scale: float, seconds: float = 12.0) -> float:
    """Closed loop on the true planar 2-link arm; RMS tracking error over the last 2 s."""
    true = AdaptiveComputedTorqueModel.example_params()
    nu_true = np.array([true[f"{n}_hat"] / 0.8 if n.startswith("a") else true[f"{n}_hat"] for n in ESTIMATES])
    params = true | {f"{n}_hat": 0.5 * v for n, v in zip(ESTIMATES, nu_true, strict=True)}
    params |= {f"gamma_{n}": params[f"gamma_{n}"] * gamma_scale for n in ESTIMATES}
    params |= {"kp1": 25.0, "kp2": 25.0, "kv1": 10.0, "kv2": 10.0, "k_volt": 0.0}
    card = AdaptiveComputedTorqueModel(params)
    q, qd = np.zeros(2), np.zeros(2)
    errs = []
    n = int(seconds / T)
    for k in range(n):
        t = k * T
        r = np.array([0.8 * math.sin(1.5 * t), 0.6 * math.sin(2.5 * t)])
        rd = np.array([1.2 * math.cos(1.5 * t), 1.5 * math.cos(2.5 * t)])
        rdd = np.array([-1.8 * math.sin(1.5 * t), -3.75 * math.sin(2.5 * t)])
        tau = card.step(adaptive_inputs(k, 1, q, qd, r, rd, rdd)).diagnostics
        torque = np.array([tau["tau1"], tau["tau2"]])
        for _ in range(4):  # the plant at T/4, semi-implicit Euler
            h = NumpyAdaptiveReference.h_matrix(nu_true, q[1])
            nvec = NumpyAdaptiveReference.regressor(q, qd, np.zeros(2)) @ nu_true
            qdd = np.linalg.solve(h, torque - nvec)
            qd = qd + qdd * T / 4
            q = q + qd * T / 4
        if k >= n - int(2.0 / T):
            errs.append(np.sum((r - q) ** 2))
    return float(np.sqrt(np.mean(errs)))


@pytest.mark.slow
def test_adaptation_reduces_tracking_error_on_the_true_arm() -> None:
    """The sign of the update law: with adaptation the error must be smaller than without."""
    fixed = two_link_plant_rms_error(0.0)
    adaptive = two_link_plant_rms_error(20.0)
    assert adaptive < 0.5 * fixed, (adaptive, fixed)


def test_adaptive_alone_takes_the_other_joint_at_rest() -> None:
    params = AdaptiveComputedTorqueModel.example_params()
    alone, coupled = AdaptiveComputedTorqueModel(params), AdaptiveComputedTorqueModel(params)
    for k in range(50):
        own = SampleInputs(k, T, 0.2, 0.1, 0.0, 0.15, 0.05 * k, axis=2)
        zeros = (0.0, 0.0)
        both = SampleInputs(k, T, 0.2, 0.1, 0.0, 0.15, 0.05 * k, 2, zeros, zeros, zeros, zeros, zeros)
        assert alone.step(own).command == coupled.step(both).command
    assert alone.state() == coupled.state()


def test_adaptive_refuses_an_indefinite_inertia_estimate() -> None:
    params = AdaptiveComputedTorqueModel.example_params() | {"a2_hat": 5.0}
    with pytest.raises(UnstableDesignError):
        AdaptiveComputedTorqueModel(params)


def test_overrun_reported_when_cycles_exceed_the_budget() -> None:
    assert cycle_budget(1e-3) == 20_000
    params = AdaptiveComputedTorqueModel.example_params()
    ok = AdaptiveComputedTorqueModel(params, 1e-3)
    fast = AdaptiveComputedTorqueModel(params, 1e-4)  # 2,000 cycles available, 2,400 declared
    assert fast.budget == 2000 and fast.cycle_cost() > fast.budget
    inp = SampleInputs(0, 1e-4, joint_positions=(0.0, 0.0), joint_velocities=(0.0, 0.0),
                       joint_setpoint_positions=(0.0, 0.0), joint_setpoint_velocities=(0.0, 0.0),
                       joint_setpoint_accelerations=(0.0, 0.0))
    assert fast.step(inp).overrun and fast.overruns == 1
    assert not ok.step(inp).overrun and ok.overruns == 0


# --- current PI and PWM -------------------------------------------------------------------------


def test_current_pi_against_formula_and_pwm_counts() -> None:
    params = CurrentPiModel.example_params() | {"mode": 0, "kp": 3.0, "ki": 2000.0, "i_limit": 6.0}
    model = CurrentPiModel(params)
    p, period = model.p, model.sample_period
    assert period == 1 / 8000
    rng = np.random.default_rng(5)
    integral = 0.0
    seen_rev = seen_sat = seen_regen = False
    for k in range(3000):
        i_cmd, i_meas, w = (float(x) for x in rng.normal(0, [4.0, 4.0, 20.0]))
        out = model.step(SampleInputs(k, period, velocity=w, setpoint_current=i_cmd, current=i_meas))
        e = i_cmd - i_meas
        integral = min(p["i_limit"], max(-p["i_limit"], integral + p["ki"] * period * e))
        v = p["kp"] * e + integral + p["ke"] * w
        counts = min(255, math.floor(255 * abs(v) / p["v_bus"] + 0.5))
        assert out.pwm == counts
        assert out.pwm_reverse == (v < 0 and counts > 0)
        assert out.command == pytest.approx(math.copysign(counts, v) * p["v_bus"] / 255)
        assert out.saturated == (255 * abs(v) / p["v_bus"] >= 255.5)
        assert out.diagnostics["regen"] == float(i_cmd * w < 0)
        assert out.command_volts == 0.0  # it drives the PWM amplifier, not the D/A
        seen_rev |= out.pwm_reverse
        seen_sat |= out.saturated
        seen_regen |= bool(out.diagnostics["regen"])
    assert seen_rev and seen_sat and seen_regen


def test_voltage_mode_drops_pwm_to_zero_in_regeneration() -> None:
    base = CurrentPiModel.example_params() | {"mode": 1, "kv_pwm": 4.0, "kt_pwm": 1.5}
    seed_fw = CurrentPiModel(base | {"regen_dropout": 1})
    fixed_fw = CurrentPiModel(base | {"regen_dropout": 0})
    p = seed_fw.p
    for w_cmd, tau in [(5.0, 2.0), (5.0, -2.0), (-5.0, 2.0), (-5.0, -2.0), (0.0, 3.0), (80.0, 1.0)]:
        inp = SampleInputs(0, seed_fw.sample_period, setpoint_velocity=w_cmd, setpoint_current=tau)
        counts = p["kv_pwm"] * w_cmd + p["kt_pwm"] * tau
        expected = min(255, math.floor(abs(counts) + 0.5))
        regen = tau * w_cmd < 0
        a, b = seed_fw.step(inp), fixed_fw.step(inp)
        assert b.pwm == expected
        assert a.pwm == (0 if regen else expected)
        assert a.diagnostics["dropout"] == float(regen)
        assert b.diagnostics["dropout"] == 0.0


def test_current_pi_bumpless() -> None:
    params = CurrentPiModel.example_params()
    model = CurrentPiModel(params)
    inp = SampleInputs(0, model.sample_period, velocity=3.0, setpoint_current=1.0, current=0.8)
    model.transfer(inp, 12.0)
    assert model.step(inp).command == pytest.approx(12.0, abs=48.0 / 255)  # within one PWM count


# --- the contract every model honours -------------------------------------------------------------


@pytest.mark.parametrize("name", ["pid", "pd_sched", "state_space", "adaptive_ct", "current_pi"])
def test_parameter_rules(name: str) -> None:
    cls: type[FirmwareModel] = get_model(name)
    params = cls.example_params()
    model = cls(params)
    assert model.cycle_cost() > 0
    assert model.cycle_cost() <= cycle_budget(model.sample_period)
    with pytest.raises(ParameterError) as info:
        cls(params | {"no_such_param": 1.0})
    assert info.value.code == ImageErrorCode.UNKNOWN_PARAMETER
    required = next(s.name for s in cls.parameters if s.default is None)
    with pytest.raises(ParameterError) as info:
        cls({k: v for k, v in params.items() if k != required})
    assert info.value.code == ImageErrorCode.MISSING_PARAMETER
    spec = cls.param_spec(required)
    with pytest.raises(ParameterError) as info:
        cls(params | {required: spec.maximum + 1.0})
    assert info.value.code == ImageErrorCode.OUT_OF_RANGE
    with pytest.raises(SampleRateError) as sinfo:
        cls(params, cls.sample_period_range[1] * 2)
    assert sinfo.value.code == ImageErrorCode.UNSUPPORTED_SAMPLE_RATE
    # raw and physical views agree
    for pv in model.params.values():
        assert pv.phys == pv.raw / (1 << pv.spec.fmt.frac_bits)
        assert pv.spec.name in pv.desc


@pytest.mark.parametrize("name", ["pid", "pd_sched", "state_space", "adaptive_ct", "current_pi"])
def test_reset_restores_the_initial_state(name: str) -> None:
    cls = get_model(name)
    model = cls(cls.example_params())
    inp = SampleInputs(0, model.sample_period, setpoint_position=0.3, setpoint_current=2.0, velocity=0.5,
                       joint_positions=(0.1, 0.2), joint_velocities=(0.5, 0.1), joint_setpoint_positions=(0.3, 0.0),
                       joint_setpoint_velocities=(0.0, 0.0), joint_setpoint_accelerations=(0.0, 0.0))
    first = model.step(inp)
    for _ in range(20):
        model.step(inp)
    model.reset()
    assert model.samples == 0
    again = model.step(inp)
    assert again.command == first.command


def test_one_parameter_check_for_the_constructor_from_raw_and_encode_parameters() -> None:
    params = PidModel.example_params()
    raw = PidModel(params).params.raw()
    assert PidModel.encode_parameters(params) == raw == PidModel.from_raw(raw).params.raw()
    assert PidModel.encode_parameters({"kp": 1.0}) == PidModel({"kp": 1.0}).params.raw()  # defaults filled in
    for call in (PidModel, PidModel.encode_parameters, PidModel.from_raw):
        with pytest.raises(ParameterError) as unknown:
            call({**raw, "nope": 1})
        assert unknown.value.code == ImageErrorCode.UNKNOWN_PARAMETER
    for call in (PidModel, PidModel.encode_parameters):
        with pytest.raises(ParameterError) as missing:
            call({"kd": 1.0})
        assert missing.value.code == ImageErrorCode.MISSING_PARAMETER
    with pytest.raises(ParameterError) as no_default:
        PidModel.from_raw({k: v for k, v in raw.items() if k != "u_max"})  # an image carries every parameter
    assert no_default.value.code == ImageErrorCode.MISSING_PARAMETER
    with pytest.raises(ParameterError) as out:
        PidModel.encode_parameters({**params, "u_max": 20.0})
    assert out.value.code == ImageErrorCode.OUT_OF_RANGE
    assert PidModel.encode_parameters({**params, "u_max": 20.0}, check_range=False)["u_max"] == 20 * 256  # Q8.8
    with pytest.raises(ParameterError):
        PidModel.encode_parameters({**params, "u_max": 1e9}, check_range=False)  # not even its format
