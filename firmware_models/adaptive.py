"""Adaptive computed-torque control of the SCARA's planar joints 1 and 2 (seed 000 eq. (5), (14)).

**The law.** Seed 000 eq. (5) is the computed-torque law with estimated dynamics::

    tau = H^(theta) (theta_dd_des + Kv e_dot + Kp e) + V^(theta, theta_dot) + F^(theta_dot)     (G = 0 in the plane)

with ``e = theta_des - theta``. Its update law (14) and the equations around it are printed
inconsistently: (14) has a minus sign that, with the seed's own parameter error ``nu - nu^`` in
(8)-(9), makes V_dot positive; (8) writes ``H^-1 R nu^`` where the error ``nu - nu^`` is meant;
(15) inverts the non-square regressor R; and ``H^-1``/``H^^-1`` alternate between (9), (12), (13).
We therefore implement the standard law of the seed's reference [7], Craig, Hsu and Sastry,
"Adaptive control of mechanical manipulators", IJRR 6(2), 1987, in the seed's Lyapunov notation::

    e_ddot + Kv e_dot + Kp e = H^^-1 W(theta, theta_dot, theta_ddot) (nu - nu^)     (error equation)
    x = [e; e_dot],  A = [[0, I], [-Kp, -Kv]],  B = [0; I],  A^T P + P A = -Q  (P by scipy)
    d/dt nu^ = Gamma W^T H^^-1 B^T P x                                               (update law)

which gives V = x^T P x + (nu - nu^)^T Gamma^-1 (nu - nu^), V_dot = -x^T Q x.

**Parametrisation** (joints 1 and 2 of seed 000 eq. (2), linear in nu = [a1, a2, a3, f1, f2, c1, c2, j2])::

    H11 = a1 + 2 a2 cos q2,  H12 = H21 = a3 + a2 cos q2,  H22 = a3 + j2
    V1  = -a2 sin q2 (2 q1_dot q2_dot + q2_dot^2),   V2 = a2 sin q2 q1_dot^2
    Fi  = fi qi_dot + ci sgn(qi_dot)          (viscous and Coulomb friction, seed 000 Table 2)

so a1 = I1 + m1 Lc1^2 + I2 + (m2 + m3 + m4) L1^2 + m2 Lc2^2 + (m3 + m4) L2^2 + I4-ish terms, a2 =
L1 (m2 Lc2 + (m3 + m4) L2), a3 = I2 + m2 Lc2^2 + (m3 + m4) L2^2 + I4 (the seed mixes Lc2 and L2
for the distal masses; the parametrisation does not care, the estimates absorb it). j2 is ours: the
inertia joint 2 has beyond a3, the reflected rotor (default 0 with gain 0, the seed's law).

**Adaptation gains** (:func:`gain_check`, docs/campaigns.md): the Lyapunov argument gives V_dot =
-x^T Q x for every Gamma > 0, so e -> 0; the estimates converge only along a persistently exciting
trajectory, and at a rate the averaged parameter-error dynamics d/dt nu~ = -Gamma G nu~ set, with
G = mean(W^T H^-1 B^T P (-A)^-1 B H^-1 W). B^T P (-A)^-1 B = q / (2 Kp^2) per joint: with Kp = 50
that is 2e-4, so the example gains (Gamma ~ 0.5) give time constants of hours. :func:`converging_gains`
sets Gamma_i = 1 / (tau G_ii) for a chosen time constant tau.

**Discretisation and safeguards (ours).** At the card's period T: the torque of sample k uses the
estimates nu^_k; then nu^_{k+1} = nu^_k + T Gamma W^T H^^-1 B^T P x_k (forward Euler). The joint
acceleration the regressor needs is the backward difference of the measured velocities, low-pass
filtered with time constant ``acc_tau``. Each estimate is kept inside its declared parameter range
(projection onto the box) and an update that would make H^ lose positive definiteness for some q2
(``a3 (a1 - a3) - a2^2 < 1e-6``, or ``a3 <= 0``) is not applied, so H^^-1 always exists, as
Craig et al. assume. With ``k_volt_other`` set (the other joint's volts per N*m) the update is frozen
in every sample where either joint's command ``k_volt * tau`` exceeds ``u_max``: the error equation
assumes the law's torque is applied, and a saturated D/A applies less, so the estimates would wind up
on an error the law did not cause (docs/campaigns.md). Both joints are taken to share ``u_max``.

**Coupled axes.** Every card running this model computes the law for both joints from the
inter-card exchange (``joint_*`` inputs) and outputs its own joint's torque; the estimates evolve
identically on both cards because they see the same numbers. The card's axis must be 1 or 2.
Output: ``command`` is the joint torque [N*m]; ``command_volts = k_volt * tau`` clamped to u_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from firmware_models.base import FirmwareModel, ParamSpec, SampleInputs, SampleOutputs, StabilityReport
from firmware_models.fixedpoint import FixedFormat

Q16 = FixedFormat.Q16_16
Q24 = FixedFormat.Q8_24
Q8 = FixedFormat.Q8_8

ESTIMATES = ("a1", "a2", "a3", "f1", "f2", "c1", "c2")  # seed 000's nu (and the law's first seven estimates)
#: Joint 2's own inertia beyond a3 (the rotor reflected through its gear, J2/n2^2: 0.38 kg*m^2 on the SCARA):
#: seed 000's H22 = a3 cannot hold it (H12 = a3 + a2 cos q2 does not see it), so without j2 the estimates
#: converge to a compromise, not to the plant (docs/campaigns.md). Default 0, gain 0: the seed's law.
EXTRA_ESTIMATES = ("j2",)
ALL_ESTIMATES = ESTIMATES + EXTRA_ESTIMATES
DET_MIN = 1e-6


def lyapunov_p(kp: tuple[float, float], kv: tuple[float, float], q: float) -> np.ndarray:
    """P solving A^T P + P A = -q I for the error dynamics A = [[0, I], [-Kp, -Kv]] (4x4)."""
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 0], a[3, 1] = -kp[0], -kp[1]
    a[2, 2], a[3, 3] = -kv[0], -kv[1]
    p: np.ndarray = solve_continuous_lyapunov(a.T, -q * np.eye(4))
    return p


def definiteness(a1: float, a2: float, a3: float, j2: float) -> float:
    """The smallest det H^(q2) over q2: det(c) = (a1 + 2 a2 c)(a3 + j2) - (a3 + a2 c)^2 with c = cos q2,
    = a1 (a3 + j2) - a3^2 + 2 a2 j2 c - a2^2 c^2, concave in c, so smallest at c = +-1; with j2 = 0 the
    seed's a3 (a1 - a3) - a2^2, written as before."""
    if not j2:
        return a3 * (a1 - a3) - a2 * a2
    return min(a1 * (a3 + j2) - a3 * a3 + 2.0 * a2 * j2 * c - a2 * a2 * c * c for c in (-1.0, 1.0))


