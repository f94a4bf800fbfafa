"""The plant models against an independent Lagrange model, energy, gravity, stops and gears."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plant_lagrange import Mechanism, scara_mechanism, uniq_mechanism
from scipy.integrate import solve_ivp

from hil.errors import ConfigError
from hil.plant import Plant, Scara, Uniq, registry
from hil.plant.model import AxisParams, Model


def reference(model: Model) -> Mechanism:
    fields = dataclasses.asdict(model.params)  # type: ignore[attr-defined]
    if isinstance(model, Scara):
        return scara_mechanism(**fields, reflected=model.reflected)
    return uniq_mechanism(**fields, reflected=model.reflected)


MODELS = [
    pytest.param(lambda: Scara(), id="scara"),
    pytest.param(lambda: Scara(payload=0.0, rotor_inertia=[3e-5, 2e-5, 1e-5, 1e-5]), id="scara-rotors"),
    pytest.param(lambda: Uniq(), id="uniq"),
    pytest.param(lambda: Uniq(payload=0.0, rotor_inertia=[0.0, 0.0, 0.0]), id="uniq-bare"),
]

angles = st.floats(-math.pi, math.pi, allow_nan=False)
speeds = st.floats(-3.0, 3.0, allow_nan=False)


def config(model: Model, data: st.DataObject) -> tuple[np.ndarray, np.ndarray]:
    q = np.array([data.draw(st.floats(a.lower, a.upper)) for a in model.axes])
    v = np.array([data.draw(speeds) for _ in model.axes])
    return q, v


@pytest.mark.parametrize("make", MODELS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_mass_matrix_is_symmetric_positive_definite_and_matches_lagrange(make, data: st.DataObject) -> None:
    model = make()
    q, _ = config(model, data)
    m = np.array(model.mass_matrix(list(q)))
    assert np.array_equal(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 1e-4
    np.testing.assert_allclose(m, reference(model).mass_matrix(q), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("make", MODELS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_coriolis_and_gravity_match_lagrange(make, data: st.DataObject) -> None:
    model = make()
    q, v = config(model, data)
    ref = reference(model)
    expected = ref.coriolis(q, v) + ref.gravity_forces(q)
    np.testing.assert_allclose(model.bias(list(q), list(v)), expected, rtol=1e-7, atol=1e-7)
    assert model.potential(list(q)) == pytest.approx(ref.potential(q), abs=1e-9)
    tau = np.array([data.draw(st.floats(-50, 50)) for _ in model.axes])
    np.testing.assert_allclose(
        model.free_acceleration(list(q), list(v), list(tau)), ref.acceleration(q, v, tau), rtol=1e-7, atol=1e-6
    )


@settings(max_examples=50, deadline=None)
@given(q=st.tuples(angles, angles, st.floats(0.0, 0.175), angles))
def test_gravity_acts_only_on_the_scara_prismatic_axis(q: tuple[float, float, float, float]) -> None:
    model = Scara()
    b = model.bias(list(q), [0.0] * 4)
    assert b[0] == b[1] == b[3] == 0.0
    assert b[2] == pytest.approx(-(3.0 + 1.0 + 2.0) * 9.80665)


@settings(max_examples=50, deadline=None)
@given(q=st.tuples(angles, st.floats(-1.5, 1.5), st.floats(-2.5, 2.5)))
def test_gravity_acts_on_the_uniq_shoulder_and_elbow_not_its_waist(q: tuple[float, float, float]) -> None:
    model = Uniq()
    b = model.bias(list(q), [0.0] * 3)
    assert b[0] == 0.0
    ref = reference(model).gravity_forces(np.array(q))
    np.testing.assert_allclose(b, ref, atol=1e-9)
    # with the elbow straight the shoulder carries the whole arm's weight (bent, the two links' moments
    # about it can cancel, as at q = (0, 1.14, 1.19))
    straight = model.bias([q[0], q[1], 0.0], [0.0] * 3)
    assert abs(straight[1]) > 1.0 or abs(math.cos(q[1])) < 0.2


def test_released_scara_moves_only_along_d3_and_uniq_falls_without_turning_its_waist() -> None:
    scara = Plant(Scara(), q0=[0.3, -0.4, 0.0, 0.2])
    scara.advance(0.1)
    assert scara.q[:2] == [0.3, -0.4] and scara.q[3] == 0.2
    assert scara.v[0] == scara.v[1] == scara.v[3] == 0.0
    assert scara.q[2] > 0.01  # d3 is positive downwards: the quill drops
    uniq = Plant(Uniq(), q0=[0.5, 0.2, 0.3])
    uniq.advance(0.1)
    assert uniq.q[0] == 0.5 and uniq.v[0] == 0.0
    assert uniq.q[1] < 0.2 and uniq.v[1] < 0.0


@pytest.mark.parametrize(
    ("make", "q0", "v0", "seconds", "tolerance"),
    [
        (lambda: Scara(), [0.1, 1.0, 0.05, -0.3], [2.0, -3.0, 0.2, 5.0], 5.0, 1e-9),
        (lambda: Uniq(), [0.1, 0.3, -1.0], [1.0, -1.0, 2.0], 5.0, 1e-9),
    ],
    ids=["scara", "uniq"],
)
def test_energy_is_conserved_without_friction_and_stops(make, q0, v0, seconds: float, tolerance: float) -> None:
    """RK4 at 0.25 ms, 1 ms samples: |E(t) - E(0)| / E_scale below ``tolerance`` over ``seconds``."""
    plant = Plant(make(), friction=False, stops=False, q0=q0, v0=v0)
    e0 = plant.energy()
    scale = plant.model.kinetic(plant.q, plant.v)
    worst = 0.0
    for _ in range(int(seconds * 1000)):
        plant.advance(1e-3)
        worst = max(worst, abs(plant.energy() - e0))
    assert worst / scale < tolerance
    assert abs(plant.energy() - e0) / scale < tolerance


STEPS = [
    pytest.param(Scara, [0.2, 0.5, 0.05, 0.0], [0.05, -0.04, 0.35, 0.001], id="scara"),
    pytest.param(lambda **kw: Scara(rotor_inertia=[3e-5, 2e-5, 1e-5, 1e-5], **kw), [0.0, 1.2, 0.1, 0.3],
                 [0.2, 0.1, 0.2, -0.05], id="scara-rotors"),
    pytest.param(Uniq, [0.0, 0.2, 0.4], [0.5, 1.8, 0.6], id="uniq"),
]


def without_coulomb(make):  # type: ignore[no-untyped-def]
    axes = [dataclasses.replace(a, coulomb=0.0) for a in make().axes]
    return lambda: make(axes=axes)


@pytest.mark.parametrize(
    ("coulomb", "atol_q", "atol_v"),
    [
        pytest.param(False, 1e-8, 1e-7, id="viscous"),
        pytest.param(True, 2e-5, 5e-5, id="viscous+coulomb"),
    ],
)
@pytest.mark.parametrize(("make", "q0", "torques"), STEPS)
@pytest.mark.slow
def test_torque_step_matches_an_independent_integration(make, q0, torques, coulomb, atol_q, atol_v) -> None:
    """A motor torque step from rest: the plant's RK4 (0.25 ms sub-steps, 1 ms samples) against
    solve_ivp (DOP853, rtol 1e-10, atol 1e-12) on the independent Lagrange model with the same
    friction law, over 0.5 s, joint side. Rigid body + viscous friction: within 1e-8 rad, 1e-7 rad/s.
    With the smooth Coulomb law the break-away from rest happens within one sub-step (v_c / a is
    ~0.1 ms), which a fixed step cannot resolve: within 2e-5 rad, 5e-5 rad/s (measured 1.2e-5, 2.6e-5)."""
    model = make() if coulomb else without_coulomb(make)()
    plant = Plant(model, stops=False, q0=q0)
    for i, t in enumerate(torques):
        plant.set_motor_torque(i, t)
    ref = reference(model)
    tau = np.array([t / a.ratio for t, a in zip(torques, model.axes, strict=True)])
    fv = np.array([a.viscous for a in model.axes])
    fc = np.array([a.coulomb for a in model.axes])
    vc = np.array([a.coulomb_velocity for a in model.axes])

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        n = model.n
        q, v = y[:n], y[n:]
        return np.concatenate([v, ref.acceleration(q, v, tau - fv * v - fc * np.tanh(v / vc))])

    times = np.arange(1, 501) * 1e-3
    sol = solve_ivp(rhs, (0.0, 0.5), np.concatenate([q0, np.zeros(model.n)]), method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=times)
    assert sol.success
    moved = 0.0
    for k in range(len(times)):
        plant.advance(1e-3)
        np.testing.assert_allclose(plant.q, sol.y[: model.n, k], rtol=1e-8, atol=atol_q)
        np.testing.assert_allclose(plant.v, sol.y[model.n :, k], rtol=1e-8, atol=atol_v)
        moved = max(moved, float(np.max(np.abs(np.array(plant.q) - q0))))
    assert moved > 0.01  # the step really moved the arm


def test_scara_quill_falls_onto_its_bottom_stop_and_stays() -> None:
    plant = Plant(Scara())
    for _ in range(1000):
        plant.advance(1e-3)
        assert 0.0 <= plant.q[2] <= 0.175
    assert plant.q[2] == 0.175 and plant.v[2] == 0.0
    assert plant.stop_hits == 1
    plant.set_motor_torque(2, -0.5)  # lift: -0.5 N*m / (1/200) = -100 N against 58.8 N of weight
    plant.advance(0.05)
    assert plant.q[2] < 0.175 and plant.v[2] < 0.0


def test_a_coupled_axis_pushed_into_its_stop_holds_while_the_others_move() -> None:
    model = Scara()
    upper = model.axes[0].upper
    plant = Plant(model, q0=[upper - 0.01, 0.5, 0.0, 0.0])
    plant.set_motor_torque(0, 0.3)  # 30 N*m at the joint, pushing theta1 into its upper stop
    plant.set_motor_torque(1, -0.05)
    for _ in range(500):
        plant.advance(1e-3)
        assert plant.q[0] <= upper
    assert plant.q[0] == upper and plant.v[0] == 0.0
    assert plant.q[1] < 0.3  # theta2 kept moving under its own torque
    plant.set_motor_torque(0, -0.3)
    plant.advance(0.05)
    assert plant.q[0] < upper  # released from the stop


def test_braked_axes_stay_put() -> None:
    plant = Plant(Scara(), active=[0], q0=[0.0, 0.7, 0.1, 0.2])
    plant.set_motor_torque(0, 0.1)
    plant.set_motor_torque(1, 0.1)  # no effect: axis 2 is braked
    plant.advance(0.2)
    assert plant.q[1:] == [0.7, 0.1, 0.2]
    assert plant.q[0] > 0.01


def test_gears_map_motor_side_to_joint_side() -> None:
    model = Scara(payload=0.0)
    plant = Plant(model, friction=False, stops=False, q0=[0.01, 0.0, 0.0, 0.0])
    assert plant.motor_angle(0) == pytest.approx(1.0)  # 0.01 rad * 100
    plant.set_motor_torque(2, 0.0)
    plant.advance(0.01)
    # free fall of d3: 1/2 g t^2 at the joint, x 200 at the motor (lead 31.4 mm per revolution)
    assert plant.q[2] == pytest.approx(0.5 * 9.80665 * 0.01**2, rel=1e-9)
    assert plant.motor_angle(2) == pytest.approx(200 * plant.q[2])
    assert plant.motor_velocity(2) == pytest.approx(200 * 9.80665 * 0.01, rel=1e-9)
    weight_torque = (3.0 + 1.0) * 9.80665 / 200  # N*m at the motor that holds the quill
    hold = Plant(model, friction=False, stops=False)
    hold.set_motor_torque(2, -weight_torque)
    hold.advance(0.1)
    assert abs(hold.q[2]) < 1e-12


def test_too_stiff_coulomb_friction_is_refused() -> None:
    axes = list(Scara().axes)
    axes[3] = dataclasses.replace(axes[3], coulomb_velocity=1e-5)
    with pytest.raises(ConfigError, match="too stiff"):
        Plant(Scara(axes=axes))


def test_a_start_outside_the_stops_is_refused() -> None:
    with pytest.raises(ConfigError, match="outside its stops"):
        Plant(Scara(), q0=[0.0, 0.0, 0.3, 0.0])
    Plant(Scara(), q0=[0.0, 0.0, 0.3, 0.0], stops=False)  # fine without stops


def test_bad_axis_parameters_are_refused() -> None:
    axis = Scara().axes[0]
    for change in ({"ratio": 0.0}, {"viscous": -1.0}, {"coulomb_velocity": 0.0}, {"lower": 3.0}):
        with pytest.raises(ConfigError):
            AxisParams(**{**dataclasses.asdict(axis), **change})


def test_registry_names_models_and_rejects_unknown_and_duplicates() -> None:
    assert {"scara", "uniq"} <= set(registry.names())
    assert registry.create("scara", payload=0.5).params.payload == 0.5  # type: ignore[attr-defined]
    assert registry.create("uniq").n == 3
    with pytest.raises(ConfigError, match="known models"):
        registry.create("delta")
    with pytest.raises(ConfigError, match="already registered"):
        registry.register("scara", Scara)
    with pytest.raises(ConfigError):
        registry.create("scara", payload=-1.0)


@settings(max_examples=25, deadline=None)
@given(v0=st.tuples(st.floats(1.0, 4.0), speeds, st.floats(-0.5, 0.5), speeds))
def test_an_impact_on_a_stop_is_inelastic_and_never_adds_energy(v0: tuple[float, float, float, float]) -> None:
    """Frictionless SCARA thrown into theta1's upper stop: it stops dead there, energy only drops."""
    model = Scara()
    upper = model.axes[0].upper
    plant = Plant(model, friction=False, q0=[upper - 0.05, 0.3, 0.08, 0.0], v0=list(v0))
    energy = plant.energy()
    for _ in range(100):
        plant.advance(1e-3)
        assert plant.q[0] <= upper
        now = plant.energy()
        assert now <= energy + 1e-9 * max(1.0, abs(energy))
        energy = now
        if plant.stop_hits:
            break
    assert plant.stop_hits >= 1


@pytest.mark.parametrize("make", [Scara, Uniq], ids=["scara", "uniq"])
def test_friction_only_dissipates(make) -> None:  # type: ignore[no-untyped-def]
    """Zero torque, friction on, stops off: the energy never grows and the arm slows down."""
    n = make().n
    plant = Plant(make(), stops=False, q0=[0.1] * n, v0=[1.5, -1.0, 0.1, 2.0][:n])
    energy = plant.energy()
    for _ in range(300):
        plant.advance(1e-3)
        now = plant.energy()
        assert now <= energy + 1e-12 * abs(energy)
        energy = now
    frictionless = Plant(make(), friction=False, stops=False, q0=[0.1] * n, v0=[1.5, -1.0, 0.1, 2.0][:n])
    frictionless.advance(0.3)
    assert plant.energy() < frictionless.energy() - 1e-3
