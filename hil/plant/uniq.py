"""The NASA/UNIQ 3-axis arm of seed 002: waist (vertical axis), shoulder and elbow (horizontal axes).

Conventions: q1 waist angle about +z (up); q2 shoulder elevation of the upper arm above the
horizontal; q3 elbow angle of the forearm relative to the upper arm (q3 = 0: arm straight). No
offsets between the axes, so the waist is inertially decoupled from shoulder and elbow (M12 = M13 =
0) and gravity acts on shoulder and elbow only. Each link is an axisymmetric body along its own
axis: transverse inertia It about its centre of mass, axial inertia Ia.

With r2 = Lc2 c2, r3 = L2 c2 + Lc3 c23, rp = L2 c2 + L3 c23 (horizontal distances from the waist
axis) and z the heights, Lagrange gives

    M11 = I1 + m2 r2^2 + I2a s2^2 + I2t c2^2 + m3 r3^2 + I3a s23^2 + I3t c23^2 + mp rp^2
    M22 = m2 Lc2^2 + I2t + m3 (L2^2 + Lc3^2 + 2 L2 Lc3 c3) + I3t + mp (L2^2 + L3^2 + 2 L2 L3 c3)
    M23 = m3 (Lc3^2 + L2 Lc3 c3) + I3t + mp (L3^2 + L2 L3 c3)
    M33 = m3 Lc3^2 + I3t + mp L3^2
    b1 = dM11/dq2 q1' q2' + dM11/dq3 q1' q3'
    b2 = -1/2 dM11/dq2 q1'^2 - 2 e s3 q2' q3' - e s3 q3'^2 + G2
    b3 = -1/2 dM11/dq3 q1'^2 + e s3 q2'^2 + G3
    G2 = g [(m2 Lc2 + (m3 + mp) L2) c2 + (m3 Lc3 + mp L3) c23],  G3 = g (m3 Lc3 + mp L3) c23

with e = m3 L2 Lc3 + mp L2 L3. The parameters are reasoned from the seed (docs/plant.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hil.plant.model import GRAVITY, AxisParams, JointKind, Kernels, ParametrisedModel


@dataclass(frozen=True, slots=True)
class UniqParams:
    """Reasoned from seed 002 (1 m reach, 15 kg payload, 8.62 kg actuators); see docs/plant.md."""

    I1: float = 0.15  # kg m^2: turntable, shoulder actuator and bracket about the waist axis
    m2: float = 10.12  # kg: upper-arm composite tube 1.5 kg + elbow actuator 8.62 kg at its end
    L2: float = 0.5  # m: upper arm (L2 + L3 = 1 m reach)
    Lc2: float = 0.463  # m: (1.5 * 0.25 + 8.62 * 0.5) / 10.12
    I2t: float = 0.13  # kg m^2: transverse, about the upper arm's centre of mass
    I2a: float = 0.024  # kg m^2: about the upper arm's own axis
    m3: float = 1.7  # kg: forearm composite tube 1.2 kg + wrist flange 0.5 kg at its end
    L3: float = 0.5  # m
    Lc3: float = 0.324  # m: (1.2 * 0.25 + 0.5 * 0.5) / 1.7
    I3t: float = 0.047  # kg m^2
    I3a: float = 0.002  # kg m^2
    payload: float = 15.0  # kg, point mass at the wrist (the seed's rated payload at 1 m reach)
    gravity: float = GRAVITY


_DEG = math.pi / 180.0

#: 1:100 harmonic drives (seed 002); friction, rotor inertia and stops reasoned (docs/plant.md).
UNIQ_AXES: tuple[AxisParams, ...] = (
    AxisParams("waist", JointKind.REVOLUTE, 1 / 100, 2.0, 5.0, 0.01, -170 * _DEG, 170 * _DEG, 5.0e-4),
    AxisParams("shoulder", JointKind.REVOLUTE, 1 / 100, 2.0, 5.0, 0.01, -100 * _DEG, 100 * _DEG, 5.0e-4),
    AxisParams("elbow", JointKind.REVOLUTE, 1 / 100, 2.0, 5.0, 0.01, -160 * _DEG, 160 * _DEG, 5.0e-4),
)


class Uniq(ParametrisedModel[UniqParams]):
    name = "uniq"
    blocks = ((0,), (1, 2))

    params_type = UniqParams
    default_axes = UNIQ_AXES

    def _derive(self, p: UniqParams) -> None:
        mp = p.payload
        self.e = p.m3 * p.L2 * p.Lc3 + mp * p.L2 * p.L3
        self.m22_0 = p.m2 * p.Lc2**2 + p.I2t + p.m3 * (p.L2**2 + p.Lc3**2) + p.I3t + mp * (p.L2**2 + p.L3**2)
        self.m23_0 = p.m3 * p.Lc3**2 + p.I3t + mp * p.L3**2
        self.g2 = p.gravity * (p.m2 * p.Lc2 + (p.m3 + mp) * p.L2)
        self.g3 = p.gravity * (p.m3 * p.Lc3 + mp * p.L3)

    def m11_terms(self, q: Sequence[float]) -> tuple[float, float, float]:
        """M11 and its partial derivatives by q2 and q3."""
        p = self.params
        mp = p.payload
        s2, c2 = math.sin(q[1]), math.cos(q[1])
        s23, c23 = math.sin(q[1] + q[2]), math.cos(q[1] + q[2])
        r2 = p.Lc2 * c2
        r3 = p.L2 * c2 + p.Lc3 * c23
        rp = p.L2 * c2 + p.L3 * c23
        z3 = p.L2 * s2 + p.Lc3 * s23  # = -dr3/dq2
        zp = p.L2 * s2 + p.L3 * s23
        m11 = (
            p.I1
            + p.m2 * r2 * r2
            + p.I2a * s2 * s2
            + p.I2t * c2 * c2
            + p.m3 * r3 * r3
            + p.I3a * s23 * s23
            + p.I3t * c23 * c23
            + mp * rp * rp
        )
        k2 = 2.0 * (p.I2a - p.I2t) * s2 * c2
        k3 = 2.0 * (p.I3a - p.I3t) * s23 * c23
        d3 = k3 - 2.0 * (p.m3 * r3 * p.Lc3 + mp * rp * p.L3) * s23
        d2 = -2.0 * p.m2 * r2 * p.Lc2 * s2 + k2 - 2.0 * (p.m3 * r3 * z3 + mp * rp * zp) + k3
        return m11, d2, d3

    def _mass_matrix(self, q: Sequence[float]) -> list[list[float]]:
        m11, _, _ = self.m11_terms(q)
        c3 = math.cos(q[2])
        m23 = self.m23_0 + self.e * c3
        m22 = self.m22_0 + 2.0 * self.e * c3
        m33 = self.m23_0
        return [[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]]

    def _bias(self, q: Sequence[float], v: Sequence[float]) -> list[float]:
        _, d2, d3 = self.m11_terms(q)
        es3 = self.e * math.sin(q[2])
        c2 = math.cos(q[1])
        c23 = math.cos(q[1] + q[2])
        w1, w2, w3 = v[0], v[1], v[2]
        return [
            (d2 * w2 + d3 * w3) * w1,
            -0.5 * d2 * w1 * w1 - es3 * (2.0 * w2 + w3) * w3 + self.g2 * c2 + self.g3 * c23,
            -0.5 * d3 * w1 * w1 + es3 * w2 * w2 + self.g3 * c23,
        ]

    def potential(self, q: Sequence[float]) -> float:
        return self.g2 * math.sin(q[1]) + self.g3 * math.sin(q[1] + q[2])

    def free_acceleration(self, q: Sequence[float], v: Sequence[float], tau: Sequence[float]) -> list[float]:
        m11, d2, d3 = self.m11_terms(q)
        s3, c3 = math.sin(q[2]), math.cos(q[2])
        c2 = math.cos(q[1])
        c23 = math.cos(q[1] + q[2])
        e = self.e
        es3 = e * s3
        w1, w2, w3 = v[0], v[1], v[2]
        ref = self.reflected
        g3 = self.g3 * c23
        r1 = tau[0] - (d2 * w2 + d3 * w3) * w1
        r2 = tau[1] + 0.5 * d2 * w1 * w1 + es3 * (2.0 * w2 + w3) * w3 - self.g2 * c2 - g3
        r3 = tau[2] + 0.5 * d3 * w1 * w1 - es3 * w2 * w2 - g3
        m22 = self.m22_0 + 2.0 * e * c3 + ref[1]
        m23 = self.m23_0 + e * c3
        m33 = self.m23_0 + ref[2]
        inv_det = 1.0 / (m22 * m33 - m23 * m23)
        return [
            r1 / (m11 + ref[0]),
            (m33 * r2 - m23 * r3) * inv_det,
            (m22 * r3 - m23 * r2) * inv_det,
        ]

    def compiled_dynamics(self) -> tuple[str, tuple[float, ...]] | None:
        """hil/plant/_step.c's "uniq" and its UniqK: what :meth:`m11_terms`, :meth:`_mass_matrix`,
        :meth:`_bias` and :meth:`kernels` read."""
        p = self.params
        return "uniq", (p.I1, p.m2, p.I2a, p.I2t, p.m3, p.I3a, p.I3t, p.Lc2, p.L2, p.Lc3, p.L3, p.payload,
                        self.e, self.g2, self.g3, self.m22_0, self.m23_0)

    def kernels(self, viscous: Sequence[float], coulomb: Sequence[float],
                inv_coulomb_velocity: Sequence[float]) -> Kernels:
        """:meth:`free_acceleration` (with :meth:`m11_terms`) and the friction, and the RK4 sub-step,
        in local floats. Only the shoulder and elbow angles enter M and b."""
        p = self.params
        mp = p.payload
        I1, m2, I2a, I2t, m3, I3a, I3t = p.I1, p.m2, p.I2a, p.I2t, p.m3, p.I3a, p.I3t
        Lc2, L2, Lc3, L3 = p.Lc2, p.L2, p.Lc3, p.L3
        e, g2_, g3_, m22_0, m23_0 = self.e, self.g2, self.g3, self.m22_0, self.m23_0
        ref0, ref1, ref2 = self.reflected
        fv0, fv1, fv2 = viscous
        fc0, fc1, fc2 = coulomb
        iv0, iv1, iv2 = inv_coulomb_velocity
        cos, sin, tanh = math.cos, math.sin, math.tanh
        k2f = 2.0 * (I2a - I2t)
        k3f = 2.0 * (I3a - I3t)
        m33 = m23_0 + ref2

        def acc3(q1: float, q2: float, w1: float, w2: float, w3: float, t0: float, t1: float, t2: float,
                 lock: Sequence[bool]) -> tuple[float, float, float]:
            n0 = t0 - fv0 * w1 - fc0 * tanh(w1 * iv0)
            n1 = t1 - fv1 * w2 - fc1 * tanh(w2 * iv1)
            n2 = t2 - fv2 * w3 - fc2 * tanh(w3 * iv2)
            s2, c2 = sin(q1), cos(q1)
            s23, c23 = sin(q1 + q2), cos(q1 + q2)
            r2 = Lc2 * c2
            r3 = L2 * c2 + Lc3 * c23
            rp = L2 * c2 + L3 * c23
            z3 = L2 * s2 + Lc3 * s23
            zp = L2 * s2 + L3 * s23
            m11 = I1 + m2 * r2 * r2 + I2a * s2 * s2 + I2t * c2 * c2 + m3 * r3 * r3 + I3a * s23 * s23 \
                + I3t * c23 * c23 + mp * rp * rp
            k2 = k2f * s2 * c2
            k3 = k3f * s23 * c23
            d3 = k3 - 2.0 * (m3 * r3 * Lc3 + mp * rp * L3) * s23
            d2 = -2.0 * m2 * r2 * Lc2 * s2 + k2 - 2.0 * (m3 * r3 * z3 + mp * rp * zp) + k3
            s3, c3 = sin(q2), cos(q2)
            es3 = e * s3
            g3 = g3_ * c23
            r1 = n0 - (d2 * w2 + d3 * w3) * w1
            rr2 = n1 + 0.5 * d2 * w1 * w1 + es3 * (2.0 * w2 + w3) * w3 - g2_ * c2 - g3
            rr3 = n2 + 0.5 * d3 * w1 * w1 - es3 * w2 * w2 - g3
            m22 = m22_0 + 2.0 * e * c3 + ref1
            m23 = m23_0 + e * c3
            inv_det = 1.0 / (m22 * m33 - m23 * m23)
            x0 = r1 / (m11 + ref0)
            x1 = (m33 * rr2 - m23 * rr3) * inv_det
            x2 = (m22 * rr3 - m23 * rr2) * inv_det
            if lock:
                if lock[0]:
                    x0 = 0.0
                if lock[1]:
                    x1 = 0.0
                if lock[2]:
                    x2 = 0.0
            return x0, x1, x2

        def accel(q: Sequence[float], v: Sequence[float], tau: Sequence[float], lock: Sequence[bool]) -> list[float]:
            return list(acc3(q[1], q[2], v[0], v[1], v[2], tau[0], tau[1], tau[2], lock))

        def rk4(q: Sequence[float], v: Sequence[float], a1: Sequence[float], tau: Sequence[float], h: float,
                lock: Sequence[bool]) -> tuple[list[float], list[float]]:
            q0, q1, q2 = q
            v0, v1, v2 = v
            a10, a11, a12 = a1
            t0, t1, t2 = tau
            hh = 0.5 * h
            u0, u1, u2 = v0 + hh * a10, v1 + hh * a11, v2 + hh * a12
            a20, a21, a22 = acc3(q1 + hh * v1, q2 + hh * v2, u0, u1, u2, t0, t1, t2, lock)
            s0, s1, s2 = v0 + hh * a20, v1 + hh * a21, v2 + hh * a22
            a30, a31, a32 = acc3(q1 + hh * u1, q2 + hh * u2, s0, s1, s2, t0, t1, t2, lock)
            e0, e1, e2 = v0 + h * a30, v1 + h * a31, v2 + h * a32
            a40, a41, a42 = acc3(q1 + h * s1, q2 + h * s2, e0, e1, e2, t0, t1, t2, lock)
            h6 = h / 6.0
            return (
                [q0 + h6 * (v0 + 2.0 * (u0 + s0) + e0), q1 + h6 * (v1 + 2.0 * (u1 + s1) + e1),
                 q2 + h6 * (v2 + 2.0 * (u2 + s2) + e2)],
                [v0 + h6 * (a10 + 2.0 * (a20 + a30) + a40), v1 + h6 * (a11 + 2.0 * (a21 + a31) + a41),
                 v2 + h6 * (a12 + 2.0 * (a22 + a32) + a42)],
            )

        return Kernels(accel, rk4)
