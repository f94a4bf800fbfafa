"""The demo's error figures are scaled to the error after the transient (issue 14: scaled 0-1 rad, the
0.0015 vs 0.046 rad difference between the controllers was invisible)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.host.analysis import error_scale, plot_step_figures


def step_run(overshoot: float, ripple: float, t_step: float = 0.2, sign: float = 1.0) -> dict[str, np.ndarray]:
    """A 1 rad step answered by a damped second-order response, then a small ripple."""
    t = np.arange(0.0, 2.0, 1e-3)
    after = np.clip(t - t_step, 0.0, None)
    zeta = 0.5 if overshoot else 1.0
    wn = 20.0
    wd = wn * np.sqrt(max(1e-9, 1 - zeta**2))
    response = 1 - np.exp(-zeta * wn * after) * (np.cos(wd * after) + zeta * wn / wd * np.sin(wd * after))
    response = np.where(t >= t_step, response, 0.0) + ripple * np.sin(40 * t) * (t > t_step + 0.5)
    setpoint = np.where(t >= t_step, sign, 0.0)
    return {"t": t, "setpoint2": setpoint, "position2": sign * response, "error2": setpoint - sign * response}


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_error_scale_is_the_error_after_the_first_crossing(sign: float) -> None:
    runs = {"PID": step_run(0.16, 0.046, sign=sign), "adaptive": step_run(0.16, 0.0015, sign=sign)}
    scale = error_scale(runs, 2, 0.2)
    after = {k: np.abs(v["error2"][v["t"] > 0.7]).max() for k, v in runs.items()}
    # the PID's ripple and its first overshoot set the scale; the 1 rad step does not
    assert 1.3 * after["PID"] <= scale < 0.5
    assert after["adaptive"] < scale / 10  # the two controllers' difference shows on that scale


def test_the_figures_are_drawn_with_that_scale(tmp_path: Path) -> None:
    runs = {"PID": step_run(0.16, 0.046), "adaptive": step_run(0.16, 0.0015)}
    paths = plot_step_figures(runs, [2], tmp_path, 0.2, 0.0)
    assert [p.name for p in paths] == ["fig7-link2-tracking.png", "fig8-link2-error.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