def _specs() -> tuple[ParamSpec, ...]:
    est_units = {"a1": "kg*m^2", "a2": "kg*m^2", "a3": "kg*m^2", "f1": "N*m*s/rad", "f2": "N*m*s/rad",
                 "c1": "N*m", "c2": "N*m"}
    specs: list[ParamSpec] = []
    for name in ESTIMATES:
        specs.append(ParamSpec(f"{name}_hat", Q16, 0.0, 1000.0, est_units[name],
                               f"initial estimate of {name}; also the projection box [0, 1000]"))
    for name in ESTIMATES:
        specs.append(ParamSpec(f"gamma_{name}", Q24, 0.0, 100.0, "", f"adaptation gain Gamma for {name}"))
    specs += [ParamSpec("j2_hat", Q16, 0.0, 1000.0, "kg*m^2", "initial estimate of joint 2's inertia beyond a3 "
                        "(reflected rotor); also the projection box", 0.0),
              ParamSpec("gamma_j2", Q24, 0.0, 100.0, "", "adaptation gain Gamma for j2", 0.0)]
    specs += [
        ParamSpec("kp1", Q16, 0.001, 30000.0, "1/s^2", "position error gain, joint 1"),
        ParamSpec("kp2", Q16, 0.001, 30000.0, "1/s^2", "position error gain, joint 2"),
        ParamSpec("kv1", Q16, 0.001, 1000.0, "1/s", "velocity error gain, joint 1"),
        ParamSpec("kv2", Q16, 0.001, 1000.0, "1/s", "velocity error gain, joint 2"),
        ParamSpec("q", Q16, 0.001, 1000.0, "", "Q = q I in A^T P + P A = -Q", 1.0),
        ParamSpec("k_volt", Q24, 0.0, 100.0, "V/(N*m)", "D/A volts per N*m of this joint's torque"),
        ParamSpec("acc_tau", Q24, 0.0, 1.0, "s", "time constant of the acceleration filter", 0.005),
        ParamSpec("u_max", Q8, 0.0, 10.0, "V", "output saturation", 10.0),
        ParamSpec("k_volt_other", Q24, 0.0, 100.0, "V/(N*m)", "D/A volts per N*m of the other joint (1-2), "
                  "same u_max: the update freezes while either joint's command saturates (0: never)", 0.0),
    ]
    return tuple(specs)


