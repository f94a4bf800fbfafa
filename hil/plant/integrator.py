"""The integrated plant: a model plus state, gears, friction, end stops and the integrator.

* **Integrator**: classical fixed-step RK4 on the joint state (q, q'), with the motor torques held
  constant over the step (the link's zero-order hold). ``advance(dt)`` takes
  N = ceil(dt / max_step) equal sub-steps, so the sub-step always divides the sample period.
  Default ``max_step`` 0.25 ms: 4 sub-steps per 1 ms sample (docs/plant.md: accuracy and cost).
* **Friction** (joint side): tau_f = f q' + k tanh(q' / v_c). The smooth Coulomb law keeps the
  right-hand side Lipschitz for RK4; at construction the plant checks that the friction's
  stiffness k / v_c is stable at the chosen sub-step and raises :class:`ConfigError` if not.
* **End stops**: hard, perfectly inelastic stops. An axis that passes a stop at the end of a
  sub-step is put back on it and the velocity jump is the impulse of a rigid lock (the other axes'
  velocities change as momentum dictates); an axis resting on a stop while the forces push it
  outwards is locked (q'' = 0, the constraint force taken by the stop) for the next sub-step.
* **Braked axes**: axes not in ``active`` are held where they are (a brake), by the same lock.
* **Gears**: motor angle = q / n, motor velocity = q' / n, joint torque = motor torque / n.

Cost (docs/plant.md "Cost per sample"): how a sub-step is computed depends only on the set of locked
axes, so it is decided once per set (:class:`_Plan`): the model's fused kernels where the locked axes
are whole decoupled blocks; a scalar RK4 of the one free axis where all others are held (a single
driven joint, the others braked); the generic constrained solve otherwise. Each gives the same
floating-point operations, in the same order, as the generic path: the results are bit-identical.

Compiled: for a model with compiled dynamics (:meth:`Model.compiled_dynamics`: the SCARA, the UNIQ
arm) the whole sub-step loop of :meth:`Plant.advance` runs in ``hil.plant._step`` (hil/plant/_step.c),
one call per sample, which restates this module's Python and the model's to the bit
(tests/plant/test_plant_compiled.py); ``HIL_PURE_PYTHON=1``, ``compiled=False`` or an extension not
built select the Python loop.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from hil import compiled as compiled_modules
from hil.errors import ConfigError
from hil.plant.model import Model, solve

_native = compiled_modules.load("hil.plant._step")

DEFAULT_MAX_STEP = 0.25e-3  # s: the RK4 sub-step bound (4 sub-steps per 1 ms sample)
FRICTION_STABILITY = 2.0  # max h * lambda of the linearised Coulomb term (RK4's real-axis limit is 2.785)


@dataclass(frozen=True, slots=True)
class _Plan:
    """How q'' is computed while the axes of one locked set are held (built once per set)."""

    flags: tuple[bool, ...] | None  # the fused kernels' lock flags (() for no lock), None: not whole blocks
    whole: bool  # the set is a union of decoupled blocks: locking an axis is zeroing its q''
    free: tuple[int, ...]  # the axes not in the set
    single: int  # the one free axis when the constrained solve has a single unknown, else -1


class Plant:
    """The state of one mechanism, advanced in fixed RK4 sub-steps.

    ``friction``, ``stops``, ``active`` and ``compiled`` are fixed at construction (the compiled loop
    holds them); the state (``q``, ``v``, ``tau_motor``, the brakes) may change between advances."""

    def __init__(
        self,
        model: Model,
        *,
        max_step: float = DEFAULT_MAX_STEP,
        friction: bool = True,
        stops: bool = True,
        active: Iterable[int] | None = None,
        q0: Sequence[float] | None = None,
        v0: Sequence[float] | None = None,
        compiled: bool = True,
    ) -> None:
        if not (max_step > 0.0 and math.isfinite(max_step)):
            raise ConfigError(f"integration step must be positive, got {max_step}")
        self.model = model
        n = model.n
        self.n = n
        self.max_step = max_step
        self.friction = friction
        self.stops = stops
        self.active = tuple(sorted(set(range(n) if active is None else active)))
        if not self.active or any(not 0 <= i < n for i in self.active):
            raise ConfigError(f"active axes must be a non-empty subset of 0..{n - 1}, got {self.active}")
        self.braked = frozenset(range(n)) - frozenset(self.active)
        self.q = [0.0] * n if q0 is None else [float(x) for x in q0]
        self.v = [0.0] * n if v0 is None else [float(x) for x in v0]
        model._check(self.q)
        model._check(self.v)
        for i in self.braked:
            self.v[i] = 0.0
        self.time = 0.0
        self.tau_motor = [0.0] * n
        self.ratio = [a.ratio for a in model.axes]
        self._inv_ratio = [1.0 / r for r in self.ratio]
        self._fv = [a.viscous if friction else 0.0 for a in model.axes]
        self._fc = [a.coulomb if friction else 0.0 for a in model.axes]
        self._inv_vc = [1.0 / a.coulomb_velocity for a in model.axes]
        self._lower = [a.lower for a in model.axes]
        self._upper = [a.upper for a in model.axes]
        if stops:
            for a, x in zip(model.axes, self.q, strict=True):
                if not a.lower <= x <= a.upper:
                    raise ConfigError(f"{model.name}: initial {a.name} = {x} {a.unit} is outside its stops "
                                      f"[{a.lower}, {a.upper}]")
        self._stop_hits = 0  # impacts on an end stop (the Python loop's count)
        self._block_cache: dict[frozenset[int], bool] = {}
        #: the model's fused kernels (None: the generic path), and per locked set its _Plan
        self._kernels = model.kernels(self._fv, self._fc, self._inv_vc)
        #: the Python loop's scalar path of a single free axis (off: the generic constrained solve, for
        #: comparison; the compiled loop has the one constrained solve, whose bits both give)
        self.single_axis_path = True
        self._plans: dict[frozenset[int], _Plan] = {}
        self._substeps = (math.nan, 1, 0.0)  # (dt, steps, h) of the last advance
        self._active_bounds = [(i, self._lower[i], self._upper[i]) for i in self.active]
        if friction:
            self._check_friction_stiffness()
        #: the compiled sub-step loop (hil/plant/_step.c), None: the Python one
        self._stepper = self._compiled_stepper() if compiled else None

    def _compiled_stepper(self) -> Any:
        """The model's compiled sub-step loop with this plant's constants, or None (no compiled dynamics for
        the model, the extension not built, or HIL_PURE_PYTHON set)."""
        dynamics = self.model.compiled_dynamics()
        if _native is None or dynamics is None:
            return None
        name, constants = dynamics
        blocks = [sum(1 << i for i in block) for block in self.model.blocks]
        return _native.Stepper(name, constants, self._fv, self._fc, self._inv_vc, self._lower, self._upper,
                               self.model.reflected, self._inv_ratio, self.active, blocks, self.stops)

    @property
    def compiled(self) -> bool:
        """Whether :meth:`advance` runs the compiled sub-step loop (hil/plant/_step.c)."""
        return self._stepper is not None

    @property
    def stop_hits(self) -> int:
        """Impacts on an end stop so far."""
        return self._stop_hits if self._stepper is None else self._stepper.stop_hits

    # -- the motor side: what the link carries -------------------------------------------------
    def set_motor_torque(self, axis: int, torque: float) -> None:
        """Hold ``torque`` (N*m, motor side) on joint index ``axis`` until changed."""
        self.tau_motor[axis] = float(torque)

    def set_brake(self, axis: int, on: bool) -> None:
        """Brake joint index ``axis`` (held where it is, as the axes outside ``active``) or release it.

        A brake engaging stops the joint at once (a rigid lock, like a stop, without the other joints'
        reaction to the impulse); releasing never moves an axis that is not active."""
        if on and axis not in self.braked:
            self.braked = self.braked | {axis}
            self.v[axis] = 0.0
        elif not on and axis in self.active:
            self.braked = self.braked - {axis}

    def motor_angle(self, axis: int) -> float:
        return self.q[axis] * self._inv_ratio[axis]

    def motor_velocity(self, axis: int) -> float:
        return self.v[axis] * self._inv_ratio[axis]

    def joint_torques(self) -> list[float]:
        return [t * k for t, k in zip(self.tau_motor, self._inv_ratio, strict=True)]

    def energy(self) -> float:
        return self.model.energy(self.q, self.v)

    # -- integration ---------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Integrate over ``dt`` seconds with the held motor torques."""
        if dt <= 0.0:
            return
        last_dt, steps, h = self._substeps
        if dt != last_dt:
            steps = max(1, math.ceil(dt / self.max_step - 1e-9))
            h = dt / steps
            self._substeps = (dt, steps, h)
        stepper = self._stepper
        if stepper is not None:  # the loop of _substep_loop, compiled: q and v updated in place
            stepper.advance(self.q, self.v, self.tau_motor, self.braked, steps, h)
        else:
            self._substep_loop(steps, h)
        self.time += dt

    def _substep_loop(self, steps: int, h: float) -> None:
        """``steps`` RK4 sub-steps of ``h``, each with its locked set and its stops (the Python loop)."""
        tau = self.joint_torques()
        kernels = self._kernels
        plans = self._plans
        for _ in range(steps):
            locked, a1 = self._locked_set(tau)
            plan = plans.get(locked) or self._plan(locked)
            if kernels is not None and plan.flags is not None:
                self.q, self.v = kernels.rk4(self.q, self.v, a1, tau, h, plan.flags)
            elif plan.single >= 0:
                self._rk4_single(plan.single, h, tau, a1)
            else:
                self._rk4(h, tau, locked, a1)
            if self.stops:
                self._enforce_stops(locked)

    def _plan(self, locked: frozenset[int]) -> _Plan:
        """The _Plan of ``locked``, built on first use."""
        whole = self._whole_blocks(locked)
        flags = () if not locked else tuple(i in locked for i in range(self.n)) if whole else None
        free = tuple(i for i in range(self.n) if i not in locked)
        single = free[0] if locked and not whole and len(free) == 1 and self.single_axis_path else -1
        plan = self._plans[locked] = _Plan(flags, whole, free, single)
        return plan

    def _accel(self, q: list[float], v: list[float], tau: list[float], locked: frozenset[int]) -> list[float]:
        plan = self._plans.get(locked) or self._plan(locked)
        kernels = self._kernels
        if kernels is not None and plan.flags is not None:
            return kernels.accel(q, v, tau, plan.flags)
        if plan.single >= 0:
            return self._accel_single(q, v, tau, plan.single)
        fv, fc, ivc = self._fv, self._fc, self._inv_vc
        net = [tau[i] - fv[i] * v[i] - fc[i] * math.tanh(v[i] * ivc[i]) for i in range(self.n)]
        if not locked:
            return self.model.free_acceleration(q, v, net)
        if plan.whole:
            acc = self.model.free_acceleration(q, v, net)
            for i in locked:
                acc[i] = 0.0
            return acc
        return self._constrained(q, v, net, plan.free)

    def _whole_blocks(self, locked: frozenset[int]) -> bool:
        """Whether ``locked`` is a union of the model's decoupled blocks (then locking = zeroing)."""
        known = self._block_cache.get(locked)
        if known is None:
            known = all(set(block) <= locked for block in self.model.blocks if locked & set(block))
            self._block_cache[locked] = known
        return known

    def _constrained(self, q: list[float], v: list[float], net: list[float], free: tuple[int, ...]) -> list[float]:
        """q'' with q''_i = 0 on the locked axes: solve the free axes' rows of M q'' = net - b."""
        acc = [0.0] * self.n
        if not free:
            return acc
        m = self.model._mass_matrix(q)  # reflected rotor inertia added below, on the rows used
        b = self.model._bias(q, v)
        ref = self.model.reflected
        if len(free) == 1:
            (i,) = free
            acc[i] = (net[i] - b[i]) / (m[i][i] + ref[i])
            return acc
        for i in free:
            m[i][i] += ref[i]
        if len(free) == 2:
            i, j = free
            ri, rj = net[i] - b[i], net[j] - b[j]
            mii, mij, mjj = m[i][i], m[i][j], m[j][j]
            inv_det = 1.0 / (mii * mjj - mij * mij)
            acc[i] = (mjj * ri - mij * rj) * inv_det
            acc[j] = (mii * rj - mij * ri) * inv_det
            return acc
        sub = [[m[i][j] for j in free] for i in free]
        x = solve(sub, [net[i] - b[i] for i in free])
        for i, xi in zip(free, x, strict=True):
            acc[i] = xi
        return acc

    def _accel_single(self, q: list[float], v: list[float], tau: list[float], i: int) -> list[float]:
        """:meth:`_constrained` with the one free axis ``i``."""
        acc = [0.0] * self.n
        acc[i] = self._free_axis_accel(q, v, tau, i)
        return acc

    def _free_axis_accel(self, q: list[float], v: list[float], tau: list[float], i: int) -> float:
        """q''_i with every other axis held: (net_i - b_i) / (M_ii + reflected_i), the operations of
        :meth:`_accel` and :meth:`_constrained`, from the model's terms of that axis alone."""
        m_ii, b_i = self.model.axis_terms(q, v, i)
        vi = v[i]
        net_i = tau[i] - self._fv[i] * vi - self._fc[i] * math.tanh(vi * self._inv_vc[i])
        return (net_i - b_i) / (m_ii + self.model.reflected[i])

    def _rk4_single(self, i: int, h: float, tau: list[float], a1: list[float]) -> None:
        """:meth:`_rk4` with every axis but ``i`` held, in scalars. A held axis has q' = +0.0 and
        q'' = 0.0, so at every stage and after the step :meth:`_rk4` gives it q + 0.0 and q' = 0.0:
        those are computed once; the free axis's stages are the same operations as there."""
        q, v = self.q, self.v
        held = [x + 0.0 for x in q]  # the held axes' positions at every stage
        qs, vs = held[:], [0.0] * self.n  # one stage's state: the free axis's entries set per stage
        accel = self._free_axis_accel
        qi, vi, a1i = q[i], v[i], a1[i]
        hh = 0.5 * h
        v2 = vi + hh * a1i
        qs[i], vs[i] = qi + hh * vi, v2
        a2i = accel(qs, vs, tau, i)
        v3 = vi + hh * a2i
        qs[i], vs[i] = qi + hh * v2, v3
        a3i = accel(qs, vs, tau, i)
        v4 = vi + h * a3i
        qs[i], vs[i] = qi + h * v3, v4
        a4i = accel(qs, vs, tau, i)
        h6 = h / 6.0
        held[i] = qi + h6 * (vi + 2.0 * (v2 + v3) + v4)
        velocity = [0.0] * self.n
        velocity[i] = vi + h6 * (a1i + 2.0 * (a2i + a3i) + a4i)
        self.q, self.v = held, velocity

    def _rk4(self, h: float, tau: list[float], locked: frozenset[int], a1: list[float]) -> None:
        """One RK4 step of (q, v) with the first stage's acceleration ``a1`` already known."""
        n = range(self.n)
        q, v = self.q, self.v
        hh = 0.5 * h
        q2 = [q[i] + hh * v[i] for i in n]
        v2 = [v[i] + hh * a1[i] for i in n]
        a2 = self._accel(q2, v2, tau, locked)
        q3 = [q[i] + hh * v2[i] for i in n]
        v3 = [v[i] + hh * a2[i] for i in n]
        a3 = self._accel(q3, v3, tau, locked)
        q4 = [q[i] + h * v3[i] for i in n]
        v4 = [v[i] + h * a3[i] for i in n]
        a4 = self._accel(q4, v4, tau, locked)
        h6 = h / 6.0
        self.q = [q[i] + h6 * (v[i] + 2.0 * (v2[i] + v3[i]) + v4[i]) for i in n]
        self.v = [v[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]) for i in n]

    # -- end stops -----------------------------------------------------------------------------
    def _locked_set(self, tau: list[float]) -> tuple[frozenset[int], list[float]]:
        """The axes locked for the next sub-step, and the first RK4 stage's acceleration with them.

        Locked: the braked axes, plus the axes resting on a stop that the forces press against it.
        """
        q, v = self.q, self.v
        acc = self._accel(q, v, tau, self.braked)
        if not self.stops:
            return self.braked, acc
        pressed = [
            i
            for i, lo, hi in self._active_bounds
            if (q[i] >= hi and v[i] >= 0.0 and acc[i] > 0.0) or (q[i] <= lo and v[i] <= 0.0 and acc[i] < 0.0)
        ]
        if not pressed:
            return self.braked, acc
        locked = self.braked.union(pressed)
        still = True
        for i in pressed:
            if v[i] != 0.0:
                still = False
            v[i] = 0.0
        if still and (self._plans.get(locked) or self._plan(locked)).whole:
            for i in pressed:
                acc[i] = 0.0  # a decoupled block: locking it changes nothing else
            return locked, acc
        return locked, self._accel(q, v, tau, locked)

    def _enforce_stops(self, locked: frozenset[int]) -> None:
        q, v = self.q, self.v
        hit: list[int] = []
        for i, lo, hi in self._active_bounds:
            if q[i] > hi:
                q[i] = hi
                if v[i] > 0.0:
                    hit.append(i)
            elif q[i] < lo:
                q[i] = lo
                if v[i] < 0.0:
                    hit.append(i)
        if hit:
            self._stop_hits += len(hit)
            self._impact(frozenset(hit), locked)

    def _impact(self, hit: frozenset[int], locked: frozenset[int]) -> None:
        """Inelastic impact: v_S -> 0 on the hit axes, v_F += M_FF^-1 M_FS v_S on the free ones."""
        stopped = hit | locked
        free = [i for i in range(self.n) if i not in stopped]
        v = self.v
        if free:
            m = self.model.mass_matrix(self.q)
            sub = [[m[i][j] for j in free] for i in free]
            rhs = [sum(m[i][j] * v[j] for j in hit) for i in free]
            dv = solve(sub, rhs)
            for i, d in zip(free, dv, strict=True):
                v[i] += d
        for i in hit:
            v[i] = 0.0

    # -- construction checks -------------------------------------------------------------------
    def _check_friction_stiffness(self) -> None:
        """Raise if the smooth Coulomb law is too stiff for RK4 at this sub-step anywhere in range."""
        import numpy as np

        steps = 9
        grids = [np.linspace(a.lower, a.upper, steps) for a in self.model.axes]
        worst = 0.0
        rng = np.random.default_rng(0)
        for _ in range(64):
            q = [float(rng.choice(g)) for g in grids]
            m = np.array(self.model.mass_matrix(q))
            k = np.diag([self._fc[i] * self._inv_vc[i] for i in range(self.n)])
            idx = list(self.active)
            mi = np.linalg.inv(m[np.ix_(idx, idx)])
            lam = float(np.max(np.abs(np.linalg.eigvals(mi @ k[np.ix_(idx, idx)]))))
            worst = max(worst, lam)
        h = self.max_step
        if h * worst > FRICTION_STABILITY:
            raise ConfigError(
                f"{self.model.name}: the smooth Coulomb friction is too stiff for a {h * 1e3:g} ms step "
                f"(h * lambda = {h * worst:.2f} > {FRICTION_STABILITY}); use a smaller step or a larger "
                f"Coulomb velocity scale"
            )
