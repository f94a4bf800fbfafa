"""One campaign run: its own system (own names, own run directory) in a child process of its own.

    row = run_isolated(spec, out_dir)       # a dict: parameters, metrics, CAN-log hash, wall time, status

:func:`run_isolated` is what an engine's worker calls (a local pool process or a Dask worker thread):
it starts ``python -m hil.campaign.run OUT_DIR`` in a new session with ``HIL_RUN_DIR`` set to a fresh
directory, hands it the :class:`RunSpec` on stdin and reads its row from stdout. The child starts
the system (:meth:`hil.host.Host.up`, lock-step), downloads each axis's firmware, servos on, holds
the start pose ``settle`` s, then logs every sample of the trajectory (the §5 step or the multisine)
while the faults are injected at their times; then it stops every process and computes the metrics.
A run that raises, or outlives its timeout (its whole process group is killed), gives a row with
``status = "failed"`` and the error; the campaign goes on. A failed run's node logs are kept in
``OUT_DIR/runs/RUN_ID/``. With ``keep_logs`` the run's CAN log and its logged signals (``signals.mat``
and ``.csv``, :meth:`hil.host.logger.SignalLogger.save`) stay there too.

**The start-up overhead** ``start_s`` is the wall time from spawning the child to its first logged
sample (CLOCK_MONOTONIC, one clock for every process of the machine): imports, the system's
processes, downloads, servo on and the settle time; ``wall_s`` - ``start_s`` is the run itself and
its metrics.

**The CAN-log hash** is SHA-256 over the recorded log (python-can ``.log``) with each line's channel
column (the run's own bus name, which differs between engines and attempts) left out: two runs of
the same parameters give the same hash whatever they were called, with the same code. **The code
hash** is SHA-256 over the source of the packages a run's processes import (hil, firmware_models),
read as the run starts: rows with different code hashes ran different code (a campaign in a working
tree that others edit), and their CAN-log hashes need not agree.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from hil.bus.client import control
from hil.campaign.metrics import RunRecord, compute
from hil.campaign.params import Experiment, configure
from hil.campaign.spec import RunSpec, canonical
from hil.campaign.trajectory import multisine, replay_estimates
from hil.errors import HilError
from hil.host.logger import SignalLogger
from hil.host.session import Host
from hil.host.system import System, load_system
from hil.rundir import ENV_VAR, scratch_run_dir

STATUS_OK = "ok"
STATUS_FAILED = "failed"
RESULT_MARK = "CAMPAIGN-RESULT "  # the child's one result line on stdout
ESTIMATE_DECIMATION = 10  # the saved estimate histories keep every 10th row
CODE_PACKAGES = ("hil", "firmware_models")  # what a run's processes import: the code the code hash covers


def can_log_hash(path: Path) -> tuple[str, int]:
    """SHA-256 of the log without its channel column, and the frame count (see the module docstring)."""
    digest = hashlib.sha256()
    frames = 0
    with open(path, "rb") as f:
        for line in f:
            parts = line.split(b" ", 2)
            digest.update(parts[0] + b" " + parts[2] if len(parts) == 3 else line)
            frames += 1
    return digest.hexdigest(), frames


def code_hash() -> str:
    """SHA-256 over the Python source of CODE_PACKAGES (relative path and text of each file), 16 hex digits."""
    import importlib

    digest = hashlib.sha256()
    for package in CODE_PACKAGES:
        root = Path(importlib.import_module(package).__file__ or "").parent
        for path in sorted(root.rglob("*.py")):
            digest.update(path.relative_to(root.parent).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def system_name(spec: RunSpec) -> str:
    return f"c{spec.run_id[:12]}-{os.getpid()}"


def _inject_hook(system: System, faults: list[dict[str, Any]], t0: float) -> Any:
    """A host hook that arms each fault on the bus at its instant (bus time t0 + at)."""
    pending = sorted(faults, key=lambda f: float(f["at"]))

    def hook(host: Host) -> None:
        while pending and host.instant >= t0 + float(pending[0]["at"]) - 1e-9:
            fault = pending.pop(0)
            arguments: dict[str, Any] = {"action": fault["kind"], "count": int(fault.get("count", 1)),
                                         "delay": float(fault.get("delay", 0.0)), "sender": fault.get("sender")}
            if "id" in fault:
                arguments["can_id"] = int(fault["id"])
                arguments["can_mask"] = int(fault.get("mask", 0x1FFFFFFF))
            with control(system.bus.name) as bus:
                reply = bus.request("inject", **arguments)
            if not reply.get("ok"):
                raise HilError(f"fault {canonical(fault)}: {reply.get('error', 'refused by the bus')}")
    return hook


def execute(spec: RunSpec, out_dir: Path) -> dict[str, Any]:
    """The run itself, in this process (the child): returns the row's measured part."""
    wall0 = time.monotonic()
    code = code_hash()
    base = load_system(spec.system_spec).renamed(system_name(spec))
    system, exp = configure(base, spec.params)
    run_out = out_dir / "runs" / spec.run_id
    run_out.mkdir(parents=True, exist_ok=True)
    can_log = run_out / "can.log"
    axes = [ax.axis for ax in system.axes]
    joints: list[int] = [a for a in (1, 2) if a in axes]
    traj = None
    with Host.up(system, record=can_log, download=False) as host:
        for axis, (model, params) in sorted(exp.firmware.items()):
            host.download(axis, model, params)
        host.servo_on()
        host.run(exp.settle)
        start = {a: host.setpoint(a) for a in joints}
        host.start_log(SignalLogger.default_signals(axes))
        host.tick()  # one sample at the old setpoint: the trajectory starts at this instant
        t_start = host.instant
        first_sample_at = time.monotonic()
        if exp.faults:
            host.add_hook(_inject_hook(system, exp.faults, t_start))
        targets: dict[int, tuple[float, float]] = {}
        if exp.trajectory == "step":
            targets = {a: (start[a], start[a] + exp.step) for a in joints}
            host.step({a: t for a, (_, t) in targets.items()}, exp.duration)
        else:
            traj = multisine(start, exp.pe_amplitude, exp.duration, system.sample_period, exp.seed)
            host.play(traj)
        logger = host.stop_log()
        emulated = host.instant
        emcys = sum(len(w.emcys) for w in host.nodes.values())
    cols = logger.columns()
    record = RunRecord(cols, t_start, targets, emcy_count=emcys, true_estimates=exp.true_estimates)
    if exp.controller == "adaptive" and 1 in exp.firmware and exp.firmware[1][0] == "adaptive_ct":
        record.estimates = _estimates(exp, cols, traj, system.sample_period)
        arrays: dict[str, Any] = {"t": cols["t"][::ESTIMATE_DECIMATION] - t_start}
        arrays.update({f"{n}_hat": v[::ESTIMATE_DECIMATION] for n, v in record.estimates.items()})
        arrays.update({f"{n}_true": np.array(v) for n, v in exp.true_estimates.items()})
        np.savez_compressed(run_out / "estimates.npz", **arrays)
    if spec.keep_logs:
        logger.save(run_out / "signals.mat")
    digest, frames = can_log_hash(can_log)
    if not spec.keep_logs:
        can_log.unlink()
    with contextlib.suppress(OSError):
        run_out.rmdir()  # nothing kept for this run
    return {"metrics": compute(spec.metrics, record), "can_hash": digest, "can_frames": frames, "code_hash": code,
            "emulated_s": emulated - t_start, "first_sample_at": first_sample_at, "wall_s": time.monotonic() - wall0}


