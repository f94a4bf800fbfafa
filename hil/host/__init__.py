"""hil.host: the host side's Python API (docs/card.md, "Host API"; docs/host.md).

One chain of modules, each importing only those before it:

    system      system files: the System a TOML file describes (hil.host.system)
    scales      each axis's gear, encoder and drive figures (hil.host.scales)
    processes   the nodes of a system, their command lines and files (hil.host.processes)
    teardown    hil down: stop a system from any process (hil.host.teardown)
    launcher    start, supervise and stop the nodes (hil.host.launcher)
    supervisor  hil up's supervisor process (hil.host.supervisor)
    session     the Host of a running system (hil.host.session)

beside them downloads (:mod:`hil.host.transfer`), per-axis requests through the command and
status blocks (:mod:`hil.host.axes`), the trajectory generator (:mod:`hil.host.trajectory`), the
data logger (:mod:`hil.host.logger`) and what ``hil status`` shows (:mod:`hil.host.status`). The
names below load their module on first use, so importing one ``hil.host`` module (the launcher,
the CLI) does not pull in the others' dependencies (the firmware models, scipy).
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
    from hil.host.launcher import Launcher, LaunchError
    from hil.host.logger import SignalLogger
    from hil.host.session import Host, HostError
    from hil.host.system import System, SystemFileError, load_system
    from hil.host.trajectory import JointLimits, Pose, Trajectory, TrajectoryError
    from hil.host.transfer import (
        DownloadError,
        DownloadRefused,
        DownloadResult,
        DownloadTimeout,
        download,
        download_image,
    )

_EXPORTS = {
    **dict.fromkeys(("AxisStatus", "algorithm_control", "read_status", "servo_off", "servo_on", "servo_reset",
                     "set_feedforward", "set_mode", "set_setpoint", "wait_samples", "wait_until"), "hil.host.axes"),
    **dict.fromkeys(("DownloadError", "DownloadRefused", "DownloadResult", "DownloadTimeout", "download",
                     "download_image"), "hil.host.transfer"),
    **dict.fromkeys(("Host", "HostError"), "hil.host.session"),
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
    globals()[name] = value
    return value
