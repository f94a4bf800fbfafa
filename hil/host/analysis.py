"""Step-response figures and the seed 000 style plots (Fig. 7-10) from logged signals.

    m = step_metrics(t, position, target=1.0, start=0.0, t_step=0.1)
    m.rise_time, m.overshoot, m.settling_time, m.max_error, m.final_error

Definitions (step of size S = target - start applied at t_step):

* rise time: from the first crossing of start + 10 % S to the first crossing of start + 90 % S;
* overshoot: the largest excursion beyond the target, in % of |S| (0 if none);
* settling time: from t_step until the error stays inside ±2 % of |S| to the end of the record
  (``inf`` if it never does);
* maximum error: the largest |target - position| after the transient: from the first crossing
  of the target (the overshoot and the tail, which Fig. 8 and 10 show), or, for a response that
  never crosses it, from its closest approach (so it is then the drift after it); before that the
  error of a step is the step itself;
* final error: |target - position| at the last sample.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SETTLING_BAND = 0.02


@dataclass(frozen=True)
class StepMetrics:
    rise_time: float  # s
    overshoot: float  # % of the step
    settling_time: float  # s (inf: never settles inside the band)
    max_error: float  # joint unit: the largest |error| after the first crossing of the target (or closest approach)
    final_error: float  # joint unit
    rms_error: float  # joint unit, over the record after the step

    @property
    def settled(self) -> bool:
        return math.isfinite(self.settling_time)


def step_metrics(t: np.ndarray, position: np.ndarray, target: float, start: float, t_step: float,
                 band: float = SETTLING_BAND) -> StepMetrics:
    t = np.asarray(t, dtype=float)
    y = np.asarray(position, dtype=float)
    after = t >= t_step
    ta, ya = t[after], y[after]
    size = target - start
    if ta.size == 0 or size == 0:
        raise ValueError("no samples after the step, or a step of size 0")
    frac = (ya - start) / size  # 0 -> 1
    i10 = np.argmax(frac >= 0.1) if np.any(frac >= 0.1) else None
    i90 = np.argmax(frac >= 0.9) if np.any(frac >= 0.9) else None
    rise = float(ta[i90] - ta[i10]) if i10 is not None and i90 is not None else math.inf
    overshoot = max(0.0, float(np.max(frac) - 1.0) * 100.0)
    err = np.abs(target - ya)
    outside = np.nonzero(err > band * abs(size))[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == ya.size - 1:
        settling = math.inf
    else:
        settling = float(ta[outside[-1] + 1] - t_step)
    crossed = np.nonzero(frac >= 1.0)[0]
    risen = err[crossed[0]:] if crossed.size else err[int(np.argmin(err)):]
    return StepMetrics(rise, overshoot, settling, float(np.max(risen)), float(err[-1]),
                       float(np.sqrt(np.mean(err**2))))


def error_scale(runs: Mapping[str, Mapping[str, np.ndarray]], joint: int, t_step: float) -> float:
    """The half-height of an error figure: 1.3 x the largest |error| of any run after its transient (from
    the error's first zero crossing after its peak, the step, as :func:`step_metrics`'s max error)."""
    top = 0.0
    for cols in runs.values():
        err = np.asarray(cols[f"error{joint}"], dtype=float)[np.asarray(cols["t"]) >= t_step]
        if err.size == 0:
            continue
        peak = int(np.argmax(np.abs(err)))  # the step itself
        tail = err[peak:]
        crossed = np.nonzero(tail * np.sign(tail[0]) <= 0.0)[0]
        risen = tail[crossed[0]:] if crossed.size else tail[int(np.argmin(np.abs(tail))):]
        top = max(top, float(np.max(np.abs(risen))))
    return 1.3 * top


def metrics_table(results: Mapping[str, Mapping[int, StepMetrics]], unit: str = "rad") -> list[list[str]]:
    """Rows (header first) of controller, joint, rise, overshoot, settling, max and final error."""
    rows = [["controller", "joint", "rise time [s]", "overshoot [%]", "settling time (2 %) [s]",
             f"max error [{unit}]", f"final error [{unit}]", f"rms error [{unit}]"]]
    for controller, per_joint in results.items():
        for joint, m in sorted(per_joint.items()):
            rows.append([controller, str(joint), f"{m.rise_time:.3f}", f"{m.overshoot:.2f}",
                         "never" if not m.settled else f"{m.settling_time:.3f}", f"{m.max_error:.4f}",
                         f"{m.final_error:.5f}", f"{m.rms_error:.4f}"])
    return rows


def markdown_table(rows: Sequence[Sequence[str]]) -> str:
    head, *body = rows
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def plot_step_figures(runs: Mapping[str, Mapping[str, np.ndarray]], joints: Sequence[int], out_dir: Path,
                      t_step: float, payload: float, prefix: str = "fig") -> list[Path]:
    """Seed 000 Fig. 7-10: position tracking and position error of each link, both controllers.

    ``runs`` maps a controller label to logged columns (``t``, ``setpointN``, ``positionN``,
    ``errorN``). Writes one PNG per (link, kind), numbered 7, 8 (link 1), 9, 10 (link 2), ...
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    number = 7
    styles = {0: ("tab:blue", "-"), 1: ("tab:red", "--"), 2: ("tab:green", "-.")}
    for joint in joints:
        for kind in ("tracking", "error"):
            fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
            first = next(iter(runs.values()))
            t0 = first["t"] - t_step
            if kind == "tracking":
                ax.plot(t0, first[f"setpoint{joint}"], color="black", lw=1.0, label="reference")
            for i, (label, cols) in enumerate(runs.items()):
                color, ls = styles[i % len(styles)]
                series = cols[f"position{joint}"] if kind == "tracking" else cols[f"error{joint}"]
                ax.plot(cols["t"] - t_step, series, color=color, ls=ls, lw=1.3, label=label)
            ax.set_xlabel("time after the step [s]")
            if kind == "tracking":
                ax.set_ylabel(f"link {joint} position [rad]")
                ax.set_title(f"Fig. {number}  Position tracking of link {joint}, 1 rad step, payload {payload:g} kg",
                             fontsize=9)
            else:
                ax.set_ylabel(f"link {joint} position error [rad]")
                ax.axhline(0.0, color="grey", lw=0.6)
                title = f"Fig. {number}  Position error of link {joint}, 1 rad step, payload {payload:g} kg"
                if (scale := error_scale(runs, joint, t_step)) > 0:
                    # scaled to the error after the transient (the step's 1 rad runs off the top), so the
                    # controllers' millirad differences show
                    ax.set_ylim(-scale, scale)
                    title += "\n(scaled to the error after the first crossing; the step itself runs off the top)"
                ax.set_title(title, fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = out_dir / f"{prefix}{number}-link{joint}-{kind}.png"
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
            number += 1
    return paths
