"""The firmware model's inputs of one sample, from the memory's blocks and the drive's feedback.

Own feedback in joint units (the position from encoder counts, the velocity from the speed-monitor
voltage the A/D read), every joint's setpoints from the host's command blocks (accelerations by
backward difference of the setpoint velocities), and, on a card with neighbours, their positions
and velocities from the inter-card exchange of the previous sample (an entry its card already wrote at
this SYNC holds them as ``previous_*``; one not yet written, as ``position``/``velocity``).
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
        # AxisScale.from_counts is counts / counts_per_unit: the divisors of every axis, once
        self._per_unit = tuple(sc.counts_per_unit for sc in self.scales)
        self._prev_sp_vel: tuple[float, ...] | None = None

    def build(self, counter: int, commands: Sequence[Snapshot], others: Sequence[tuple[int, Snapshot]],
              position_counts: int, volts: float, sync_index: int = 0) -> SampleInputs:
        """``sync_index``: this sample's SYNC as the exchange entries count it (``sync_index`` field)."""
        period = self.period
        index = self.index
        per_unit = self._per_unit
        position = position_counts / per_unit[index]
        velocity = self.scale.velocity_from_volts(volts)
        if len(per_unit) == 1:  # alone in its memory: no exchange, no other setpoints
            own = commands[0]
            sp_vel1 = own.setpoint_velocity / per_unit[0]
            prev = self._prev_sp_vel
            self._prev_sp_vel = (sp_vel1,)
            acc = 0.0 if prev is None else (sp_vel1 - prev[0]) / period
            return SampleInputs(counter, period, own.setpoint_position / per_unit[0], sp_vel1, acc, position,
                                velocity, self.axis)
        sp_pos = []
        sp_vel = []
        for c, k in zip(commands, per_unit, strict=True):
            sp_pos.append(c.setpoint_position / k)
            sp_vel.append(c.setpoint_velocity / k)
        prev = self._prev_sp_vel
        self._prev_sp_vel = vel = tuple(sp_vel)
        acc = (0.0,) * len(vel) if prev is None else tuple([(v - p) / period for v, p in zip(vel, prev, strict=True)])
        jp = [0.0] * len(per_unit)
        jv = jp.copy()
        for n, e in others:
            k = per_unit[n]
            if e.sync_index == sync_index:  # its card has published this sample already
                jp[n] = e.previous_position / k
                jv[n] = e.previous_velocity / k
            else:
                jp[n] = e.position / k
                jv[n] = e.velocity / k
        jp[index] = position
        jv[index] = velocity
        return SampleInputs(counter, period, sp_pos[index], vel[index], acc[index], position, velocity, self.axis,
                            tuple(jp), tuple(jv), tuple(sp_pos), vel, acc)