class AdaptiveComputedTorqueModel(FirmwareModel):
    name = "adaptive_ct"
    version = 1
    description = "adaptive computed-torque control of SCARA joints 1-2"
    source = "seed 000 eq. (5) and (14); law of Craig, Hsu, Sastry 1987 (seed 000 ref. [7])"
    parameters: ClassVar[tuple[ParamSpec, ...]] = _specs()
    # sin/cos by table (2 x 20), regressor (14 entries, ~60), H^ and its inverse with two 32-cycle
    # divisions (~110), torque (~40), B^T P x (8 MACs), update of 7 estimates (~120), projection and
    # the definiteness test (~70), acceleration filter (~20), all in double precision (x3 on a
    # 16-bit DSP), plus the exchange and call overhead: declared 2400 of the 20,000.
    cycles = 2400
    sample_period_range = (1e-4, 1e-2)

    def _setup(self) -> None:
        p = self.p
        self._kp = (p["kp1"], p["kp2"])
        self._kv = (p["kv1"], p["kv2"])
        self.P = lyapunov_p(self._kp, self._kv, p["q"])
        # B^T P: the rows of P for e_dot (rows 2, 3), as plain floats for the per-sample loop.
        self._bp = [[float(v) for v in self.P[2]], [float(v) for v in self.P[3]]]
        self._gamma_t = [p[f"gamma_{n}"] * self.sample_period for n in ALL_ESTIMATES]
        self._lo = [self.param_spec(f"{n}_hat").minimum for n in ALL_ESTIMATES]
        self._hi = [self.param_spec(f"{n}_hat").maximum for n in ALL_ESTIMATES]
        self._kvolt = p["k_volt"]
        self._kvolt_other = p["k_volt_other"]
        self._umax = p["u_max"]
        tau = p["acc_tau"]
        self._alpha = self.sample_period / (tau + self.sample_period)

    def _reset(self) -> None:
        self.nu = [self.p[f"{n}_hat"] for n in ALL_ESTIMATES]
        self.acc = [0.0, 0.0]
        self._prev_vel: list[float] | None = None
        self.rejected_updates = 0
        self.frozen_updates = 0

    def _joint_vectors(self, inputs: SampleInputs) -> tuple[list[float], ...]:
        own = inputs.axis - 1
        if len(inputs.joint_positions) >= 2 and len(inputs.joint_setpoint_positions) >= 2:
            q = list(inputs.joint_positions[:2])
            qd = list(inputs.joint_velocities[:2])
            r = list(inputs.joint_setpoint_positions[:2])
            rd = list(inputs.joint_setpoint_velocities[:2])
            rdd = list(inputs.joint_setpoint_accelerations[:2])
        else:  # running alone: the other joint is taken at rest at zero
            q, qd, r, rd, rdd = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        if 0 <= own < 2:  # the card's own measurement is fresher than the exchange
            q[own], qd[own] = inputs.position, inputs.velocity
            r[own], rd[own], rdd[own] = inputs.setpoint_position, inputs.setpoint_velocity, inputs.setpoint_acceleration
        return q, qd, r, rd, rdd

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        q, qd, r, rd, rdd = self._joint_vectors(inputs)
        a1, a2, a3, f1, f2, c1, c2, j2 = self.nu
        cq, sq = math.cos(q[1]), math.sin(q[1])
        e0, e1 = r[0] - q[0], r[1] - q[1]
        ed0, ed1 = rd[0] - qd[0], rd[1] - qd[1]
        v0 = rdd[0] + self._kv[0] * ed0 + self._kp[0] * e0
        v1 = rdd[1] + self._kv[1] * ed1 + self._kp[1] * e1
        h11 = a1 + 2.0 * a2 * cq
        h12 = a3 + a2 * cq
        h22 = a3 + j2
        w0, w1 = qd
        sg0 = 1.0 if w0 > 0 else -1.0 if w0 < 0 else 0.0
        sg1 = 1.0 if w1 > 0 else -1.0 if w1 < 0 else 0.0
        cor = 2.0 * w0 * w1 + w1 * w1
        tau0 = h11 * v0 + h12 * v1 - a2 * sq * cor + f1 * w0 + c1 * sg0
        tau1 = h12 * v0 + h22 * v1 + a2 * sq * w0 * w0 + f2 * w1 + c2 * sg1

        # Acceleration estimate for the regressor: filtered backward difference of the velocities.
        prev = self._prev_vel
        acc = self.acc
        if prev is not None:
            t = self.sample_period
            al = self._alpha
            acc[0] += al * ((w0 - prev[0]) / t - acc[0])
            acc[1] += al * ((w1 - prev[1]) / t - acc[1])
        self._prev_vel = [w0, w1]
        d0, d1 = acc

        # s = B^T P x, y = H^-1 s
        bp0, bp1 = self._bp
        s0 = bp0[0] * e0 + bp0[1] * e1 + bp0[2] * ed0 + bp0[3] * ed1
        s1 = bp1[0] * e0 + bp1[1] * e1 + bp1[2] * ed0 + bp1[3] * ed1
        det = h11 * h22 - h12 * h12
        y0 = (h22 * s0 - h12 * s1) / det
        y1 = (h11 * s1 - h12 * s0) / det
        # W^T y, W rows as in the module docstring
        g = self._gamma_t
        wty = (
            d0 * y0,
            (cq * (2.0 * d0 + d1) - sq * cor) * y0 + (cq * d0 + sq * w0 * w0) * y1,
            d1 * y0 + (d0 + d1) * y1,
            w0 * y0,
            w1 * y1,
            sg0 * y0,
            sg1 * y1,
            d1 * y1,
        )
        tau, tau_other = (tau0, tau1) if inputs.axis == 1 else (tau1, tau0)
        u = self._kvolt * tau
        umax = self._umax
        sat = u > umax or u < -umax
        # While a D/A saturates the torque applied is not the law's, so the error equation (and the
        # update built on it) no longer holds: freeze. Both cards decide alike (both volts known).
        if self._kvolt_other and (sat or abs(self._kvolt_other * tau_other) > umax):
            self.frozen_updates += 1
        else:
            lo, hi = self._lo, self._hi
            new = []
            for k in range(8):
                v = self.nu[k] + g[k] * wty[k]
                new.append(lo[k] if v < lo[k] else hi[k] if v > hi[k] else v)
            if new[2] > 0.0 and definiteness(new[0], new[1], new[2], new[7]) >= DET_MIN:
                self.nu = new
            else:
                self.rejected_updates += 1

        if sat:
            u = umax if u > 0 else -umax
        err = e0 if inputs.axis == 1 else e1
        return SampleOutputs(u, tau, sat, diagnostics={"tau1": tau0, "tau2": tau1, "error": err})

    def _stability(self) -> StabilityReport | None:
        lam = np.linalg.eigvalsh(self.P)
        a1, a2, a3, j2 = (self.p[f"{n}_hat"] for n in ("a1", "a2", "a3", "j2"))
        hdet = definiteness(a1, a2, a3, j2)
        margin = float(min(lam.min(), hdet))
        ok = bool(lam.min() > 0) and a3 > 0 and hdet >= DET_MIN
        return StabilityReport(
            ok, margin, f"P eigenvalues min {lam.min():.6g} (must be > 0); H^ definiteness {hdet:.6g} (must be >= 1e-6)"
        )

    def _state(self) -> dict[str, float]:
        return {f"{n}_hat": v for n, v in zip(ALL_ESTIMATES, self.nu, strict=True)}

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        # Nominal values from seed 000 Tables 1-2 with a 2 kg payload (L1 = 0.35, L2 = 0.3 m), the
        # centres of mass taken at mid-link; deliberately 20 % low so the adaptation has work to do.
        m1, m2, m34, l1, l2, i1, i2, i4 = 15.067, 8.994, 3.0 + 1.0 + 2.0, 0.35, 0.3, 0.1538, 0.0674, 0.0016
        lc1, lc2 = l1 / 2, l2 / 2
        a1 = i1 + m1 * lc1**2 + i2 + i4 + (m2 + m34) * l1**2 + m2 * lc2**2 + m34 * l2**2
        a2 = l1 * (m2 * lc2 + m34 * l2)
        a3 = i2 + i4 + m2 * lc2**2 + m34 * l2**2
        params = {"a1_hat": 0.8 * a1, "a2_hat": 0.8 * a2, "a3_hat": 0.8 * a3,
                  "f1_hat": 0.000759 * 100, "f2_hat": 0.000328 * 80, "c1_hat": 0.06867 * 100, "c2_hat": 0.0515 * 80}
        params.update({f"gamma_{n}": g for n, g in zip(ESTIMATES, (0.5, 0.2, 0.2, 0.5, 0.5, 0.5, 0.5), strict=True)})
        params.update({"kp1": 400.0, "kp2": 400.0, "kv1": 40.0, "kv2": 40.0, "q": 1.0, "k_volt": 0.05,
                       "acc_tau": 0.005, "u_max": 10.0})
        return params



