"""The units of each axis of a system, from its system file: gear, encoder, speed monitor, torque.

    from hil.host.scales import axis_scale, volts_per_joint_torque
    scale = axis_scale(system, system.axis(1))   # the AxisScale card 1 is started with
    scale.to_counts(0.5)                          # joint rad -> encoder counts

The launcher passes these figures to each card (``--gear-ratio``, ``--counts-per-rev``,
``--monitor-scale``) and the host converts with the same :class:`~hil.joint_card.scaling.AxisScale`,
so both sides read one source: the plant model's gear of the joint (the SCARA's default gear
when the system has no plant) and the drive parameters of the axis (the drive's defaults when the
file sets none).
"""

from __future__ import annotations

from hil.host.system import AxisConfig, System
from hil.joint_card.scaling import AxisScale
from hil.plant import registry
from hil.servo_drive.objects import PARAM_BY_KEY


def axis_scale(system: System, ax: AxisConfig) -> AxisScale:
    """The :class:`AxisScale` of an axis, as its card uses it."""
    return AxisScale(ratio=gear_ratio(system, ax), counts_per_rev=counts_per_rev(ax),
                     monitor_v_per_rpm=monitor_scale(ax))


def gear_ratio(system: System, ax: AxisConfig) -> float:
    """Joint units per motor rad: the plant model's gear of the joint, else the SCARA's default."""
    if system.plant is not None:
        model = registry.create(system.plant.model, payload=system.plant.payload)
        if ax.axis <= model.n:
            return float(model.axes[ax.axis - 1].ratio)
    return float(AxisScale.for_axis(ax.axis).ratio)


def _drive_param(ax: AxisConfig, key: str) -> float:
    """A drive parameter of the axis: the system file's value, else the drive's default."""
    return float(ax.drive.get(key, PARAM_BY_KEY[key].default))


def counts_per_rev(ax: AxisConfig) -> int:
    """Encoder counts per motor revolution: the drive's encoder lines, quadrature."""
    return int(_drive_param(ax, "encoder_lines")) * 4


def monitor_scale(ax: AxisConfig) -> float:
    """The drive's speed monitor in V/rpm."""
    return _drive_param(ax, "speed_monitor_scale")


def volts_per_joint_torque(system: System, ax: AxisConfig) -> float:
    """D/A volts per N*m (or N) at the joint with the axis's drive in analog current mode."""
    scale = _drive_param(ax, "analog_current_scale")
    kt = _drive_param(ax, "torque_constant")
    return abs(gear_ratio(system, ax)) / (scale * kt)
