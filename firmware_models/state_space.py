"""A linear discrete state-space controller whose matrices come from a scipy design.

The card runs, on the position error ``e_k = theta_des,k - theta_k``::

    u_k     = C x_k + D e_k            (V, clamped to +-u_max for the D/A)
    x_{k+1} = A x_k + B e_k

(``scipy.signal.dlsim``'s convention: the output uses the state before the update). The order is
1..4; ``A`` is stored in Q8.24, ``B``, ``C``, ``D`` in Q16.16. Entries beyond the order must be zero.

:func:`design_state_space` does the host-side design: a continuous transfer function
``num(s)/den(s)`` -> ``scipy.signal.tf2ss`` -> ``scipy.signal.cont2discrete`` at the card's period,
then a diagonal change of state coordinates that balances ``|B_i|`` against ``|C_i|`` (the transfer
function is unchanged; it keeps both well inside Q16.16 with small relative quantisation error).
The stability check: the spectral radius of the quantised ``A`` must not exceed 1 (+1e-6, so that
an integrator's pole at z = 1 passes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from scipy import signal

from firmware_models.base import FirmwareModel, ParamSpec, SampleInputs, SampleOutputs, StabilityReport
from firmware_models.errors import ImageErrorCode, ParameterError
from firmware_models.fixedpoint import FixedFormat

MAX_ORDER = 4
STABILITY_TOLERANCE = 1e-6


def _matrix_specs() -> tuple[ParamSpec, ...]:
    specs: list[ParamSpec] = [ParamSpec("order", FixedFormat.INT16, 1, MAX_ORDER, "", "number of states")]
    for i in range(1, MAX_ORDER + 1):
        for j in range(1, MAX_ORDER + 1):
            specs.append(ParamSpec(f"a{i}{j}", FixedFormat.Q8_24, -127.0, 127.0, "", f"A[{i},{j}]", 0.0))
    for i in range(1, MAX_ORDER + 1):
        specs.append(ParamSpec(f"b{i}", FixedFormat.Q16_16, -32000.0, 32000.0, "", f"B[{i}] (per rad)", 0.0))
    for i in range(1, MAX_ORDER + 1):
        specs.append(ParamSpec(f"c{i}", FixedFormat.Q16_16, -32000.0, 32000.0, "V", f"C[{i}]", 0.0))
    specs.append(ParamSpec("d", FixedFormat.Q16_16, -32000.0, 32000.0, "V/rad", "D (feedthrough)", 0.0))
    specs.append(ParamSpec("u_max", FixedFormat.Q8_8, 0.0, 10.0, "V", "output saturation", 10.0))
    return tuple(specs)


class StateSpaceModel(FirmwareModel):
    name = "state_space"
    version = 1
    description = "linear discrete state-space controller on the position error"
    source = "scipy design: tf2ss then cont2discrete at the card's period"
    parameters: ClassVar[tuple[ParamSpec, ...]] = _matrix_specs()
    supports_bumpless = False

    def _setup(self) -> None:
        p = self.p
        n = int(p["order"])
        self.order = n
        for i in range(1, MAX_ORDER + 1):
            for j in range(1, MAX_ORDER + 1):
                if (i > n or j > n) and p[f"a{i}{j}"] != 0.0:
                    raise ParameterError(f"state_space: a{i}{j} must be 0 for order {n}", ImageErrorCode.OUT_OF_RANGE)
            if i > n and (p[f"b{i}"] != 0.0 or p[f"c{i}"] != 0.0):
                raise ParameterError(f"state_space: b{i}/c{i} must be 0 for order {n}", ImageErrorCode.OUT_OF_RANGE)
        self._a = [[p[f"a{i}{j}"] for j in range(1, n + 1)] for i in range(1, n + 1)]
        self._b = [p[f"b{i}"] for i in range(1, n + 1)]
        self._c = [p[f"c{i}"] for i in range(1, n + 1)]
        self._d = p["d"]
        self._umax = p["u_max"]

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The quantised (A, B, C, D) the card runs, as numpy arrays (for dlsim and the docs)."""
        n = self.order
        return (
            np.array(self._a, dtype=float).reshape(n, n),
            np.array(self._b, dtype=float).reshape(n, 1),
            np.array(self._c, dtype=float).reshape(1, n),
            np.array([[self._d]], dtype=float),
        )

    def cycle_cost(self) -> int:
        n = self.order
        # n*n + 2n + 1 MACs (with LT/MPY/APAC pairs: 2 cycles each), state shuffle, clamp, call.
        return 2 * (n * n + 2 * n + 1) + 4 * n + 50

    def _reset(self) -> None:
        self.x = [0.0] * self.order

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        e = inputs.setpoint_position - inputs.position
        x = self.x
        u = self._d * e
        for ci, xi in zip(self._c, x, strict=True):
            u += ci * xi
        self.x = [
            sum(aij * xj for aij, xj in zip(row, x, strict=True)) + bi * e
            for row, bi in zip(self._a, self._b, strict=True)
        ]
        umax = self._umax
        sat = u > umax or u < -umax
        if sat:
            u = umax if u > 0 else -umax
        return SampleOutputs(u, u, sat, diagnostics={"error": e})

    def _stability(self) -> StabilityReport | None:
        a, _, _, _ = self.matrices()
        rho = float(max(abs(np.linalg.eigvals(a))))
        margin = 1.0 - rho
        return StabilityReport(
            margin >= -STABILITY_TOLERANCE, margin, f"spectral radius of A is {rho:.9g} (must be <= 1)"
        )

    def _state(self) -> dict[str, float]:
        return {f"x{i + 1}": v for i, v in enumerate(self.x)}

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        # PID with a filtered derivative: Kp + Ki/s + Kd s/(tau s + 1), Kp=40, Ki=20, Kd=1.5, tau=5 ms.
        kp, ki, kd, tau = 40.0, 20.0, 1.5, 0.005
        period = cls.default_sample_period if sample_period is None else sample_period
        return design_state_space([kd + kp * tau, kp + ki * tau, ki], [tau, 1.0, 0.0], period)


