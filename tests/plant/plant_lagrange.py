"""An independent, symbolic-free Lagrange model of the two arms, for checking hil.plant.

Nothing here comes from hil.plant's closed forms: each body is declared by its forward kinematics
(centre-of-mass position and rotation matrix as numpy functions of q), its mass and its body
inertia tensor. From those alone:

* the linear and angular Jacobians by complex-step differentiation (exact to rounding), so
  M(q) = sum m Jv^T Jv + Jw^T R I R^T Jw; reflected rotor inertias J/n^2 are added on the diagonal;
* the Coriolis/centrifugal vector from Lagrange's equations, d/dt(M q') - dT/dq, with
  dM/dt and dT/dq by central differences of M;
* gravity from the potential sum m g z, by complex step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]


def rz(a: complex) -> CArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=complex)


def ry(a: complex) -> CArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=complex)


RX_PI = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=complex)


@dataclass
class Body:
    mass: float
    inertia: Array  # 3x3 about the centre of mass, body frame
    pose: Callable[[CArray], tuple[CArray, CArray]]  # q -> (centre of mass, rotation)


@dataclass
class Mechanism:
    bodies: list[Body]
    reflected: Sequence[float]
    gravity: float

    @property
    def n(self) -> int:
        return len(self.reflected)

    def _jacobians(self, body: Body, q: Array) -> tuple[Array, Array, Array, Array]:
        n = self.n
        h = 1e-30
        p0, r0 = body.pose(q.astype(complex))
        jv = np.zeros((3, n))
        jw = np.zeros((3, n))
        for k in range(n):
            dq = q.astype(complex)
            dq[k] += 1j * h
            p, r = body.pose(dq)
            jv[:, k] = p.imag / h
            dr = r.imag / h
            w = dr @ r0.real.T  # skew matrix of the angular velocity per unit q'_k
            jw[:, k] = [w[2, 1], w[0, 2], w[1, 0]]
        return p0.real, r0.real, jv, jw

    def mass_matrix(self, q: Array) -> Array:
        m = np.diag(np.asarray(self.reflected, dtype=float))
        for body in self.bodies:
            _, r, jv, jw = self._jacobians(body, q)
            m = m + body.mass * jv.T @ jv + jw.T @ (r @ body.inertia @ r.T) @ jw
        return m

    def potential(self, q: Array) -> float:
        return float(sum(b.mass * self.gravity * b.pose(q.astype(complex))[0].real[2] for b in self.bodies))

    def gravity_forces(self, q: Array) -> Array:
        h = 1e-30
        g = np.zeros(self.n)
        for k in range(self.n):
            dq = q.astype(complex)
            dq[k] += 1j * h
            g[k] = sum(b.mass * self.gravity * b.pose(dq)[0].imag[2] for b in self.bodies) / h
        return g

    def coriolis(self, q: Array, v: Array) -> Array:
        eps = 1e-6
        mdot = (self.mass_matrix(q + eps * v) - self.mass_matrix(q - eps * v)) / (2 * eps)
        dt_dq = np.zeros(self.n)
        for k in range(self.n):
            e = np.zeros(self.n)
            e[k] = eps
            dm = (self.mass_matrix(q + e) - self.mass_matrix(q - e)) / (2 * eps)
            dt_dq[k] = 0.5 * v @ dm @ v
        return np.asarray(mdot @ v - dt_dq)

    def acceleration(self, q: Array, v: Array, tau: Array) -> Array:
        rhs = tau - self.coriolis(q, v) - self.gravity_forces(q)
        return np.asarray(np.linalg.solve(self.mass_matrix(q), rhs))

    def energy(self, q: Array, v: Array) -> float:
        return float(0.5 * v @ self.mass_matrix(q) @ v + self.potential(q))


def _rod(i_axis: float, i_transverse: float) -> Array:
    return np.diag([i_axis, i_transverse, i_transverse]).astype(float)


def scara_mechanism(
    *,
    m1: float, m2: float, m3: float, m4: float, L1: float, L2: float, Lc1: float, Lc2: float,
    I1: float, I2: float, I3: float, I4: float, payload: float, payload_inertia: float, gravity: float,
    reflected: Sequence[float],
) -> Mechanism:
    """Seed 000's SCARA: joints 1, 2 about +z; d3 along -z (down); joint 4 about the downward tool axis."""

    def about_z(i: float) -> Array:
        return np.diag([0.3 * i, 0.7 * i, i]).astype(float)  # only I_zz matters: all rotations are about z

    def link1(q: CArray) -> tuple[CArray, CArray]:
        r = rz(q[0])
        return r @ np.array([Lc1, 0, 0]), r

    def link2(q: CArray) -> tuple[CArray, CArray]:
        r = rz(q[0] + q[1])
        return rz(q[0]) @ np.array([L1, 0, 0]) + r @ np.array([Lc2, 0, 0]), r

    def tool_axis(q: CArray) -> CArray:
        return rz(q[0]) @ np.array([L1, 0, 0]) + rz(q[0] + q[1]) @ np.array([L2, 0, 0]) + np.array([0, 0, -q[2]])

    def quill(q: CArray) -> tuple[CArray, CArray]:
        return tool_axis(q), rz(q[0] + q[1])

    def tool(q: CArray) -> tuple[CArray, CArray]:
        return tool_axis(q), rz(q[0] + q[1]) @ RX_PI @ rz(q[3])

    bodies = [
        Body(m1, about_z(I1), link1),
        Body(m2, about_z(I2), link2),
        Body(m3, about_z(I3), quill),
        Body(m4 + payload, about_z(I4 + payload_inertia), tool),
    ]
    return Mechanism(bodies, reflected, gravity)


def uniq_mechanism(
    *,
    I1: float, m2: float, L2: float, Lc2: float, I2t: float, I2a: float, m3: float, L3: float, Lc3: float,
    I3t: float, I3a: float, payload: float, gravity: float, reflected: Sequence[float],
) -> Mechanism:
    """Seed 002's arm: waist about +z, shoulder elevation and elbow about horizontal axes."""

    def column(q: CArray) -> tuple[CArray, CArray]:
        return np.zeros(3, dtype=complex), rz(q[0])

    def upper(q: CArray) -> tuple[CArray, CArray]:
        r = rz(q[0]) @ ry(-q[1])
        return r @ np.array([Lc2, 0, 0]), r

    def elbow(q: CArray) -> CArray:
        return rz(q[0]) @ ry(-q[1]) @ np.array([L2, 0, 0])

    def fore(q: CArray) -> tuple[CArray, CArray]:
        r = rz(q[0]) @ ry(-(q[1] + q[2]))
        return elbow(q) + r @ np.array([Lc3, 0, 0]), r

    def wrist(q: CArray) -> tuple[CArray, CArray]:
        r = rz(q[0]) @ ry(-(q[1] + q[2]))
        return elbow(q) + r @ np.array([L3, 0, 0]), r

    bodies = [
        Body(0.0, np.diag([0.0, 0.0, I1]).astype(float), column),
        Body(m2, _rod(I2a, I2t), upper),
        Body(m3, _rod(I3a, I3t), fore),
        Body(payload, np.zeros((3, 3)), wrist),
    ]
    return Mechanism(bodies, reflected, gravity)