# ----------------------------------------------------------------------------------------------- gains


def regressor(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """W(q, q', q''), 2 x 8 in the order of ALL_ESTIMATES: tau = W nu (the law's model of joints 1-2)."""
    c, s = math.cos(q[1]), math.sin(q[1])
    sg = np.sign(qd)
    return np.array([
        [qdd[0], c * (2 * qdd[0] + qdd[1]) - s * (2 * qd[0] * qd[1] + qd[1] ** 2), qdd[1], qd[0], 0.0, sg[0], 0.0,
         0.0],
        [0.0, c * qdd[0] + s * qd[0] ** 2, qdd[0] + qdd[1], 0.0, qd[1], 0.0, sg[1], qdd[1]],
    ])


def parameter_gram(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, nu: np.ndarray, kp: tuple[float, float],
                   kv: tuple[float, float], q_lyap: float) -> np.ndarray:
    """G = mean over the samples of W^T H^-1 M H^-1 W, M = B^T P (-A)^-1 B (2 x 2): the averaged
    parameter-error dynamics are d/dt nu~ = -Gamma G nu~ (error dynamics fast against the adaptation).
    ``q``, ``qd``, ``qdd``: (n, 2) arrays of a trajectory; ``nu``: the true parameters (ALL_ESTIMATES)."""
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 0], a[3, 1] = -kp[0], -kp[1]
    a[2, 2], a[3, 3] = -kv[0], -kv[1]
    b = np.vstack([np.zeros((2, 2)), np.eye(2)])
    m = b.T @ lyapunov_p(kp, kv, q_lyap) @ np.linalg.solve(-a, b)
    gram = np.zeros((len(ALL_ESTIMATES), len(ALL_ESTIMATES)))
    a1, a2, a3, j2 = nu[0], nu[1], nu[2], nu[7]
    for qk, vk, ak in zip(q, qd, qdd, strict=True):
        c = math.cos(qk[1])
        h = np.array([[a1 + 2 * a2 * c, a3 + a2 * c], [a3 + a2 * c, a3 + j2]])
        hw = np.linalg.solve(h, regressor(qk, vk, ak))
        gram += hw.T @ m @ hw
    result: np.ndarray = gram / max(1, len(q))
    return result


