"""Plots and a Markdown summary of a campaign's table (matplotlib, PNG).

    paths = write_report(campaign, table.rows(), out_dir)     # out_dir/report.md and out_dir/plots/*.png

For every metric and every swept parameter, one figure: the metric against the parameter, one
series per controller when the controller is swept with other parameters (else one), each point the mean over the runs
that share that value, the bar from their minimum to their maximum. A parameter with text values
(friction reading, trajectory) is drawn as categories. Adaptive runs that left estimate histories
(``runs/RUN_ID/estimates.npz``) get a figure of their inertial estimates against the true values.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign.run import STATUS_OK
from hil.campaign.spec import Campaign

GROUP = "controller"
ESTIMATE_PLOTTED = ("a1", "a2", "a3", "j2")


def _num(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def metric_figures(campaign: Campaign, rows: list[dict[str, str]], out: Path) -> list[Path]:
    plt = _plt()
    ok = [r for r in rows if r["status"] == STATUS_OK]
    swept_group = GROUP if GROUP in campaign.swept else None
    paths: list[Path] = []
    for param in campaign.swept:
        if param == swept_group and len(campaign.swept) > 1:
            continue  # the series of every other figure
        group = None if param == swept_group else swept_group
        values = sorted({r[param] for r in ok}, key=lambda v: (math.isnan(_num(v)), _num(v), v))
        categorical = any(math.isnan(_num(v)) for v in values)
        for metric in campaign.metrics:
            series: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
            for r in ok:
                y = _num(r[metric])
                if math.isfinite(y):
                    series[r[group] if group else metric][r[param]].append(y)
            if not series:
                continue
            fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=110)
            for i, (label, points) in enumerate(sorted(series.items())):
                xs = [v for v in values if v in points]
                x = np.array([values.index(v) for v in xs] if categorical else [_num(v) for v in xs], dtype=float)
                if categorical:
                    x = x + (i - 0.5 * (len(series) - 1)) * 0.08
                mean = np.array([np.mean(points[v]) for v in xs])
                lo = mean - np.array([np.min(points[v]) for v in xs])
                hi = np.array([np.max(points[v]) for v in xs]) - mean
                ax.errorbar(x, mean, yerr=[lo, hi], marker="o", capsize=3, lw=1.2, label=label,
                            ls="none" if categorical else "-")
            if categorical:
                ax.set_xticks(range(len(values)), values)
            ax.set_xlabel(param)
            ax.set_ylabel(metric)
            ax.set_title(f"{campaign.name}: {metric} vs {param}", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = out / f"{_slug(metric)}-vs-{_slug(param)}.png"
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
    return paths


def estimate_figures(rows: list[dict[str, str]], out_dir: Path, out: Path, limit: int = 4) -> list[Path]:
    plt = _plt()
    paths: list[Path] = []
    for r in rows:
        source = out_dir / "runs" / r["run_id"] / "estimates.npz"
        if r["status"] != STATUS_OK or not source.exists() or len(paths) >= limit:
            continue
        data = np.load(source)
        fig, axes = plt.subplots(len(ESTIMATE_PLOTTED), 1, figsize=(6.0, 7.0), dpi=110, sharex=True)
        for ax, name in zip(axes, ESTIMATE_PLOTTED, strict=True):
            ax.plot(data["t"], data[f"{name}_hat"], lw=1.2, label=f"{name}^")
            ax.axhline(float(data[f"{name}_true"]), color="black", ls="--", lw=0.8, label="plant")
            ax.set_ylabel(name)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="best")
        axes[-1].set_xlabel("time after the start of the trajectory [s]")
        label = ", ".join(f"{k}={r[k]}" for k in ("trajectory", "payload", "inertia_mismatch", "adaptation")
                          if k in r)
        axes[0].set_title(f"adaptive estimates, {label}", fontsize=8)
        fig.tight_layout()
        path = out / f"estimates-{r['run_id']}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text).strip("_")


def summary(campaign: Campaign, rows: list[dict[str, str]], figures: list[Path], out_dir: Path) -> str:
    ok = [r for r in rows if r["status"] == STATUS_OK]
    failed = [r for r in rows if r["status"] != STATUS_OK]
    wall = [_num(r["wall_s"]) for r in ok if math.isfinite(_num(r["wall_s"]))]
    lines = [f"# Campaign {campaign.name}", "",
             f"{len(rows)} of {len(campaign.runs)} runs in the table ({len(ok)} ok, {len(failed)} failed); "
             f"base system {campaign.system_spec}; swept: {', '.join(campaign.swept) or 'nothing'}.",
             f"Wall time per run: mean {np.mean(wall):.1f} s, total {sum(wall):.0f} s{_start_up(ok)}." if wall else "",
             _code_versions(ok), ""]
    keys = [k for k in campaign.swept]
    head = ["run", *keys, *campaign.metrics]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    for r in sorted(ok, key=lambda r: int(r["index"])):
        cells = [r["run_id"][:8], *(r[k] for k in keys), *(_fmt(r[m]) for m in campaign.metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"* {r['run_id']} ({', '.join(f'{k}={r[k]}' for k in keys)}): {r['error'][:300]}" for r in failed]
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{p.stem}]({p.relative_to(out_dir).as_posix()})" for p in figures]
    return "\n".join(lines) + "\n"


def _code_versions(ok: list[dict[str, str]]) -> str:
    """A warning when the runs ran different code (their results and CAN-log hashes need not agree)."""
    codes = sorted({r.get("code_hash", "") for r in ok} - {""})
    if len(codes) <= 1:
        return f"Code hash {codes[0]} in every run." if codes else ""
    return f"**The runs ran {len(codes)} versions of the code** ({', '.join(codes)}): compare only rows of one."


def _start_up(ok: list[dict[str, str]]) -> str:
    """The mean start-up part (spawn to first sample), for a table that has it."""
    start = [_num(r.get("start_s", "")) for r in ok]
    start = [v for v in start if math.isfinite(v)]
    return f"; of it from spawning a run to its first sample: mean {np.mean(start):.1f} s" if start else ""


def _fmt(text: str) -> str:
    v = _num(text)
    return "" if not math.isfinite(v) and text == "" else f"{v:.4g}" if math.isfinite(v) else text


def write_report(campaign: Campaign, rows: list[dict[str, str]], out_dir: Path) -> list[Path]:
    plots = out_dir / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    figures = metric_figures(campaign, rows, plots) + estimate_figures(rows, out_dir, plots)
    report = out_dir / "report.md"
    report.write_text(summary(campaign, rows, figures, out_dir))
    return [report, *figures]
