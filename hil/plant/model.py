"""What every plant model declares: its axes (gears, friction, stops) and its rigid-body dynamics.

A model is the joint-side equation of motion

    M(q) q'' + b(q, q') = tau_joint - friction(q')

with ``M`` the mass matrix (reflected rotor inertia included on its diagonal) and ``b`` the
Coriolis/centrifugal and gravity terms. The integrator (:mod:`hil.plant.integrator`) owns friction,
stops and gears; a model owns only ``M``, ``b`` and the potential energy.

Subclasses implement :meth:`Model._mass_matrix`, :meth:`Model._bias` and :meth:`Model.potential`
and may override :meth:`Model.free_acceleration` with a closed form (the generic one solves the
full system), which is where the per-sample cost goes.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from enum import Enum
from typing import Generic, Protocol, TypeVar

from hil.errors import ConfigError

GRAVITY = 9.80665  # m/s^2, standard gravity


class JointKind(Enum):
    REVOLUTE = "revolute"  # joint unit: rad, joint torque N*m
    PRISMATIC = "prismatic"  # joint unit: m, joint force N


@dataclass(frozen=True, slots=True)
class AxisParams:
    """One axis: its gear, friction and end stops, all joint side unless the name says motor.

    ``ratio`` is n in q = n * phi (phi the motor angle in rad): rad/rad for a revolute joint
    (1/100 for a 100:1 reduction), m/rad for a prismatic one (a screw of lead 2*pi*n per motor
    revolution). Power is conserved through the gear, so tau_joint = tau_motor / n.
    """

    name: str
    kind: JointKind
    ratio: float
    viscous: float  # N*m/(rad/s) or N/(m/s), joint side
    coulomb: float  # N*m or N, joint side
    coulomb_velocity: float  # rad/s or m/s: the velocity scale of the smooth (tanh) Coulomb law
    lower: float  # rad or m: the end stop below
    upper: float  # rad or m: the end stop above
    rotor_inertia: float = 0.0  # kg*m^2, motor side (rotor + gear input), reflected as J/n^2

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ratio) and self.ratio != 0.0):
            raise ConfigError(f"axis {self.name}: gear ratio must be finite and non-zero, got {self.ratio}")
        for label, value in (
            ("viscous friction", self.viscous),
            ("Coulomb friction", self.coulomb),
            ("rotor inertia", self.rotor_inertia),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"axis {self.name}: {label} must be >= 0, got {value}")
        if not self.coulomb_velocity > 0.0:
            raise ConfigError(f"axis {self.name}: Coulomb velocity scale must be > 0, got {self.coulomb_velocity}")
        if not self.lower < self.upper:
            raise ConfigError(f"axis {self.name}: lower stop {self.lower} must be below upper stop {self.upper}")

    @property
    def unit(self) -> str:
        return "rad" if self.kind is JointKind.REVOLUTE else "m"

    @property
    def reflected_inertia(self) -> float:
        """The rotor inertia seen at the joint: J / n^2 (kg*m^2, or kg for a prismatic joint)."""
        return self.rotor_inertia / (self.ratio * self.ratio)


#: acc(q, v, tau, lock) -> q'': joint friction applied, the axes with lock[i] set held (q''_i = 0)
AccelKernel = Callable[[Sequence[float], Sequence[float], Sequence[float], Sequence[bool]], list[float]]
#: rk4(q, v, a1, tau, h, lock) -> (q, v) after one RK4 sub-step whose first stage is a1
Rk4Kernel = Callable[[Sequence[float], Sequence[float], Sequence[float], Sequence[float], float, Sequence[bool]],
                     tuple[list[float], list[float]]]


@dataclass(frozen=True)
class Kernels:
    """A model's fused per-sub-step code, valid when the locked axes form whole decoupled blocks
    (then locking an axis is zeroing its acceleration): the same floating-point operations, in
    the same order, as :meth:`Plant._accel` with :meth:`Model.free_acceleration` and
    :meth:`Plant._rk4`, in plain local floats."""

    accel: AccelKernel
    rk4: Rk4Kernel


def solve(matrix: Sequence[Sequence[float]], rhs: Sequence[float]) -> list[float]:
    """Solve a small dense system by Gaussian elimination with partial pivoting (plain floats)."""
    n = len(rhs)
    a = [[*map(float, row), float(r)] for row, r in zip(matrix, rhs, strict=True)]
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(a[r][col]))
        if a[pivot][col] == 0.0:
            raise ZeroDivisionError("singular matrix")
        a[col], a[pivot] = a[pivot], a[col]
        head = a[col]
        inv = 1.0 / head[col]
        for r in range(col + 1, n):
            row = a[r]
            factor = row[col] * inv
            if factor != 0.0:
                for c in range(col, n + 1):
                    row[c] -= factor * head[c]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        row = a[r]
        acc = row[n]
        for c in range(r + 1, n):
            acc -= row[c] * x[c]
        x[r] = acc / row[r]
    return x


class Model(ABC):
    """A rigid multi-axis mechanism: axes plus joint-side dynamics."""

    #: the registry name ("scara", "uniq")
    name: str = ""
    #: groups of axes whose mass-matrix entries couple only within the group (M_ij = 0 across groups)
    blocks: tuple[tuple[int, ...], ...] = ()

    def __init__(self, axes: Sequence[AxisParams], gravity: float = GRAVITY) -> None:
        self.axes: tuple[AxisParams, ...] = tuple(axes)
        self.n = len(self.axes)
        self.gravity = gravity
        self.reflected = [axis.reflected_inertia for axis in self.axes]
        if not self.blocks:
            self.blocks = (tuple(range(self.n)),)

    # -- what a subclass provides ------------------------------------------------------------
    @abstractmethod
    def _mass_matrix(self, q: Sequence[float]) -> list[list[float]]:
        """The link mass matrix, without reflected rotor inertia."""

    @abstractmethod
    def _bias(self, q: Sequence[float], v: Sequence[float]) -> list[float]:
        """Coriolis/centrifugal plus gravity generalised forces b(q, v)."""

    @abstractmethod
    def potential(self, q: Sequence[float]) -> float:
        """Gravitational potential energy (J), zero at q = 0."""

    # -- the public, checked views ----------------------------------------------------------
    def mass_matrix(self, q: Sequence[float]) -> list[list[float]]:
        """M(q) including the rotor inertia reflected through each gear (J/n^2 on the diagonal)."""
        self._check(q)
        m = self._mass_matrix(q)
        for i, extra in enumerate(self.reflected):
            m[i][i] += extra
        return m

    def bias(self, q: Sequence[float], v: Sequence[float]) -> list[float]:
        self._check(q)
        self._check(v)
        return self._bias(q, v)

    def kinetic(self, q: Sequence[float], v: Sequence[float]) -> float:
        m = self.mass_matrix(q)
        return 0.5 * sum(v[i] * m[i][j] * v[j] for i in range(self.n) for j in range(self.n))

    def energy(self, q: Sequence[float], v: Sequence[float]) -> float:
        return self.kinetic(q, v) + self.potential(q)

    def axis_terms(self, q: Sequence[float], v: Sequence[float], i: int) -> tuple[float, float]:
        """(M_ii without the reflected inertia, b_i): what q''_i needs when every other axis is held.

        Models override it with the very expressions of :meth:`_mass_matrix` and :meth:`_bias` for
        that entry (the plant's single-axis path must give the generic path's floats exactly)."""
        return self._mass_matrix(q)[i][i], self._bias(q, v)[i]

    def free_acceleration(self, q: Sequence[float], v: Sequence[float], tau: Sequence[float]) -> list[float]:
        """q'' of the unconstrained system for net joint forces ``tau`` (friction already applied).

        The generic form solves M q'' = tau - b; models override it with a closed form.
        """
        b = self._bias(q, v)
        return solve(self.mass_matrix(q), [t - bi for t, bi in zip(tau, b, strict=True)])

    def kernels(self, viscous: Sequence[float], coulomb: Sequence[float],
                inv_coulomb_velocity: Sequence[float]) -> Kernels | None:
        """Fused kernels for this model with the plant's friction constants, or None (the plant then
        uses the generic path). Models with a closed form override this."""
        return None

    def compiled_dynamics(self) -> tuple[str, tuple[float, ...]] | None:
        """Which dynamics of hil/plant/_step.c restate this model's (its name there) and their constants,
        in that file's order, or None: no compiled dynamics (the plant integrates in Python). A model that
        changes the dynamics of one that has them overrides this with None."""
        return None

    def describe(self) -> str:
        return f"{self.name}: {self.n} axes ({', '.join(a.name for a in self.axes)})"

    def _check(self, values: Sequence[float]) -> None:
        if len(values) != self.n:
            raise ValueError(f"{self.name}: expected {self.n} values, got {len(values)}")


class ModelParams(Protocol):
    """What :class:`ParametrisedModel` needs of a model's parameter record (a frozen dataclass)."""

    @property
    def payload(self) -> float:
        """kg"""

    @property
    def gravity(self) -> float:
        """m/s^2"""


ParamsT = TypeVar("ParamsT", bound=ModelParams)


class ParametrisedModel(Model, Generic[ParamsT]):
    """A model built from a parameter record and its axes, with the overrides the registry passes: the
    payload (kg) and the motor-side rotor inertia per axis (kg*m^2). Subclasses declare the record's
    type and their default axes, and derive their constants in :meth:`_derive`."""

    params_type: type[ParamsT]
    default_axes: tuple[AxisParams, ...]

    def __init__(
        self,
        params: ParamsT | None = None,
        axes: Sequence[AxisParams] | None = None,
        *,
        payload: float | None = None,
        rotor_inertia: Sequence[float] | None = None,
    ) -> None:
        p = params if params is not None else self.params_type()
        axes = self.default_axes if axes is None else axes
        if payload is not None:
            p = replace(p, payload=payload)  # type: ignore[type-var]
        if rotor_inertia is not None:
            axes = [replace(a, rotor_inertia=j) for a, j in zip(axes, rotor_inertia, strict=True)]
        super().__init__(axes, gravity=p.gravity)
        self.params = p
        self._derive(p)

    @abstractmethod
    def _derive(self, p: ParamsT) -> None:
        """The constants of the dynamics from the parameters."""
