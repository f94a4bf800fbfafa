"""PID with integral clamp and output saturation (seed 002 §5.3 eq. 1), and the two-gain-set PD (§5.3).

Seed 002 eq. (1), per joint n::

    tau = Kp (theta_des - theta) + Kd (omega_des - omega) + Ki * integral(theta_des - theta) dt

"where saturation limits were placed on the integrated error term". Discretised at the card's
period T (backward rectangle, so the integral includes this sample's error)::

    e_k = theta_des,k - theta_k,   de_k = omega_des,k - omega_k
    I_k = clamp(I_{k-1} + Ki * T * e_k, -i_limit, +i_limit)      (the clamped integral term, V)
    u_k = clamp(Kp e_k + Kd de_k + I_k, -u_max, +u_max)          (V, to the D/A)

The velocity is the measured one (the drive's speed monitor through the A/D), not a difference of
positions, as on the seed 000 card. Gains are in volts of D/A output per unit of error.
"""

from __future__ import annotations

from typing import ClassVar

from firmware_models.base import FirmwareModel, ParamSpec, SampleInputs, SampleOutputs, StabilityReport
from firmware_models.fixedpoint import FixedFormat

Q16 = FixedFormat.Q16_16
Q8 = FixedFormat.Q8_8


class PidModel(FirmwareModel):
    name = "pid"
    version = 1
    description = "PID with integral clamp and output saturation"
    source = "seed 002 §5.3 eq. (1)"
    parameters: ClassVar[tuple[ParamSpec, ...]] = (
        ParamSpec("kp", Q16, 0.0, 10000.0, "V/rad", "proportional gain"),
        ParamSpec("kd", Q16, 0.0, 1000.0, "V/(rad/s)", "derivative (velocity error) gain", 0.0),
        ParamSpec("ki", Q16, 0.0, 30000.0, "V/(rad*s)", "integral gain", 0.0),
        ParamSpec("i_limit", Q8, 0.0, 10.0, "V", "clamp of the integral term", 10.0),
        ParamSpec("u_max", Q8, 0.0, 10.0, "V", "output saturation", 10.0),
    )
    # MPY/APAC for three terms, integral update and clamp, output clamp, loads/stores and the call:
    # about 60 single-cycle instructions in C50 assembly; declared with margin.
    cycles = 90
    supports_bumpless = True

    def _setup(self) -> None:
        p = self.p
        self._kp = p["kp"]
        self._kd = p["kd"]
        self._ki_t = p["ki"] * self.sample_period
        self._ilim = p["i_limit"]
        self._umax = p["u_max"]

    def _reset(self) -> None:
        self.integral = 0.0

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        e = inputs.setpoint_position - inputs.position
        de = inputs.setpoint_velocity - inputs.velocity
        i = self.integral + self._ki_t * e
        ilim = self._ilim
        i = ilim if i > ilim else -ilim if i < -ilim else i
        self.integral = i
        u = self._kp * e + self._kd * de + i
        umax = self._umax
        sat = u > umax or u < -umax
        if sat:
            u = umax if u > 0 else -umax
        return SampleOutputs(u, u, sat, diagnostics={"error": e, "integral": i})

    def _bumpless(self, inputs: SampleInputs, previous_command: float) -> None:
        # Choose I so that the next sample with these inputs outputs previous_command again.
        e = inputs.setpoint_position - inputs.position
        de = inputs.setpoint_velocity - inputs.velocity
        i = previous_command - self._kp * e - self._kd * de - self._ki_t * e
        self.integral = max(-self._ilim, min(self._ilim, i))

    def _state(self) -> dict[str, float]:
        return {"integral": self.integral}

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        return {"kp": 40.0, "kd": 1.5, "ki": 20.0, "i_limit": 2.0, "u_max": 10.0}


class ScheduledPdModel(FirmwareModel):
    """PD with two gain sets, switched at a velocity tolerance (seed 002 §5.3).

    "One set of large gains when the joint velocity was greater than some tolerance, and smaller
    gains when the velocities are below some tolerance"::

        (Kp, Kd) = (kp_hi, kd_hi) if |omega| > v_tol else (kp_lo, kd_lo)
        u = clamp(Kp (theta_des - theta) + Kd (omega_des - omega), -u_max, +u_max)

    The switch uses the measured joint velocity, has no hysteresis (the seed describes none) and
    takes effect in the same sample. There is no state, hence no bumpless transfer.
    """

    name = "pd_sched"
    version = 1
    description = "PD with two gain sets switched at a velocity tolerance"
    source = "seed 002 §5.3"
    parameters: ClassVar[tuple[ParamSpec, ...]] = (
        ParamSpec("kp_hi", Q16, 0.0, 10000.0, "V/rad", "proportional gain above the tolerance"),
        ParamSpec("kd_hi", Q16, 0.0, 1000.0, "V/(rad/s)", "derivative gain above the tolerance"),
        ParamSpec("kp_lo", Q16, 0.0, 10000.0, "V/rad", "proportional gain at or below the tolerance"),
        ParamSpec("kd_lo", Q16, 0.0, 1000.0, "V/(rad/s)", "derivative gain at or below the tolerance"),
        ParamSpec("v_tol", Q16, 0.0, 1000.0, "rad/s", "velocity tolerance that selects the gain set"),
        ParamSpec("u_max", Q8, 0.0, 10.0, "V", "output saturation", 10.0),
    )
    cycles = 70

    def _setup(self) -> None:
        p = self.p
        self._hi = (p["kp_hi"], p["kd_hi"])
        self._lo = (p["kp_lo"], p["kd_lo"])
        self._tol = p["v_tol"]
        self._umax = p["u_max"]

    def _reset(self) -> None:
        self.gain_set = 0

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        w = inputs.velocity
        high = w > self._tol or w < -self._tol
        kp, kd = self._hi if high else self._lo
        self.gain_set = 1 if high else 0
        e = inputs.setpoint_position - inputs.position
        u = kp * e + kd * (inputs.setpoint_velocity - w)
        umax = self._umax
        sat = u > umax or u < -umax
        if sat:
            u = umax if u > 0 else -umax
        return SampleOutputs(u, u, sat, diagnostics={"error": e, "gain_set": float(self.gain_set)})

    def _stability(self) -> StabilityReport | None:
        # Both sets must be usable: a zero proportional gain in either set leaves the joint unheld.
        ok = self.p["kp_hi"] > 0 and self.p["kp_lo"] > 0
        return StabilityReport(ok, min(self.p["kp_hi"], self.p["kp_lo"]), "both proportional gains must be > 0")

    def _state(self) -> dict[str, float]:
        return {"gain_set": float(self.gain_set)}

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        return {"kp_hi": 60.0, "kd_hi": 2.0, "kp_lo": 25.0, "kd_lo": 0.8, "v_tol": 0.2, "u_max": 10.0}
