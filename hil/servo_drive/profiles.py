"""Trapezoidal profile generators, stepped once per drive cycle: a position move and a ramp.

:class:`Trapezoid` is the profile position mode's generator (CiA 402 pp, and homing's moves): it
plans on line, every step, from where the set-point is now (position, velocity) to the target with
the profile velocity as the cruise limit, the profile acceleration while speeding up and the profile
deceleration while slowing down: v is raised or lowered towards ``min(v_max, sqrt(2 d |e|))`` (the
fastest speed from which the deceleration still stops at the target), so a new target, a changed
limit or a halt (:meth:`Trapezoid.stop`) re-plans from the present state without a jump. The result
is the textbook trapezoid (triangle for short moves), exact in position at the end (the last step
lands on the target).

:func:`ramp` is the same idea in one dimension less: a value moved towards its target by at most
``rate * dt`` per step (profile velocity's acceleration, profile torque's slope).

Units are the caller's (the drive uses encoder counts and counts/s); nothing here knows the drive.
"""

from __future__ import annotations

import math


def ramp(value: float, target: float, up: float, down: float, dt: float) -> float:
    """``value`` moved towards ``target`` by at most ``up * dt`` when its magnitude grows (or its
    sign changes) and ``down * dt`` when it shrinks; 0 for a rate means no limit."""
    if value == target:
        return value
    shrinking = abs(target) < abs(value) and (target >= 0) == (value >= 0)
    rate = down if shrinking else up
    if rate <= 0:
        return target
    step = rate * dt
    if target > value:
        return min(target, value + step)
    return max(target, value - step)


class Trapezoid:
    """A position set-point generator: (position, velocity) stepped towards a target."""

    def __init__(self, position: float = 0.0, velocity: float = 0.0) -> None:
        self.position = position
        self.velocity = velocity

    def reset(self, position: float, velocity: float = 0.0) -> None:
        self.position = position
        self.velocity = velocity

    @property
    def at_rest(self) -> bool:
        return self.velocity == 0.0

    def step(self, target: float, v_max: float, accel: float, decel: float, dt: float) -> bool:
        """One step towards ``target``; True once the set-point is at the target and at rest."""
        error = target - self.position
        v = self.velocity
        if error == 0.0 and v == 0.0:
            return True
        direction = 1.0 if error > 0 else -1.0
        # the fastest velocity that still stops at the target with the deceleration (in its direction)
        wanted = direction * min(v_max, math.sqrt(2.0 * decel * abs(error))) if decel > 0 else direction * v_max
        v = ramp(v, wanted, accel, decel, dt)
        position = self.position + v * dt
        if (target - position) * direction <= 0.0 and abs(v) <= decel * dt * 2.0 + 1e-12:
            # reached (or would pass it at the end of the deceleration): land on it, at rest
            self.position, self.velocity = target, 0.0
            return True
        self.position, self.velocity = position, v
        return False

    def stop(self, decel: float, dt: float) -> bool:
        """One step of decelerating to rest (halt); True once at rest."""
        self.velocity = ramp(self.velocity, 0.0, decel, decel, dt)
        self.position += self.velocity * dt
        return self.velocity == 0.0
