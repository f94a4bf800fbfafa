"""The firmware model's inputs of one sample, from the memory's blocks and the drive's feedback.

Own feedback in joint units (the position from encoder counts, the velocity from the speed-monitor
voltage the A/D read), every joint's setpoints from the host's command blocks (accelerations by
backward difference of the setpoint velocities), and, on a card with neighbours, their positions
and velocities from the inter-card exchange of the previous sample.
"""

from __future__ import annotations

from collections.abc import Sequence

from firmware_models import SampleInputs
from hil.joint_card.scaling import AxisScale
from hil.memory import Snapshot


class InputBuilder:
    """The :class:`SampleInputs` of each sample of one card (keeps the last setpoint velocities)."""

    def __init__(self, axis: int, period: float, scales: Sequence[AxisScale]) -> None:
        self.axis = axis
        self.index = axis - 1
        self.period = period
        self.scales = list(scales)  # of every axis, in axis order
        self.scale = self.scales[self.index]
        self._prev_sp_vel: list[float] | None = None

    def build(self, counter: int, commands: Sequence[Snapshot], others: Sequence[tuple[int, Snapshot]],
              position_counts: int, volts: float) -> SampleInputs:
        scale = self.scale
        period = self.period
        index = self.index
        scales = self.scales
        position = scale.from_counts(position_counts)
        velocity = scale.velocity_from_volts(volts)
        sp_pos = [sc.from_counts(c.setpoint_position) for sc, c in zip(scales, commands, strict=True)]
        sp_vel = [sc.from_counts(c.setpoint_velocity) for sc, c in zip(scales, commands, strict=True)]
        prev = self._prev_sp_vel
        sp_acc = [0.0] * len(sp_vel) if prev is None else [(v - p) / period for v, p in zip(sp_vel, prev, strict=True)]
        self._prev_sp_vel = sp_vel
        inputs = SampleInputs(counter, period, sp_pos[index], sp_vel[index], sp_acc[index], position, velocity,
                              self.axis)
        axes = len(scales)
        if axes > 1:
            jp = [0.0] * axes
            jv = [0.0] * axes
            for n, e in others:
                sc = scales[n]
                jp[n] = sc.from_counts(e.position)
                jv[n] = sc.from_counts(e.velocity)
            jp[index] = position
            jv[index] = velocity
            inputs.joint_positions = tuple(jp)
            inputs.joint_velocities = tuple(jv)
            inputs.joint_setpoint_positions = tuple(sp_pos)
            inputs.joint_setpoint_velocities = tuple(sp_vel)
            inputs.joint_setpoint_accelerations = tuple(sp_acc)
        return inputs