def _estimates(exp: Experiment, cols: dict[str, np.ndarray], traj: Any, period: float) -> dict[str, np.ndarray]:
    rows = len(cols["t"])
    velocity: dict[int, np.ndarray] = {}
    if traj is not None:  # row j holds the setpoint the host wrote before instant j: sample j - 1
        for i, axis in enumerate(traj.axes):
            v = np.zeros(rows)
            n = min(rows - 1, traj.samples)
            v[1:n + 1] = traj.velocities[:n, i]
            velocity[axis] = v
    return replay_estimates(exp.firmware[1][1], cols, velocity, period)


# ----------------------------------------------------------------------------------------------- isolation


def row_for(spec: RunSpec, result: dict[str, Any] | None, error: str | None, wall: float) -> dict[str, Any]:
    """The table row of a run: id, parameters, status, error, metrics, hash, times."""
    row: dict[str, Any] = {"run_id": spec.run_id, "index": spec.index}
    for k, v in spec.params.items():
        row[k] = v if isinstance(v, int | float | str | bool) else canonical(v)
    row["status"] = STATUS_OK if error is None else STATUS_FAILED
    row["error"] = error or ""
    metrics = (result or {}).get("metrics", {})
    for m in spec.metrics:
        value = metrics.get(m, math.nan)
        row[m] = math.nan if value is None else float(value)
    row["can_hash"] = (result or {}).get("can_hash", "")
    row["can_frames"] = int((result or {}).get("can_frames", 0))
    row["code_hash"] = str((result or {}).get("code_hash", ""))
    row["emulated_s"] = float((result or {}).get("emulated_s", math.nan))
    row["start_s"] = float((result or {}).get("start_s", math.nan))
    row["wall_s"] = wall
    return row


