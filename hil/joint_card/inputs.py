"""The firmware model's inputs of one sample, from the memory's blocks and the drive's feedback.

Own feedback in joint units (the position from encoder counts, the velocity from the speed-monitor
voltage the A/D read), every joint's setpoints from the host's command blocks (accelerations by
backward difference of the setpoint velocities), and, on a card with neighbours, their positions
and velocities from the inter-card exchange of the previous sample (an entry its card already wrote at
this SYNC holds them as ``previous_*``; one not yet written, as ``position``/``velocity``).

The blocks come as :class:`~hil.joint_card.reads.SampleReads` gives them, one flat tuple of raw values;
where each value sits is looked up once, here, from the blocks' declarations.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import repeat
from operator import itemgetter, sub, truediv
from typing import Any

from firmware_models import SampleInputs
from hil.joint_card.reads import SampleReads
from hil.joint_card.scaling import AxisScale


class InputBuilder:
    """The :class:`SampleInputs` of each sample of one card (keeps the last setpoint velocities)."""

    def __init__(self, axis: int, period: float, scales: Sequence[AxisScale], reads: SampleReads) -> None:
        self.axis = axis
        self.index = axis - 1
        self.period = period
        self.scales = list(scales)  # of every axis, in axis order
        self.scale = self.scales[self.index]
        # AxisScale.from_counts is counts / counts_per_unit: the divisors of every axis, once
        self._per_unit = tuple(sc.counts_per_unit for sc in self.scales)
        if len(reads.commands) != len(self._per_unit):
            raise ValueError(f"{len(self._per_unit)} axis scales for {len(reads.commands)} command blocks")
        self._axes = axes = len(self._per_unit)
        self._no_acc = (0.0,) * axes  # the first sample's accelerations: no velocity before
        self._prev_sp_vel: tuple[float, ...] | None = None
        cmd, xch = reads.command_fields, reads.exchange_fields
        sp_pos = [at + cmd["setpoint_position"] for at in reads.commands]
        sp_vel = [at + cmd["setpoint_velocity"] for at in reads.commands]
        # every axis's setpoints in one C call each (itemgetter of one index gives the value, not a tuple)
        self._sp_pos = itemgetter(*sp_pos)
        self._sp_vel = itemgetter(*sp_vel)
        self._own_sp = (sp_pos[self.index], sp_vel[self.index])
        # each neighbour: its axis index and where its entry's fields are, in the order used below
        self._others = tuple(
            (n, at + xch["sync_index"], at + xch["previous_position"], at + xch["previous_velocity"],
             at + xch["position"], at + xch["velocity"]) for n, at in reads.exchanges)

    def build(self, counter: int, values: Sequence[Any], position_counts: int, volts: float,
              sync_index: int = 0) -> SampleInputs:
        """``values``: :meth:`SampleReads.read`'s tuple; ``sync_index``: this sample's SYNC as the exchange
        entries count it (``sync_index`` field)."""
        period = self.period
        index = self.index
        per_unit = self._per_unit
        position = position_counts / per_unit[index]
        velocity = self.scale.velocity_from_volts(volts)
        if self._axes == 1:  # alone in its memory: no exchange, no other setpoints
            at_pos, at_vel = self._own_sp
            sp_vel1 = values[at_vel] / per_unit[0]
            prev = self._prev_sp_vel
            self._prev_sp_vel = (sp_vel1,)
            acc = 0.0 if prev is None else (sp_vel1 - prev[0]) / period
            return SampleInputs(counter, period, values[at_pos] / per_unit[0], sp_vel1, acc, position,
                                velocity, self.axis)
        # the per-axis arithmetic in C loops (map), the same operations in the same order as written out:
        # setpoint / counts_per_unit, (v - v_before) / period
        sp_pos = tuple(map(truediv, self._sp_pos(values), per_unit))
        vel = tuple(map(truediv, self._sp_vel(values), per_unit))
        prev = self._prev_sp_vel
        self._prev_sp_vel = vel
        acc = self._no_acc if prev is None else tuple(map(truediv, map(sub, vel, prev), repeat(period)))
        jp = [0.0] * self._axes
        jv = [0.0] * self._axes
        for n, at_sync, at_prev_pos, at_prev_vel, at_pos, at_vel in self._others:
            k = per_unit[n]
            if values[at_sync] == sync_index:  # its card has published this sample already
                jp[n] = values[at_prev_pos] / k
                jv[n] = values[at_prev_vel] / k
            else:
                jp[n] = values[at_pos] / k
                jv[n] = values[at_vel] / k
        jp[index] = position
        jv[index] = velocity
        return SampleInputs(counter, period, sp_pos[index], vel[index], acc[index], position, velocity, self.axis,
                            tuple(jp), tuple(jv), sp_pos, vel, acc)