def design_state_space(
    num: Sequence[float],
    den: Sequence[float],
    sample_period: float,
    *,
    method: str = "zoh",
    u_max: float = 10.0,
    balance: bool = True,
) -> dict[str, float]:
    """Design the ``state_space`` model's parameters from a continuous transfer function.

    ``num``/``den`` are polynomial coefficients in s, highest power first (scipy's convention), of
    the controller from position error [rad] to D/A command [V]. Returns the parameter dict for
    :func:`hil.joint_card.image.build_image`. Raises ParameterError if the design does not fit the
    card (order above 4, improper, or entries outside their fixed-point formats).
    """
    a, b, c, d = signal.tf2ss(num, den)
    n = a.shape[0]
    if not 1 <= n <= MAX_ORDER:
        raise ParameterError(f"state_space: order {n} is outside 1..{MAX_ORDER}", ImageErrorCode.OUT_OF_RANGE)
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), sample_period, method=method)
    ad, bd, cd = np.asarray(ad, float), np.asarray(bd, float), np.asarray(cd, float)
    if balance:
        s = np.ones(n)
        for i in range(n):
            bi, ci = abs(bd[i, 0]), abs(cd[0, i])
            if bi > 0 and ci > 0:
                s[i] = math.sqrt(bi / ci)
        # x = S x~  ->  A~ = S^-1 A S, B~ = S^-1 B, C~ = C S
        ad = ad * s[np.newaxis, :] / s[:, np.newaxis]
        bd = bd / s[:, np.newaxis]
        cd = cd * s[np.newaxis, :]
    params: dict[str, float] = {"order": float(n), "d": float(np.asarray(dd).reshape(-1)[0]), "u_max": u_max}
    for i in range(n):
        for j in range(n):
            params[f"a{i + 1}{j + 1}"] = float(ad[i, j])
        params[f"b{i + 1}"] = float(bd[i, 0])
        params[f"c{i + 1}"] = float(cd[0, i])
    for name, value in params.items():
        StateSpaceModel.param_spec(name).encode(value)  # raises ParameterError when it does not fit
    return params
