"""The arm's dynamics for the support modules: hil.plant.uniq's model (read, not changed) with the harmonic
drives' friction, and the two steps the modules take every period, inverse (M(q) a + b(q, w) + friction(w))
and acceleration (M(q)^-1 (tau - b(q, w) - friction(w))).

The observer, the controller and the data logger each run one of these per millisecond, so they are
computed in local floats, one pass each: :meth:`ArmModel.inverse` and :meth:`ArmModel.acceleration` restate
``Uniq.mass_matrix``, ``Uniq.bias``, :meth:`ArmModel.friction` and hil.plant.model.solve (its pivoting
included) operation for operation, so they give the same bits as the generic path,
:meth:`ArmModel.inverse_generic` and :meth:`ArmModel.acceleration_generic` (tests/vme/test_vme_arm.py runs both).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hil.plant.model import solve
from hil.plant.uniq import UNIQ_AXES, Uniq

_INF = math.inf


def solve_block(m11: float, m22: float, m23: float, m33: float, r0: float, r1: float,
                r2: float) -> tuple[float, float, float]:
    """hil.plant.model.solve of ``[[m11, 0, 0], [0, m22, m23], [0, m23, m33]] x = r``, step for step: the
    same pivots, eliminations (those of a zero factor skipped) and back-substitution, zero terms included
    (they carry a NaN or a signed zero as the generic loop does)."""
    if m11 == 0.0:
        raise ZeroDivisionError("singular matrix")
    if not -_INF < 1.0 / m11 < _INF:  # (a subnormal or NaN m11: its zero factors are not zero; the generic loop)
        x = solve([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]], [r0, r1, r2])
        return x[0], x[1], x[2]
    # column 0: rows 1 and 2 have a zero factor (0.0 * inv), so they are left as they are
    if abs(m23) > abs(m22):  # column 1: max() keeps the first of equal keys, so row 2 only when strictly larger
        p1, p2, q1, q2, s1, s2 = m23, m33, m22, m23, r2, r1  # rows 1 and 2 swapped
    else:
        p1, p2, q1, q2, s1, s2 = m22, m23, m23, m33, r1, r2
    if p1 == 0.0:
        raise ZeroDivisionError("singular matrix")
    factor = q1 * (1.0 / p1)
    if factor != 0.0:
        q2 = q2 - factor * p2
        s2 = s2 - factor * s1
    if q2 == 0.0:
        raise ZeroDivisionError("singular matrix")
    x2 = s2 / q2
    x1 = (s1 - p2 * x2) / p1
    return (r0 - 0.0 * x1 - 0.0 * x2) / m11, x1, x2


class ArmModel:
    """The arm's dynamics for the support modules: hil.plant.uniq's model (read, not changed) with the
    harmonic drives' friction; ``payload`` as the plant's."""

    def __init__(self, payload: float, rest: Sequence[float]) -> None:
        self.model = Uniq(payload=payload, rotor_inertia=[a.rotor_inertia for a in UNIQ_AXES])
        self.axes = UNIQ_AXES
        self.rest = list(rest)  #: rad: where the joints the cage does not drive stand (the plant's start)
        if self.model.n != 3 or len(self.axes) != 3:
            raise ValueError("the arm model's kernels are written for the 3 joints of the UNIQ arm")
        # per axis (viscous, coulomb, coulomb velocity), and the rotor inertia reflected on M's diagonal
        self._friction = tuple((a.viscous, a.coulomb, a.coulomb_velocity) for a in self.axes)
        self._reflected = tuple(self.model.reflected)

    def friction(self, w: Sequence[float]) -> list[float]:
        return [a.viscous * v + a.coulomb * math.tanh(v / a.coulomb_velocity) for a, v in zip(self.axes, w,
                                                                                              strict=True)]

    # ------------------------------------------------------------------ the generic path (the reference)
    def inverse_generic(self, q: Sequence[float], w: Sequence[float], a: Sequence[float]) -> list[float]:
        """Joint torques for (q, w, a): M(q) a + b(q, w) + friction(w)."""
        m = self.model.mass_matrix(q)
        b = self.model.bias(q, w)
        f = self.friction(w)
        return [sum(m[i][j] * a[j] for j in range(3)) + b[i] + f[i] for i in range(3)]

    def acceleration_generic(self, q: Sequence[float], w: Sequence[float], tau: Sequence[float]) -> list[float]:
        b = self.model.bias(q, w)
        f = self.friction(w)
        return solve(self.model.mass_matrix(q), [t - bi - fi for t, bi, fi in zip(tau, b, f, strict=True)])

    # ------------------------------------------------------------------ every period
    def _terms(self, q: Sequence[float], w: Sequence[float]) -> tuple[float, ...]:
        """M's four distinct entries (rotor inertia included), b and the friction: Uniq._mass_matrix,
        Uniq._bias and :meth:`friction` as they write them, one m11_terms for both."""
        u = self.model
        m11, d2, d3 = u.m11_terms(q)
        q1, q2 = q[1], q[2]
        c3 = math.cos(q2)
        e = u.e
        ref0, ref1, ref2 = self._reflected
        m22 = u.m22_0 + 2.0 * e * c3 + ref1
        m23 = u.m23_0 + e * c3
        m33 = u.m23_0 + ref2
        es3 = e * math.sin(q2)
        c2 = math.cos(q1)
        c23 = math.cos(q1 + q2)
        w1, w2, w3 = w
        g3 = u.g3
        b0 = (d2 * w2 + d3 * w3) * w1
        b1 = -0.5 * d2 * w1 * w1 - es3 * (2.0 * w2 + w3) * w3 + u.g2 * c2 + g3 * c23
        b2 = -0.5 * d3 * w1 * w1 + es3 * w2 * w2 + g3 * c23
        (v0, c0, k0), (v1, c1, k1), (v2, c2_, k2) = self._friction
        tanh = math.tanh
        f0 = v0 * w1 + c0 * tanh(w1 / k0)
        f1 = v1 * w2 + c1 * tanh(w2 / k1)
        f2 = v2 * w3 + c2_ * tanh(w3 / k2)
        return m11 + ref0, m22, m23, m33, b0, b1, b2, f0, f1, f2

    def inverse(self, q: Sequence[float], w: Sequence[float], a: Sequence[float]) -> list[float]:
        """Joint torques for (q, w, a): M(q) a + b(q, w) + friction(w) (:meth:`inverse_generic`'s bits: sum()
        starts from 0, and M's zero entries are multiplied as there)."""
        m11, m22, m23, m33, b0, b1, b2, f0, f1, f2 = self._terms(q, w)
        a0, a1, a2 = a
        return [0.0 + m11 * a0 + 0.0 * a1 + 0.0 * a2 + b0 + f0,
                0.0 + 0.0 * a0 + m22 * a1 + m23 * a2 + b1 + f1,
                0.0 + 0.0 * a0 + m23 * a1 + m33 * a2 + b2 + f2]

    def acceleration(self, q: Sequence[float], w: Sequence[float], tau: Sequence[float]) -> list[float]:
        """M(q)^-1 (tau - b(q, w) - friction(w)) (:meth:`acceleration_generic`'s bits)."""
        m11, m22, m23, m33, b0, b1, b2, f0, f1, f2 = self._terms(q, w)
        t0, t1, t2 = tau
        return list(solve_block(m11, m22, m23, m33, t0 - b0 - f0, t1 - b1 - f1, t2 - b2 - f2))