def _start(out: Path, own: Path) -> subprocess.Popen[bytes]:
    """The run's child process. In a process's main thread (a local pool worker) Ctrl-C is held back
    while it starts, so it arrives once ``proc`` exists and the caller's cleanup can stop the child."""
    argv = [sys.executable, "-m", "hil.campaign.run", str(out)]
    options: dict[str, Any] = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE, "stderr": subprocess.PIPE,
                               "env": {**os.environ, ENV_VAR: str(own)}, "start_new_session": True}
    if threading.current_thread() is not threading.main_thread():
        return subprocess.Popen(argv, **options)  # signals go to the main thread: nothing to hold back
    blocked = {signal.SIGINT}
    signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
        return subprocess.Popen(argv, preexec_fn=lambda: signal.pthread_sigmask(signal.SIG_UNBLOCK, blocked),
                                **options)
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, blocked)


def _kill_session(proc: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)


def run_isolated(spec: RunSpec, out_dir: str | Path) -> dict[str, Any]:
    """Run ``spec`` in a child process and return its row (never raises for the run's own failure)."""
    out = Path(out_dir)
    wall0 = time.monotonic()
    error: str | None = None
    result: dict[str, Any] | None = None
    proc: subprocess.Popen[bytes] | None = None
    own: Path | None = None
    try:  # also on Ctrl-C: nothing of the run's session and no directory of it outlives it
        own = scratch_run_dir(f"campaign-{spec.run_id[:8]}-")
        spawned = time.monotonic()
        proc = _start(out, own)
        try:
            stdout, stderr = proc.communicate(spec.to_json().encode(), timeout=spec.timeout)
        except subprocess.TimeoutExpired:
            _kill_session(proc)
            stdout, stderr = proc.communicate()
            error = f"timeout: the run took more than {spec.timeout:g} s of wall time"
        _kill_session(proc)  # anything of the run's session still alive
        lines = [ln for ln in stdout.decode(errors="replace").splitlines() if ln.startswith(RESULT_MARK)]
        if lines:
            reply = json.loads(lines[-1][len(RESULT_MARK):])
            result, error = reply.get("result"), reply.get("error") or error
            if result is not None and "first_sample_at" in result:
                result["start_s"] = float(result["first_sample_at"]) - spawned
        elif error is None:
            tail = stderr.decode(errors="replace").strip().splitlines()[-3:]
            error = f"the run's process exited with status {proc.returncode}: {' | '.join(tail)}"
        if error is not None:
            keep = out / "runs" / spec.run_id
            keep.mkdir(parents=True, exist_ok=True)
            for log in own.glob("*.log"):
                shutil.copy(log, keep / log.name)
    finally:
        if proc is not None:
            _kill_session(proc)
            with contextlib.suppress(Exception):
                proc.wait(timeout=10)
        if own is not None:
            shutil.rmtree(own, ignore_errors=True)
    return row_for(spec, result, error, time.monotonic() - wall0)


def main() -> int:
    spec = RunSpec.from_json(sys.stdin.read())
    reply: dict[str, Any]
    try:
        reply = {"result": execute(spec, Path(sys.argv[1])), "error": None}
    except (HilError, OSError, ValueError) as exc:
        reply = {"result": None, "error": f"{type(exc).__name__}: {exc}"}
    except Exception as exc:  # a bug: the whole traceback goes to the row, the campaign goes on
        reply = {"result": None, "error": f"{type(exc).__name__}: {exc}: {traceback.format_exc(limit=3)}"}
    print(RESULT_MARK + json.dumps(reply), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
