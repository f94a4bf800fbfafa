"""The SCARA of seed 000 (FARA SM2 class): theta1, theta2 revolute, d3 prismatic, theta4 revolute.

Conventions (those of the seed's eq. (2), which are Spong's SCARA): joints 1 and 2 turn about the
vertical axis (+z up); joint 3 slides along the tool axis with d3 positive *downwards*, so gravity
gives G3 = -(m3 + m4 + payload) * g; joint 4 turns about the tool axis pointing down, so the tool's
absolute angle is theta1 + theta2 - theta4, which is where the seed's H14 = H24 = -I4 comes from.
The mechanism moves in horizontal planes only, so gravity acts on d3 alone.

Derived by Lagrange (docs/plant.md has the derivation and every difference from the seed's print):

    H11 = a + 2 b cos(theta2)        H12 = c + b cos(theta2)       H22 = c
    H14 = H24 = -I4                  H44 = I4                      H33 = mt
    V1 = -b sin(theta2) (2 theta1' theta2' + theta2'^2)            V2 = b sin(theta2) theta1'^2
    G3 = -mt g

with mt = m3 + m4 + payload (everything on the tool axis),
a = I1 + m1 Lc1^2 + I2 + I3 + I4 + m2 (L1^2 + Lc2^2) + mt (L1^2 + L2^2),
b = m2 L1 Lc2 + mt L1 L2, c = I2 + I3 + I4 + m2 Lc2^2 + mt L2^2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hil.plant.model import GRAVITY, AxisParams, JointKind, Kernels, ParametrisedModel


@dataclass(frozen=True, slots=True)
class ScaraParams:
    """Seed 000 Tables 1-2; the centre-of-mass distances are reasoned (docs/plant.md)."""

    m1: float = 15.067  # kg, Table 1
    m2: float = 8.994  # kg, Table 1
    m3: float = 3.0  # kg, Table 1 (the quill, moves with d3, turns with link 2)
    m4: float = 1.0  # kg, Table 1 (the tool flange, moves with d3, turns with theta4)
    L1: float = 0.35  # m, Table 1
    L2: float = 0.3  # m, Table 1
    Lc1: float = 0.175  # m, reasoned: L1/2 (Table 2's I1 is exactly m1 L1^2 / 12, a uniform link)
    Lc2: float = 0.15  # m, reasoned: L2/2 (Table 2's I2 is exactly m2 L2^2 / 12)
    I1: float = 0.1538  # kg m^2, Table 2, about the link's centre of mass, vertical axis
    I2: float = 0.0674  # kg m^2, Table 2
    I3: float = 0.045  # kg m^2, Table 2, about the tool axis (turns with link 2)
    I4: float = 0.0016  # kg m^2, Table 2, about the tool axis
    payload: float = 2.0  # kg, point mass on the tool axis (the seed's tests)
    payload_inertia: float = 0.0  # kg m^2, the payload's own inertia about the tool axis
    gravity: float = GRAVITY


#: Table 1 gear ratios (q = n * phi; for d3, n in m/rad: lead 2*pi/200 m = 31.4 mm per motor revolution),
#: Table 2 friction (applied at the joint, see docs/plant.md), reasoned end stops.
SCARA_AXES: tuple[AxisParams, ...] = (
    AxisParams("theta1", JointKind.REVOLUTE, 1 / 100, 0.000759, 0.06867, 0.02, -2.0944, 2.0944),
    AxisParams("theta2", JointKind.REVOLUTE, 1 / 80, 0.000328, 0.05150, 0.02, -2.5307, 2.5307),
    AxisParams("d3", JointKind.PRISMATIC, 1 / 200, 0.7, 0.04905, 0.002, 0.0, 0.175),
    AxisParams("theta4", JointKind.REVOLUTE, 1 / 75, 0.0003, 0.04905, 0.02, -2 * math.pi, 2 * math.pi),
)


class Scara(ParametrisedModel[ScaraParams]):
    name = "scara"
    blocks = ((0, 1, 3), (2,))

    params_type = ScaraParams
    default_axes = SCARA_AXES

    def _derive(self, p: ScaraParams) -> None:
        i4 = p.I4 + p.payload_inertia
        mt = p.m3 + p.m4 + p.payload
        self.mt = mt
        self.i4 = i4
        self.a = p.I1 + p.m1 * p.Lc1**2 + p.I2 + p.I3 + i4 + p.m2 * (p.L1**2 + p.Lc2**2) + mt * (p.L1**2 + p.L2**2)
        self.b = p.m2 * p.L1 * p.Lc2 + mt * p.L1 * p.L2
        self.c = p.I2 + p.I3 + i4 + p.m2 * p.Lc2**2 + mt * p.L2**2
        self.weight = mt * p.gravity

    def _mass_matrix(self, q: Sequence[float]) -> list[list[float]]:
        c2 = math.cos(q[1])
        h11 = self.a + 2.0 * self.b * c2
        h12 = self.c + self.b * c2
        i4 = self.i4
        return [
            [h11, h12, 0.0, -i4],
            [h12, self.c, 0.0, -i4],
            [0.0, 0.0, self.mt, 0.0],
            [-i4, -i4, 0.0, i4],
        ]

    def _bias(self, q: Sequence[float], v: Sequence[float]) -> list[float]:
        bs = self.b * math.sin(q[1])
        w1, w2 = v[0], v[1]
        return [-bs * (2.0 * w1 + w2) * w2, bs * w1 * w1, -self.weight, 0.0]

    def potential(self, q: Sequence[float]) -> float:
        return -self.weight * q[2]

    def axis_terms(self, q: Sequence[float], v: Sequence[float], i: int) -> tuple[float, float]:
        """One diagonal entry of :meth:`_mass_matrix` and one of :meth:`_bias`, as those compute them."""
        if i == 0:
            w1, w2 = v[0], v[1]
            return self.a + 2.0 * self.b * math.cos(q[1]), -(self.b * math.sin(q[1])) * (2.0 * w1 + w2) * w2
        if i == 1:
            w1 = v[0]
            return self.c, self.b * math.sin(q[1]) * w1 * w1
        if i == 2:
            return self.mt, -self.weight
        return self.i4, 0.0

    def free_acceleration(self, q: Sequence[float], v: Sequence[float], tau: Sequence[float]) -> list[float]:
        c2 = math.cos(q[1])
        bs = self.b * math.sin(q[1])
        b = self.b
        w1 = v[0]
        w2 = v[1]
        ref = self.reflected
        # the coupled (theta1, theta2, theta4) block, solved by its adjugate
        m11 = self.a + 2.0 * b * c2 + ref[0]
        m12 = self.c + b * c2
        m22 = self.c + ref[1]
        d = -self.i4
        m44 = self.i4 + ref[3]
        r1 = tau[0] + bs * (2.0 * w1 + w2) * w2
        r2 = tau[1] - bs * w1 * w1
        r4 = tau[3]
        c11 = m22 * m44 - d * d
        c12 = d * d - m12 * m44
        c13 = m12 * d - m22 * d
        c22 = m11 * m44 - d * d
        c23 = m12 * d - m11 * d
        c33 = m11 * m22 - m12 * m12
        inv_det = 1.0 / (m11 * c11 + m12 * c12 + d * c13)
        return [
            (c11 * r1 + c12 * r2 + c13 * r4) * inv_det,
            (c12 * r1 + c22 * r2 + c23 * r4) * inv_det,
            (tau[2] + self.weight) / (self.mt + ref[2]),
            (c13 * r1 + c23 * r2 + c33 * r4) * inv_det,
        ]

    def compiled_dynamics(self) -> tuple[str, tuple[float, ...]] | None:
        """hil/plant/_step.c's "scara" and its ScaraK: what :meth:`_mass_matrix`, :meth:`_bias` and
        :meth:`kernels` read."""
        return "scara", (self.a, self.b, self.c, self.i4, self.mt, self.weight)

    def kernels(self, viscous: Sequence[float], coulomb: Sequence[float],
                inv_coulomb_velocity: Sequence[float]) -> Kernels:
        """:meth:`free_acceleration` with the friction, and the RK4 sub-step, in local floats.

        Only theta2 enters M and b, so the RK4 stages compute the intermediate theta2 alone.
        """
        a, b, c, i4, weight = self.a, self.b, self.c, self.i4, self.weight
        ref0, ref1, ref2, ref3 = self.reflected
        fv0, fv1, fv2, fv3 = viscous
        fc0, fc1, fc2, fc3 = coulomb
        iv0, iv1, iv2, iv3 = inv_coulomb_velocity
        cos, sin, tanh = math.cos, math.sin, math.tanh
        m22 = c + ref1
        d = -i4
        m44 = i4 + ref3
        dd = d * d
        c11 = m22 * m44 - dd
        m_quill = self.mt + ref2
        # products that do not change, taken out of the stages (each still the same one product)
        b2 = 2.0 * b  # 2.0 * b * c2 is (2.0 * b) * c2
        m22d = m22 * d

        def acc4(q1: float, w0: float, w1: float, w2: float, w3: float, t0: float, t1: float, t2: float, t3: float,
                 lock: Sequence[bool]) -> tuple[float, float, float, float]:
            n0 = t0 - fv0 * w0 - fc0 * tanh(w0 * iv0)
            n1 = t1 - fv1 * w1 - fc1 * tanh(w1 * iv1)
            n2 = t2 - fv2 * w2 - fc2 * tanh(w2 * iv2)
            n3 = t3 - fv3 * w3 - fc3 * tanh(w3 * iv3)
            c2 = cos(q1)
            bs = b * sin(q1)
            m11 = a + b2 * c2 + ref0
            m12 = c + b * c2
            r1 = n0 + bs * (2.0 * w0 + w1) * w1
            r2 = n1 - bs * w0 * w0
            m12d = m12 * d
            c12 = dd - m12 * m44
            c13 = m12d - m22d
            c22 = m11 * m44 - dd
            c23 = m12d - m11 * d
            c33 = m11 * m22 - m12 * m12
            inv_det = 1.0 / (m11 * c11 + m12 * c12 + d * c13)
            x0 = (c11 * r1 + c12 * r2 + c13 * n3) * inv_det
            x1 = (c12 * r1 + c22 * r2 + c23 * n3) * inv_det
            x2 = (n2 + weight) / m_quill
            x3 = (c13 * r1 + c23 * r2 + c33 * n3) * inv_det
            if lock:
                if lock[0]:
                    x0 = 0.0
                if lock[1]:
                    x1 = 0.0
                if lock[2]:
                    x2 = 0.0
                if lock[3]:
                    x3 = 0.0
            return x0, x1, x2, x3

        def accel(q: Sequence[float], v: Sequence[float], tau: Sequence[float], lock: Sequence[bool]) -> list[float]:
            return list(acc4(q[1], v[0], v[1], v[2], v[3], tau[0], tau[1], tau[2], tau[3], lock))

        def rk4(q: Sequence[float], v: Sequence[float], a1: Sequence[float], tau: Sequence[float], h: float,
                lock: Sequence[bool]) -> tuple[list[float], list[float]]:
            q0, q1, q2, q3 = q
            v0, v1, v2, v3 = v
            a10, a11, a12, a13 = a1
            t0, t1, t2, t3 = tau
            hh = 0.5 * h
            u0, u1, u2, u3 = v0 + hh * a10, v1 + hh * a11, v2 + hh * a12, v3 + hh * a13
            a20, a21, a22, a23 = acc4(q1 + hh * v1, u0, u1, u2, u3, t0, t1, t2, t3, lock)
            s0, s1, s2, s3 = v0 + hh * a20, v1 + hh * a21, v2 + hh * a22, v3 + hh * a23
            a30, a31, a32, a33 = acc4(q1 + hh * u1, s0, s1, s2, s3, t0, t1, t2, t3, lock)
            e0, e1, e2, e3 = v0 + h * a30, v1 + h * a31, v2 + h * a32, v3 + h * a33
            a40, a41, a42, a43 = acc4(q1 + h * s1, e0, e1, e2, e3, t0, t1, t2, t3, lock)
            h6 = h / 6.0
            return (
                [q0 + h6 * (v0 + 2.0 * (u0 + s0) + e0), q1 + h6 * (v1 + 2.0 * (u1 + s1) + e1),
                 q2 + h6 * (v2 + 2.0 * (u2 + s2) + e2), q3 + h6 * (v3 + 2.0 * (u3 + s3) + e3)],
                [v0 + h6 * (a10 + 2.0 * (a20 + a30) + a40), v1 + h6 * (a11 + 2.0 * (a21 + a31) + a41),
                 v2 + h6 * (a12 + 2.0 * (a22 + a32) + a42), v3 + h6 * (a13 + 2.0 * (a23 + a33) + a43)],
            )

        return Kernels(accel, rk4)
