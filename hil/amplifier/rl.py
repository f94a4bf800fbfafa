"""The winding current solved in closed form over one switching sub-interval.

Over a sub-interval the bridge applies a constant voltage ``u`` and the back-EMF ``e`` is taken as
constant (its value at the sub-interval's midpoint: the rotor turns by < 0.1 electrical rad in one
64 µs PWM period at the 200 rad/s saturation speed), so the loop ``L di/dt = u - R i - e`` is
linear with constant coefficients and

    i(t) = i_inf + (i0 - i_inf) exp(-t/tau),   i_inf = (u - e)/R,   tau = L/R

exactly. :func:`linear` returns the end current and the integrals of ``i`` and ``i^2`` (for the
mean torque, the bus charge and the copper loss).

**Open switches leave the diodes to decide** (:func:`diode_state`): a sub-interval is described by
the voltage the loop sees while its current is positive (``u_pos``) and while it is negative
(``u_neg >= u_pos``). Motoring forward, off (high side open, the other low side closed): a positive
current freewheels through the opposite diode (``u_pos = 0``), a negative one, driven by the
back-EMF, returns through the high-side diode into the bus (``u_neg = +V``). Every switch open
(the braking bridge's off time): ``u_pos = -V``, ``u_neg = +V``, the current returns to the bus
either way. At zero current with ``u_pos <= e <= u_neg`` no path conducts and the current stays
at zero (discontinuous conduction: with every switch open the motor coasts, an amplifier
"dropout"). Where the current crosses zero inside a sub-interval the crossing time is solved
exactly and the sub-interval split there. The bus current is ``i u / V``: power ``u i`` comes
from the bus only while ``|u| = V``.
"""

from __future__ import annotations

import math

#: What one sub-interval did, a plain tuple (the hot path builds one per sub-interval):
#: (end current A, ∫ i dt A s, ∫ i² dt A² s, ∫ i_bus dt A s: drawn from the bus > 0, returned < 0).
Segment = tuple[float, float, float, float]


def linear(i0: float, i_inf: float, dt: float, tau: float) -> tuple[float, float, float]:
    """End current, ∫i dt and ∫i² dt of ``i0 -> i_inf`` with time constant ``tau`` over ``dt``."""
    x = math.exp(-dt / tau)
    d = i0 - i_inf
    one_x = 1.0 - x
    i_end = i_inf + d * x
    q = i_inf * dt + d * tau * one_x
    q2 = i_inf * i_inf * dt + 2.0 * i_inf * d * tau * one_x + 0.5 * d * d * tau * (1.0 - x * x)
    return i_end, q, q2


def on_state(i0: float, u: float, e: float, dt: float, r: float, tau: float, v_bus: float) -> Segment:
    """Switches closed both ways: ``u`` (``+-v_bus`` through the bus, or 0 with the phases shorted)
    applies whatever the current's sign."""
    i_end, q, q2 = linear(i0, (u - e) / r, dt, tau)
    return i_end, q, q2, (q * u / v_bus if u else 0.0)


def diode_state(i: float, u_pos: float, u_neg: float, e: float, dt: float, r: float, tau: float,
                v_bus: float) -> Segment:
    """Some switches open: the diodes decide ``u`` (module docstring)."""
    q = q2 = qb = 0.0
    left = dt
    for _ in range(3):  # at most: decay to zero, then conduct the other way (or rest at zero)
        if i > 0.0:
            u = u_pos
        elif i < 0.0:
            u = u_neg
        elif e < u_pos:
            u = u_pos  # the EMF drives a positive current
        elif e > u_neg:
            u = u_neg  # the EMF drives a negative current
        else:
            return 0.0, q, q2, qb  # no path conducts: the current stays at zero
        i_inf = (u - e) / r
        h = left
        crossing = i != 0.0 and i_inf != 0.0 and (i > 0.0) != (i_inf > 0.0)
        if crossing:
            t0 = tau * math.log((i - i_inf) / -i_inf)
            crossing = t0 < left
            if crossing:
                h = t0
        i_end, dq, dq2 = linear(i, i_inf, h, tau)
        q += dq
        q2 += dq2
        if u:
            qb += dq * u / v_bus
        left -= h
        i = 0.0 if crossing else i_end
        if not crossing or left <= 0.0:
            return i, q, q2, qb
    return i, q, q2, qb