@dataclass(frozen=True)
class GainCheck:
    """What the averaged dynamics say of a choice of gains (docs/campaigns.md, "The adaptation gains")."""

    rates: tuple[float, ...]  # 1/s: real parts of the eigenvalues of Gamma G, slowest first
    euler_margin: float  # T * fastest rate: < 2 for the forward-Euler update to be stable
    bandwidth_ratio: float  # fastest rate / the error dynamics' slowest pole: << 1 for the averaging to hold

    @property
    def converges(self) -> bool:
        return self.rates[0] > 0 and self.euler_margin < 2.0

    @property
    def slowest_time_constant(self) -> float:
        return 1.0 / self.rates[0] if self.rates[0] > 0 else math.inf


def gain_check(gram: np.ndarray, gammas: dict[str, float], period: float, kp: tuple[float, float],
               kv: tuple[float, float]) -> GainCheck:
    rates = np.sort(np.linalg.eigvals(np.diag([gammas[n] for n in ALL_ESTIMATES]) @ gram).real)
    poles = [min(abs(r.real) for r in np.roots([1.0, kv[i], kp[i]])) for i in (0, 1)]
    return GainCheck(tuple(float(r) for r in rates), float(period * rates[-1]), float(rates[-1] / min(poles)))


def converging_gains(gram: np.ndarray, time_constant: float, limit: float = 100.0) -> dict[str, float]:
    """Gamma_i = 1 / (time_constant G_ii): each estimate alone converges with that time constant
    (a diagonal preconditioning of G); clipped to the declared range [0, limit]."""
    return {f"gamma_{n}": float(min(limit, 1.0 / (time_constant * gram[i, i])) if gram[i, i] > 0 else 0.0)
            for i, n in enumerate(ALL_ESTIMATES)}
