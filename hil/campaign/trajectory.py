"""The persistently exciting trajectory, and the adaptive law's estimates replayed from a run's log.

    traj = multisine(start={1: 0.0, 2: 0.0}, amplitude=0.5, duration=20.0, period=0.001, seed=0)
    estimates = replay_estimates(params, columns, traj)      # NAME -> estimate per logged row

**Persistent excitation.** Each of joints 1 and 2 follows a sum of four sines (0.9, 1.7, 2.6 and 3.7
rad/s, phases drawn from ``seed``), scaled so that its peak is about ``amplitude`` rad, around a centre
(joint 2 at 1.2 rad, :data:`CENTRE`) it reaches during a fade-in over the first second (so it starts
at rest from the start pose). Four frequencies per joint excite the
eight parameters of the law (two per frequency).

**Estimates.** The card keeps the estimates in its firmware model; the global memory has no field
for them. A run's estimates are therefore *replayed*: the same firmware model (the same code and
quantised parameters) is fed, sample by sample, the logged joint positions and velocities and the
setpoints the host wrote, and its estimates recorded. The replay is not the card's own sample
stream (the host logs at (k + 1/2) T what the cards computed at k T), so it is the law's estimate for
the logged motion, not a copy of the card's memory.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping

import numpy as np

from firmware_models.adaptive import ALL_ESTIMATES, AdaptiveComputedTorqueModel
from firmware_models.base import SampleInputs
from hil.host.trajectory import Trajectory

FREQUENCIES = ((0.9, 1.7, 2.6, 3.7), (1.1, 2.0, 3.0, 4.1))  # rad/s, joint 1 and joint 2 (none shared)
FADE_IN = 1.0  # s
#: rad: where each joint's multisine is centred (reached during the fade-in). Joint 2 away from 0, so that
#: cos q2 varies: near q2 = 0 the direction (2, -1, 1, -1) of (a1, a2, a3, j2) changes H by ~q2^2 only, and
#: the estimates would converge along it hours after the others (docs/campaigns.md).
CENTRE = {1: 0.0, 2: 1.2}


def multisine(start: Mapping[int, float], amplitude: float, duration: float, period: float,
              seed: int = 0) -> Trajectory:
    """Setpoints of joints 1 and 2 (those in ``start``) for ``duration`` s, as a host Trajectory."""
    axes = tuple(sorted(start))
    rng = random.Random(seed)
    n = max(2, round(duration / period) + 1)
    t = np.arange(n) * period
    fade = np.where(t < FADE_IN, 0.5 - 0.5 * np.cos(np.pi * np.minimum(t, FADE_IN) / FADE_IN), 1.0)
    dfade = np.where(t < FADE_IN, 0.5 * np.pi / FADE_IN * np.sin(np.pi * t / FADE_IN), 0.0)
    ddfade = np.where(t < FADE_IN, 0.5 * (np.pi / FADE_IN) ** 2 * np.cos(np.pi * t / FADE_IN), 0.0)
    pos = np.zeros((n, len(axes)))
    vel = np.zeros_like(pos)
    acc = np.zeros_like(pos)
    for i, axis in enumerate(axes):
        freqs = FREQUENCIES[(axis - 1) % len(FREQUENCIES)]
        phases = [rng.uniform(0.0, 2 * math.pi) for _ in freqs]
        s = sum(np.sin(w * t + p) for w, p in zip(freqs, phases, strict=True))
        ds = sum(w * np.cos(w * t + p) for w, p in zip(freqs, phases, strict=True))
        dds = sum(-w * w * np.sin(w * t + p) for w, p in zip(freqs, phases, strict=True))
        # the peak over a long window of four incommensurate sines is close to their count
        k = amplitude / len(freqs)
        c = CENTRE.get(axis, 0.0) - start[axis]
        pos[:, i] = start[axis] + fade * (c + k * s)
        vel[:, i] = dfade * (c + k * s) + fade * k * ds
        acc[:, i] = ddfade * (c + k * s) + 2 * dfade * k * ds + fade * k * dds
    return Trajectory(axes, period, pos, vel, acc, "multisine")


def replay_estimates(params: Mapping[str, float], columns: Mapping[str, np.ndarray], setpoint_velocity:
                     Mapping[int, np.ndarray], period: float) -> dict[str, np.ndarray]:
    """The adaptive law's estimates along the logged motion of joints 1 and 2 (see the module docstring).
    ``setpoint_velocity``: joint -> the setpoint velocity the host wrote with each logged row's setpoint."""
    model = AdaptiveComputedTorqueModel(dict(params), period)
    rows = len(columns["t"])
    out = {n: np.zeros(rows) for n in ALL_ESTIMATES}
    q = [np.asarray(columns[f"position{a}"], dtype=float) for a in (1, 2)]
    qd = [np.asarray(columns[f"velocity{a}"], dtype=float) for a in (1, 2)]
    r = [np.asarray(columns[f"setpoint{a}"], dtype=float) for a in (1, 2)]
    rd = [np.asarray(setpoint_velocity.get(a, np.zeros(rows)), dtype=float) for a in (1, 2)]
    prev = (0.0, 0.0)
    for k in range(rows):
        sv = (float(rd[0][k]), float(rd[1][k]))
        sa = (0.0, 0.0) if k == 0 else ((sv[0] - prev[0]) / period, (sv[1] - prev[1]) / period)
        prev = sv
        pos = (float(q[0][k]), float(q[1][k]))
        vel = (float(qd[0][k]), float(qd[1][k]))
        sp = (float(r[0][k]), float(r[1][k]))
        model.step(SampleInputs(k, period, sp[0], sv[0], sa[0], pos[0], vel[0], 1, pos, vel, sp, sv, sa))
        for n, v in model.state().items():
            out[n.removesuffix("_hat")][k] = v
    return out
