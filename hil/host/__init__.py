"""hil.host: the host side's Python API (docs/card.md, "Host API"; docs/host.md).

Downloads (:mod:`hil.host.download`) and per-axis requests through the command and status blocks
(:mod:`hil.host.axes`); system files (:mod:`hil.host.system`), the launcher and supervisor
(:mod:`hil.host.launcher`), the :class:`~hil.host.host.Host` of a running system
(:mod:`hil.host.host`), the trajectory generator (:mod:`hil.host.trajectory`) and the data logger
(:mod:`hil.host.logger`). The names below load their module on first use, so importing another
``hil.host`` module (the launcher, the CLI) does not pull in the firmware models and scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.host.axes import (
        AxisStatus,
        algorithm_control,
        read_status,
        servo_off,
        servo_on,
        servo_reset,
        set_feedforward,
        set_mode,
        set_setpoint,
        wait_samples,
        wait_until,
    )
    from hil.host.download import (
        DownloadError,
        DownloadRefused,
        DownloadResult,
        DownloadTimeout,
        download,
        download_image,
    )
    from hil.host.host import Host, HostError
    from hil.host.launcher import Launcher, LaunchError
    from hil.host.logger import SignalLogger
    from hil.host.system import System, SystemFileError, load_system
    from hil.host.trajectory import JointLimits, Pose, Trajectory, TrajectoryError

_EXPORTS = {
    **dict.fromkeys(("AxisStatus", "algorithm_control", "read_status", "servo_off", "servo_on", "servo_reset",
                     "set_feedforward", "set_mode", "set_setpoint", "wait_samples", "wait_until"), "hil.host.axes"),
    **dict.fromkeys(("DownloadError", "DownloadRefused", "DownloadResult", "DownloadTimeout", "download",
                     "download_image"), "hil.host.download"),
    **dict.fromkeys(("Host", "HostError"), "hil.host.host"),
    **dict.fromkeys(("Launcher", "LaunchError"), "hil.host.launcher"),
    **dict.fromkeys(("SignalLogger",), "hil.host.logger"),
    **dict.fromkeys(("System", "SystemFileError", "load_system"), "hil.host.system"),
    **dict.fromkeys(("JointLimits", "Pose", "Trajectory", "TrajectoryError"), "hil.host.trajectory"),
}

__all__ = [
    "AxisStatus",
    "DownloadError",
    "DownloadRefused",
    "DownloadResult",
    "DownloadTimeout",
    "Host",
    "HostError",
    "JointLimits",
    "LaunchError",
    "Launcher",
    "Pose",
    "SignalLogger",
    "System",
    "SystemFileError",
    "Trajectory",
    "TrajectoryError",
    "algorithm_control",
    "download",
    "download_image",
    "load_system",
    "read_status",
    "servo_off",
    "servo_on",
    "servo_reset",
    "set_feedforward",
    "set_mode",
    "set_setpoint",
    "wait_samples",
    "wait_until",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hil.host' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # also replaces the submodule attribute the import set (hil.host.download)
    return value
