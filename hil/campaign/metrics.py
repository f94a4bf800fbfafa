"""The metrics a campaign computes from each run's logged signals (docs/campaigns.md, "Metrics").

    check_metric("max_error.2")                 # ConfigError if the name is not a metric
    compute(["rms(error1, 0.5)", "max_error.1"], run_record)

* the demo's step figures (:func:`hil.host.analysis.step_metrics`), per joint: ``rise_time.J``,
  ``overshoot.J``, ``settling_time.J``, ``max_error.J``, ``final_error.J``, ``rms_error.J`` (NaN on a
  run that is not a step);
* signal statistics ``STAT(SIGNAL)`` or ``STAT(SIGNAL, T0)`` (from T0 s after the trajectory starts),
  STAT one of rms, mean, std, min, max, absmax, p2p, final; SIGNAL any logged signal (positionN,
  velocityN, setpointN, errorN, dacN);
* the adaptive law's estimates (replayed from the logged signals, :mod:`hil.campaign.trajectory`):
  ``estimate_error`` (relative error of the inertial estimates a1, a2, a3, j2 at the end),
  ``estimate_error_initial``, ``estimate_error_ratio`` (end / start), ``NAME_hat`` (the final estimate);
* ``emcy_count``: EMCY frames the drives sent during the run.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hil.errors import ConfigError
from hil.host.analysis import step_metrics

STEP_FIGURES = ("rise_time", "overshoot", "settling_time", "max_error", "final_error", "rms_error")
STATS: dict[str, Callable[[np.ndarray], float]] = {
    "rms": lambda x: float(np.sqrt(np.mean(x * x))),
    "mean": lambda x: float(np.mean(x)),
    "std": lambda x: float(np.std(x)),
    "min": lambda x: float(np.min(x)),
    "max": lambda x: float(np.max(x)),
    "absmax": lambda x: float(np.max(np.abs(x))),
    "p2p": lambda x: float(np.ptp(x)),
    "final": lambda x: float(x[-1]),
}
SIGNALS = ("position", "velocity", "setpoint", "error", "dac")
ESTIMATE_METRICS = ("estimate_error", "estimate_error_initial", "estimate_error_ratio")
ESTIMATE_NAMES = ("a1", "a2", "a3", "j2", "f1", "f2", "c1", "c2")
INERTIAL = ("a1", "a2", "a3", "j2")
OTHER = ("emcy_count",)
STEP_RE = re.compile(rf"^({'|'.join(STEP_FIGURES)})\.(\d)$")
STAT_RE = re.compile(rf"^({'|'.join(STATS)})\(\s*(({'|'.join(SIGNALS)})\d)\s*(?:,\s*([0-9.eE+-]+)\s*)?\)$")
HAT_RE = re.compile(rf"^({'|'.join(ESTIMATE_NAMES)})_hat$")


def check_metric(name: str) -> None:
    if STEP_RE.match(name) or HAT_RE.match(name) or name in ESTIMATE_METRICS or name in OTHER:
        return
    if m := STAT_RE.match(name):
        if m.group(4) is not None:
            try:
                float(m.group(4))
            except ValueError:
                raise ConfigError(f"metric {name!r}: the start time must be a number of seconds") from None
        return
    raise ConfigError(f"unknown metric {name!r}: use {'|'.join(STEP_FIGURES)}.J, STAT(SIGNAL[, T0]) with STAT "
                      f"{'|'.join(STATS)} and SIGNAL {'|'.join(SIGNALS)}N, {', '.join(ESTIMATE_METRICS)}, "
                      f"NAME_hat or {', '.join(OTHER)}")


@dataclass
class RunRecord:
    """What a run leaves for its metrics."""

    columns: Mapping[str, np.ndarray]  # the logger's columns (t, k, signals)
    t_start: float  # bus time the trajectory starts
    step_targets: dict[int, tuple[float, float]] = field(default_factory=dict)  # joint -> (start, target)
    estimates: dict[str, np.ndarray] = field(default_factory=dict)  # NAME -> estimate per logged row
    true_estimates: dict[str, float] = field(default_factory=dict)
    emcy_count: int = 0


def relative_error(values: Mapping[str, float], true: Mapping[str, float], names: Sequence[str] = INERTIAL) -> float:
    """|nu^ - nu| / |nu| over ``names``."""
    num = math.fsum((values[n] - true[n]) ** 2 for n in names)
    den = math.fsum(true[n] ** 2 for n in names)
    return math.sqrt(num / den) if den > 0 else math.nan


def compute(names: Sequence[str], record: RunRecord) -> dict[str, float]:
    cols = record.columns
    t = np.asarray(cols["t"], dtype=float)
    out: dict[str, float] = {}
    steps = {}
    for joint, (start, target) in record.step_targets.items():
        if f"position{joint}" in cols:
            steps[joint] = step_metrics(t, cols[f"position{joint}"], target, start, record.t_start)
    est = record.estimates
    have_est = bool(est) and all(n in record.true_estimates for n in INERTIAL)
    for name in names:
        value = math.nan
        if m := STEP_RE.match(name):
            joint = int(m.group(2))
            if joint in steps:
                value = float(getattr(steps[joint], m.group(1)))
        elif m := STAT_RE.match(name):
            signal = m.group(2)
            t0 = float(m.group(4) or 0.0)
            if signal in cols:
                x = np.asarray(cols[signal], dtype=float)[t >= record.t_start + t0 - 1e-12]
                if x.size:
                    value = STATS[m.group(1)](x)
        elif m := HAT_RE.match(name):
            if m.group(1) in est:
                value = float(est[m.group(1)][-1])
        elif name in ESTIMATE_METRICS and have_est:
            first = relative_error({n: float(est[n][0]) for n in INERTIAL}, record.true_estimates)
            last = relative_error({n: float(est[n][-1]) for n in INERTIAL}, record.true_estimates)
            value = {"estimate_error": last, "estimate_error_initial": first,
                     "estimate_error_ratio": last / first if first > 0 else math.nan}[name]
        elif name == "emcy_count":
            value = float(record.emcy_count)
        out[name] = value
    return out
