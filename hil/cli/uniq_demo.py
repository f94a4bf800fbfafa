"""``hil demo uniq``: seed 002's experiments (§5-§7, Fig. 4-7) on the emulated UNIQ system, shoulder and elbow
(the two axes the paper could test, §6), every figure from the running processes (hil/cli/uniq_runs.py).

The runs (:data:`RUNS`; parameters and their reasons in docs/uniq.md, "The experiments"):

* ``current``: eq. 1 (Ki = 0) with the model's feedforward under current control (§5.1, §5.3);
* ``voltage``: eq. 2 (Kp only) under voltage control with the card routine as delivered (§5.2, §6, §7.3);
* ``fixed``: the same with the fixed regeneration routine;
* ``gain20``: ``voltage`` with the elbow's Kp x 20 (§6);
* ``fig4`` / ``whatif``: the elbow under a constant current-control torque, the amp segment's frames kept:
  the card's 8 kHz readings against the true mean current; again with 2x inductance and 5x PWM frequency;
* ``pwm24``: maximum torque at zero velocity under voltage control: the count the card commands (§7.2);
* ``sine_current`` / ``sine_voltage``: a sinusoidal path of the elbow about the horizontal (§6's sinusoidal
  paths), its amplitude ramped in and out over a whole period (the lead-in the pretest accepts), under
  current control (as ``current``) and voltage control (as ``voltage``: the routine as delivered).

Each tracking run moves the elbow up 1.2 rad, down, and up again (cycloidal legs of 1.6 s under the system
file's limits, pre-tested), the shoulder held horizontal, 15 kg at the wrist.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from hil.cli.uniq_runs import Experiment, Result, run

SHOULDER, ELBOW = 2, 3
START = (0.0, 0.0, -0.6)  # rad: shoulder horizontal, elbow 0.6 rad below it
MOVE = ["--path", "joint-line", "--goal", "0,0,0.6", "--delay", "0.2", "--legs", "3", "--limits", "1.5,5,50"]
DURATION = 5.2  # s: 0.2 s at rest, three legs of 1.6 s
CURRENT_GAINS = ["--kp", "2000,2000", "--kd", "200,200"]
VOLTAGE_KP = (4000.0, 300.0)  # shoulder, elbow (N*m/rad)
MOVING = 0.2  # rad/s: a dropout is a run of count-0 samples while the velocity command is at least this
FIG4_TORQUE = 100.0  # N*m on the hanging elbow: it swings up, the duty crosses mid-range
SINE_START = (0.0, 0.0, 0.0)  # rad: shoulder and forearm horizontal (the elbow's largest gravity torque)
SINE = ["--path", "joint-sine", "--amplitude", "0,0,0.2", "--frequency", "0.75", "--move-duration", "1.3",
        "--lead-in", "1", "--delay", "0.2", "--limits", "1.5,5,50"]  # 0.94 rad/s, 4.9 rad/s^2 at the peaks
SINE_DURATION = 4.2  # s: 0.2 s at rest, a period (1.33 s) in, one at full amplitude, one out


def _kp(scale: float = 1.0) -> list[str]:
    return ["--kp", f"{VOLTAGE_KP[0]!r},{VOLTAGE_KP[1] * scale!r}"]


def runs() -> dict[str, Experiment]:
    from hil.memory import DriveMode
    from hil.uniq.params import TORQUE_LSB

    track = Experiment("current", (SHOULDER, ELBOW), START, ["--mode", "current", *MOVE, *CURRENT_GAINS],
                       DURATION)
    volt = replace(track, name="voltage", vme=["--mode", "voltage", *MOVE, *_kp()])
    fig4 = Experiment("fig4", (ELBOW,), (0.0, -math.pi / 2, 0.0), None, 0.1, listen_amp=True,
                      dpram={ELBOW: {"torque_command": round(FIG4_TORQUE / TORQUE_LSB),
                                     "drive_mode": DriveMode.CURRENT}})
    return {
        "current": track,
        "voltage": volt,
        "fixed": replace(volt, name="fixed", routine="fixed"),
        "gain20": replace(volt, name="gain20", vme=["--mode", "voltage", *MOVE, *_kp(20.0)]),
        "fig4": fig4,
        "whatif": replace(fig4, name="whatif", card_params=["inductance=158e-6", "pwm_frequency=78125"]),
        "pwm24": replace(fig4, name="pwm24", duration=0.01, dpram={ELBOW: {
            "torque_command": round(400.0 / TORQUE_LSB), "drive_mode": DriveMode.VOLTAGE,
            "velocity_command": 0}}),
        "sine_current": replace(track, name="sine_current", start=SINE_START, duration=SINE_DURATION,
                                vme=["--mode", "current", *SINE, *CURRENT_GAINS]),
        "sine_voltage": replace(volt, name="sine_voltage", start=SINE_START, duration=SINE_DURATION,
                                vme=["--mode", "voltage", *SINE, *_kp()]),
    }


RUNS = tuple(runs())


# -- analysis ---------------------------------------------------------------------------------------------
def tracking(mat: Path, joint: int = 1) -> dict[str, Any]:
    """Max |error| of driven joint ``joint`` (0 shoulder, 1 elbow) and its dropouts (the count of the
    sensor structure at k ms, against the torque command the card ran it on, written at (k-1) ms)."""
    import numpy as np
    from scipy.io import loadmat

    d = loadmat(mat)
    err = d["qd"][:, joint] - d["q"][:, joint]
    pwm, tau, wd = d["pwm"][1:, joint], d["tau"][:-1, joint], d["wd"][1:, joint]
    drop = (np.abs(wd) >= MOVING) & (pwm == 0)
    events = int(drop[0]) + int(np.sum(drop[1:] & ~drop[:-1]))
    neg = float(np.mean(tau[drop] < 0)) if drop.any() else 0.0
    return {"max_error_rad": float(np.max(np.abs(err))), "dropouts": events, "dropout_samples": int(drop.sum()),
            "negative_fraction": neg, "t": d["t"].ravel(), "q": d["q"][:, joint], "qd": d["qd"][:, joint],
            "err": err, "pwm": d["pwm"][:, joint], "tau": d["tau"][:, joint]}


def current_readings(res: Result, axis: int = ELBOW) -> dict[str, Any]:
    """Fig. 4 from the amp segment: the card's reading at each sample against the true mean current over
    that sample (carried by the next sensed frame), second half of the run; the duty it commanded."""
    from hil.uniq.link import parse_command, parse_sensed

    sensed, counts = [], []
    for msg in res.amp_frames:
        if (s := parse_sensed(msg, axis)) is not None:
            sensed.append(s)
        elif (c := parse_command(msg, axis)) is not None:
            counts.append(c[0])
    half = len(sensed) // 2
    reading = [a.current for a in sensed[half:-1]]
    true = [b.mean_current for b in sensed[half + 1:]]
    errors = [r - t for r, t in zip(reading, true, strict=True)]
    rms = math.sqrt(sum(e * e for e in errors) / max(1, len(errors)))
    return {"rms_error_A": rms, "reading": reading, "true": true, "duty": sum(counts[half:]) / max(1, len(
        counts[half:])) / 255.0, "max_error_A": max(abs(e) for e in errors) if errors else 0.0}


def ripple_pp(duty: float, inductance: float = 79e-6, frequency: float = 15625.0) -> float:
    """The pair's sawtooth at ``duty``: D (1 - D) V / (f 2L), the true current's peak to peak."""
    from hil.amplifier import BusParams

    return duty * (1 - duty) * BusParams().supply_voltage / frequency / (2 * inductance)


def first_count(res: Result, axis: int = ELBOW) -> int:
    from hil.uniq.link import parse_command

    for msg in res.amp_frames:
        if (c := parse_command(msg, axis)) is not None:
            return int(c[0])
    raise ValueError("no command from the card")


# -- the demo ---------------------------------------------------------------------------------------------
PAPER = {"fig5_current_max_error_rad": 0.0104, "fig6_voltage_max_error_rad": 0.0424, "gain20_max_error_rad": 0.0234,
         "pwm_count_max_torque_zero_velocity": 24, "whatif_ripple_ratio_2L_5f": 0.1, "fig4_true_ripple_pp_A": 16.0}


def run_all(out: Path, only: tuple[str, ...] = RUNS) -> dict[str, Any]:
    from hil.amplifier import MotorParams

    out.mkdir(parents=True, exist_ok=True)
    exps = runs()
    got: dict[str, Result] = {}
    for key in only:
        print(f"uniq demo: {key} ({exps[key].duration:g} s of bus time)", flush=True)
        got[key] = run(exps[key], out / "runs")
    results: dict[str, Any] = {}
    tr: dict[str, dict[str, Any]] = {}
    for k in ("current", "voltage", "fixed", "gain20", "sine_current", "sine_voltage"):
        if k in got and (mat := got[k].mat) is not None:
            tr[k] = tracking(mat)
    if "fig4" in got:
        f4 = current_readings(got["fig4"])
        results["fig4_true_ripple_pp_A"] = ripple_pp(f4["duty"], MotorParams().inductance)
        results["fig4_sampled_rms_error_A"] = f4["rms_error_A"]
        results["fig4_duty"] = f4["duty"]
        if "whatif" in got:
            wi = current_readings(got["whatif"])
            results["whatif_ripple_ratio_2L_5f"] = wi["rms_error_A"] / f4["rms_error_A"]
    if "current" in tr:
        results["fig5_current_max_error_rad"] = tr["current"]["max_error_rad"]
    if "voltage" in tr:
        v = tr["voltage"]
        results["fig6_voltage_max_error_rad"] = v["max_error_rad"]
        results["fig7_dropouts_buggy"] = v["dropouts"]
        results["fig7_dropouts_with_negative_torque_fraction"] = v["negative_fraction"]
    if "fixed" in tr:
        results["fig7_dropouts_fixed"] = tr["fixed"]["dropouts"]
        results["fixed_voltage_max_error_rad"] = tr["fixed"]["max_error_rad"]
    if "gain20" in tr:
        results["gain20_max_error_rad"] = tr["gain20"]["max_error_rad"]
        results["gain20_dropouts"] = tr["gain20"]["dropouts"]
    if "sine_current" in tr:
        results["sine_current_max_error_rad"] = tr["sine_current"]["max_error_rad"]
    if "sine_voltage" in tr:
        results["sine_voltage_max_error_rad"] = tr["sine_voltage"]["max_error_rad"]
        results["sine_voltage_dropouts"] = tr["sine_voltage"]["dropouts"]
    if "pwm24" in got:
        results["pwm_count_max_torque_zero_velocity"] = first_count(got["pwm24"])
    (out / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    write_table(out / "results.md", results)
    plots(out, tr, current_readings(got["fig4"]) if "fig4" in got else None)
    return results


def write_table(path: Path, r: dict[str, Any]) -> None:
    rows = [("fig4_true_ripple_pp_A", "true current ripple, peak to peak (A)", "up to 16 (one phase, 50 %)"),
            ("fig4_sampled_rms_error_A", "8 kHz reading - true mean, rms (A)", "'false profile' (Fig. 4)"),
            ("fig5_current_max_error_rad", "elbow max error, current control (rad)", "0.0104"),
            ("fig6_voltage_max_error_rad", "elbow max error, voltage control (rad)", "0.0424"),
            ("fig7_dropouts_buggy", "dropouts, routine as delivered", "occasional (Fig. 7)"),
            ("fig7_dropouts_with_negative_torque_fraction", "of them with a negative torque command",
             "'whenever' (all)"),
            ("fig7_dropouts_fixed", "dropouts, fixed routine", "(proposed fix)"),
            ("fixed_voltage_max_error_rad", "elbow max error, voltage, fixed routine (rad)", "'much smaller'"),
            ("gain20_max_error_rad", "elbow max error, voltage, Kp x 20 (rad)", "0.0234"),
            ("gain20_dropouts", "dropouts, Kp x 20", "'increases'"),
            ("pwm_count_max_torque_zero_velocity", "PWM count, max torque at zero velocity", "about 24"),
            ("whatif_ripple_ratio_2L_5f", "ripple with 2x L and 5x PWM frequency / today's", "one-tenth"),
            ("sine_current_max_error_rad", "elbow max error, sine with lead-in, current control (rad)",
             "(sinusoidal paths, §6: not given)"),
            ("sine_voltage_max_error_rad", "elbow max error, sine with lead-in, voltage control (rad)", "(not given)"),
            ("sine_voltage_dropouts", "dropouts, sine, voltage control", "(not given)")]
    lines = ["| key | finding | paper | here |", "| --- | --- | --- | --- |"]
    for key, what, paper in rows:
        v = r.get(key)
        text = "not run" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append(f"| `{key}` | {what} | {paper} | {text} |")
    path.write_text("\n".join(lines) + "\n")


def plots(out: Path, tr: dict[str, dict[str, Any]], f4: dict[str, Any] | None) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("uniq demo: matplotlib not installed: data and table only", flush=True)
        return
    if f4 is not None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        t = [k * 0.125 for k in range(len(f4["reading"]))]
        ax.plot(t, f4["reading"], ".-", lw=0.6, ms=2, label="card's 8 kHz reading")
        ax.plot(t, f4["true"], lw=1.0, label="true mean current over the sample")
        ax.set(xlabel="ms (second half of the run)", ylabel="A", title="Fig. 4: elbow current under current control")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "fig4_current_readings.png", dpi=110)
        plt.close(fig)
    for key, title, name in (("current", "Fig. 5: elbow tracking, current control", "fig5_current_tracking.png"),
                             ("voltage", "Fig. 6: elbow tracking, voltage control", "fig6_voltage_tracking.png"),
                             ("sine_current", "Elbow sine (lead-in), current control", "sine_current_tracking.png"),
                             ("sine_voltage", "Elbow sine (lead-in), voltage control", "sine_voltage_tracking.png")):
        if key not in tr:
            continue
        d = tr[key]
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        a1.plot(d["t"], d["qd"], label="desired")
        a1.plot(d["t"], d["q"], "--", label="actual")
        a1.set(ylabel="rad", title=title)
        a1.legend()
        a2.plot(d["t"], d["err"])
        a2.set(xlabel="s", ylabel="error (rad)")
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
    keys = [k for k in ("voltage", "gain20", "fixed") if k in tr]
    if keys:
        fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.6 * len(keys)), sharex=True, squeeze=False)
        for ax, key in zip(axes[:, 0], keys, strict=True):
            d = tr[key]
            ax.plot(d["t"], d["pwm"], lw=0.7, label="PWM count")
            ax2 = ax.twinx()
            ax2.plot(d["t"], d["tau"], "r", lw=0.6, label="torque command")
            ax2.axhline(0.0, color="r", lw=0.3)
            ax.set(ylabel="count", title=f"Fig. 7: PWM under voltage control ({key}: {d['dropouts']} dropouts)")
            ax2.set_ylabel("N*m")
        axes[-1, 0].set_xlabel("s")
        fig.tight_layout()
        fig.savefig(out / "fig7_pwm_dropouts.png", dpi=110)
        plt.close(fig)
