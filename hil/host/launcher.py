"""Start, supervise and stop a whole system: the bus, the global memory, the plant, a drive and a card per
axis, and the SYNC producer.

    from hil.host.launcher import Launcher
    launcher = Launcher(load_system("scara"))
    launcher.start()              # every node its own process, logs in run_dir()/NAME.ROLE.log
    launcher.wait_ready()
    ...
    launcher.stop()               # idempotent; removes the memory file and the bus socket

Each node is started as ``python -m hil.host.node ...`` (the same commands a user types). SYNC
comes from a node of its own (``hil sync``, hil.sync_producer), started after the cards; no card
produces it, so a late or restarted card never moves SYNC. Every timed node (SYNC producer, drives,
cards, plant) publishes its loop figures in ``run_dir()/NAME.NODE.loop.json`` (:func:`loop_path`,
hil.loopstats), which ``hil status`` shows. On an
emulated lock-step bus the bus is started held (``--hold``), so the clock stays at 0 until every
node (and a timed host, if one attaches) has joined; :meth:`Launcher.release` lets it run. The state
of a running system is kept in ``run_dir()/NAME.system.json`` (pids, logs, restarts, exit codes,
events), which ``hil status`` and ``hil down`` read from other processes.

Supervision (:meth:`Launcher.poll`, called from a loop or a thread): a process that exits while the
system is up is reported; drives and cards are restarted per the file's ``supervise.restart`` policy
(at most ``max_restarts`` times each) and ``on_restart`` is called so the host can download a
restarted card's algorithm again. The SYNC producer is restarted like them (it holds no state: it
resumes on the same k T grid). The bus and the plant hold state no restart can restore: their
loss puts the system in FAULT.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from hil.errors import ConfigError, HilError
from hil.host.system import RestartPolicy, System
from hil.rundir import run_dir

log = logging.getLogger("hil.host.launcher")

HIL = [sys.executable, "-m", "hil.host.node"]  # `hil SUBCOMMAND ...`, importing only that subcommand
POLL_INTERVAL = 0.01  # s between supervision polls
EVENTS_KEPT = 100
RECORDER_CLIENT = "hil-bus-record"  # the client name `hil bus record` uses


class LaunchError(HilError):
    """A system could not be started (a node failed or did not become ready in time)."""


class SystemState(Enum):
    STARTING = "starting"
    UP = "up"
    FAULT = "fault"  # the bus or the plant was lost, or a node could not be restarted
    STOPPING = "stopping"
    STOPPED = "stopped"


class Role(Enum):
    BUS = "bus"
    RECORDER = "recorder"
    PLANT = "plant"
    DRIVE = "drive"
    CARD = "card"
    SYNC = "sync"


@dataclass
class Node:
    """One process of the system."""

    role: Role
    axis: int | None
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    exit_code: int | None = None
    state: str = "new"  # new, running, exited, restarting, failed, stopped
    started_at: float = 0.0

    @property
    def name(self) -> str:
        return self.role.value if self.axis is None else f"{self.role.value}{self.axis}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def restartable(self) -> bool:
        return self.role in (Role.DRIVE, Role.CARD, Role.SYNC)

    @property
    def timed(self) -> bool:
        """A node with a sample loop, which publishes its loop figures (hil.loopstats)."""
        return self.role in (Role.PLANT, Role.DRIVE, Role.CARD, Role.SYNC)


def state_path(name: str) -> Path:
    return run_dir() / f"{name}.system.json"


def log_path(name: str, role: str) -> Path:
    return run_dir() / f"{name}.{role}.log"


def loop_path(name: str, node: str) -> Path:
    """Where node ``node`` of system ``name`` publishes its loop figures (hil.loopstats)."""
    return run_dir() / f"{name}.{node}.loop.json"


def card_available() -> bool:
    """Whether the card process (hil card) is installed."""
    import importlib.util

    return importlib.util.find_spec("hil.cli.card") is not None


def _timed(spec: str) -> str:
    return spec if "timed=" in spec else f"{spec},timed=true"


@dataclass
class Event:
    wall: float
    node: str
    what: str

    def as_dict(self) -> dict[str, Any]:
        return {"wall": self.wall, "node": self.node, "what": self.what}


class Launcher:
    """The processes of one system, started from its :class:`System`."""

    def __init__(self, system: System, on_restart: Callable[[Node], None] | None = None,
                 with_cards: bool | None = None) -> None:
        self.system = system
        self.on_restart = on_restart
        self.with_cards = card_available() if with_cards is None else with_cards
        self.nodes: list[Node] = []
        self.state = SystemState.STOPPED
        self.events: list[Event] = []
        self.memory: Any = None
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop_thread = threading.Event()
        self._build_nodes()

    # ------------------------------------------------------------------ the nodes
    def _build_nodes(self) -> None:
        s = self.system
        name = s.name
        period = repr(s.sample_period)
        if s.bus.emulated:
            argv = [*HIL, "bus", "serve", s.bus.name, "--mode", s.time_mode.value, "--quantum", repr(s.bus.quantum)]
            if s.bus.bitrate:
                argv += ["--bitrate", repr(s.bus.bitrate)]
            if s.bus.transport:
                argv += ["--transport", s.bus.transport]
            if s.lockstep:
                argv.append("--hold")
            self._add(Role.BUS, None, argv)
        mech = f"hil:{s.bus.name}/mech" if s.bus.emulated else None
        timed = s.lockstep
        if s.plant is not None and mech is not None:
            argv = [*HIL, "plant", "--model", s.plant.model, "--can", _timed(mech) if timed else mech,
                    "--period", period]
            if s.plant.payload is not None:
                argv += ["--payload", repr(s.plant.payload)]
            if s.plant.initial is not None:
                argv += ["--initial", ",".join(repr(q) for q in s.plant.initial)]
            if not s.plant.friction:
                argv.append("--no-friction")
            from hil.plant import registry

            joints = registry.create(s.plant.model, payload=s.plant.payload).n
            if len(s.axes) < joints:  # the joints without a drive are braked where they start
                argv += ["--axes", ",".join(str(a.axis) for a in s.axes)]
            if s.plant.rotor_inertia is not None:
                argv += ["--rotor-inertia", ",".join(repr(j) for j in s.plant.rotor_inertia)]
            self._add(Role.PLANT, None, argv)
        can_spec = _timed(s.bus.can) if timed else s.bus.can
        if s.bus.emulated:
            for ax in s.axes:
                argv = [*HIL, "drive", "--axis", str(ax.axis), "--node-id", str(ax.drive_node), "--can", can_spec,
                        "--param", f"cycle_period={round(s.sample_period * 1e6)}"]
                for p in ax.drive_params():
                    argv += ["--param", p]
                self._add(Role.DRIVE, ax.axis, argv)
        if self.with_cards:
            for ax in s.axes:
                from hil.host.host import counts_per_rev, gear_ratio, monitor_scale

                argv = [*HIL, "card", "--axis", str(ax.axis), "--can", can_spec, "--memory", s.memory,
                        "--drive-node", str(ax.drive_node), "--period", period,
                        "--gear-ratio", repr(gear_ratio(s, ax)), "--counts-per-rev", str(counts_per_rev(ax)),
                        "--monitor-scale", repr(monitor_scale(ax))]
                if ax.card_node:
                    argv += ["--node-id", str(ax.card_node), "--heartbeat", repr(s.heartbeat)]
                self._add(Role.CARD, ax.axis, argv)
        # SYNC from its own timer (after the cards: the drives then get commands from the first SYNC on)
        self._add(Role.SYNC, None, [*HIL, "sync", "--can", can_spec, "--period", period])
        del name

    def _add(self, role: Role, axis: int | None, argv: list[str]) -> None:
        node = Node(role, axis, argv, Path())
        node.log_path = log_path(self.system.name, node.name)
        if node.timed:
            node.argv += ["--loop-stats", str(loop_path(self.system.name, node.name))]
        self.nodes.append(node)

    def node(self, name: str) -> Node:
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(f"no node {name!r} (nodes: {', '.join(n.name for n in self.nodes)})")

    def event(self, node: str, what: str) -> None:
        with self._lock:
            self.events.append(Event(time.time(), node, what))
            del self.events[:-EVENTS_KEPT]
        log.warning("%s: %s: %s", self.system.name, node, what)
        self._write_state()

    # ------------------------------------------------------------------ start
    def check_not_running(self) -> None:
        from hil.memory import memory_path

        s = self.system
        path = state_path(s.name)
        if path.exists():
            try:
                pid = int(json.loads(path.read_text()).get("supervisor_pid", 0))
            except (ValueError, OSError):
                pid = 0
            if pid and _alive(pid):
                raise LaunchError(f"system {s.name!r} is already up (supervisor pid {pid}); "
                                  f"stop it with: hil down {s.name}")
            raise LaunchError(f"system {s.name!r} left files behind ({path}); clean up with: hil down {s.name}")
        if memory_path(s.memory).exists():
            raise LaunchError(f"a global memory {s.memory!r} exists ({memory_path(s.memory)}); remove it with: "
                              f"hil down {s.name}")
        if s.bus.emulated and (run_dir() / f"{s.bus.name}.bus").exists():
            from hil.bus.client import control

            try:
                control(s.bus.name, timeout=1.0).shutdown()
            except HilError:
                pass  # a stale socket: the bus server replaces it
            else:
                raise LaunchError(f"a bus named {s.bus.name!r} is already running; stop it first (hil down {s.name})")

    def start(self, release: bool = True, timeout: float | None = None) -> None:
        """Start every process; on failure everything started is stopped again and LaunchError raised.

        ``release=False`` leaves a lock-step bus held after every node joined (a timed host then
        attaches and calls :meth:`release`).
        """
        from hil.memory import GlobalMemory

        self.check_not_running()
        s = self.system
        timeout = s.supervise.ready_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        self.state = SystemState.STARTING
        try:
            self.memory = GlobalMemory.create(s.memory, axes=len(s.axes), sample_period=s.sample_period,
                                              card_layout=s.layout)
            self._write_state()
            for node in self.nodes:
                self.spawn(node)
                if node.role is Role.BUS:
                    self._wait_bus(deadline)
            self.wait_joined(deadline)
            if release:
                self.release()
            self.state = SystemState.UP
            self._write_state()
        except BaseException:
            self.stop()
            raise

    def spawn(self, node: Node) -> None:
        """Start (or restart) one node's process, its output appended to its log file."""
        out = open(node.log_path, "ab")  # noqa: SIM115 - handed to the child
        try:
            out.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(node.argv[2:])}\n".encode())
            out.flush()
            env = dict(os.environ)
            env.setdefault("PYTHONUNBUFFERED", "1")
            node.proc = subprocess.Popen(node.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         env=env)
        finally:
            out.close()
        node.state = "running"
        node.exit_code = None
        node.started_at = time.time()
        self._write_state()

    def _wait_bus(self, deadline: float) -> None:
        from hil.bus.client import control

        name = self.system.bus.name
        while True:
            self._check_started()
            try:
                control(name, timeout=1.0).shutdown()
                return
            except HilError:
                if time.monotonic() > deadline:
                    raise LaunchError(f"the bus {name!r} did not start in time; "
                                      f"see {log_path(self.system.name, 'bus')}") from None
                time.sleep(0.02)

    def _check_started(self) -> None:
        for node in self.nodes:
            if node.proc is not None and node.proc.poll() is not None:
                tail = _tail(node.log_path)
                raise LaunchError(f"{node.name} exited with status {node.proc.returncode} while starting; "
                                  f"{node.log_path}:\n{tail}")

    def bus_info(self) -> dict[str, Any]:
        from hil.bus.client import control

        with control(self.system.bus.name, timeout=2.0) as bus:
            return bus.request("info")

    def joined(self) -> set[str]:
        """Names of the nodes whose bus client has joined (matched by the pid in the client name)."""
        if not self.system.bus.emulated:
            return {n.name for n in self.nodes if n.proc is not None}
        info = self.bus_info()
        names = [str(c["name"]) for c in info["clients"] if c["segments"]]
        pids = {name.rsplit("-", 1)[-1] for name in names}
        out = {n.name for n in self.nodes if n.role is not Role.BUS and str(n.pid) in pids}
        if RECORDER_CLIENT in names:  # `hil bus record` names its client without a pid
            out |= {n.name for n in self.nodes if n.role is Role.RECORDER}
        return out

    def wait_joined(self, deadline: float) -> None:
        """Wait until every node (the recorder included) has joined the bus."""
        want = {n.name for n in self.nodes if n.role is not Role.BUS and n.proc is not None}
        while True:
            self._check_started()
            have = self.joined()
            if want <= have:
                return
            if time.monotonic() > deadline:
                raise LaunchError(f"nodes did not join the bus in time: {', '.join(sorted(want - have))} "
                                  f"(logs in {run_dir()})")
            time.sleep(0.02)

    def release(self) -> None:
        """Let a held lock-step bus clock run."""
        if self.system.bus.emulated and self.system.lockstep:
            from hil.bus.client import control

            with control(self.system.bus.name) as bus:
                bus.request("release")

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait (wall clock) until every card runs its sample loop and sees its drive."""
        s = self.system
        deadline = time.monotonic() + (s.supervise.ready_timeout if timeout is None else timeout)
        while True:
            self._check_started()
            missing = self.not_ready()
            if not missing:
                return
            if time.monotonic() > deadline:
                raise LaunchError(f"not ready in time: {'; '.join(missing)} (logs in {run_dir()})")
            time.sleep(0.02)

    def not_ready(self) -> list[str]:
        """Why the system is not ready yet (empty when it is)."""
        from hil.memory import CardState

        out: list[str] = []
        if self.memory is None or not self.with_cards:
            return out
        for ax in self.system.axes:
            st = self.memory.card(ax.card).status.read()
            if st.sample_counter == 0 or st.card_state in (CardState.OFF, CardState.BOOT):
                out.append(f"card {ax.axis} state {CardState(st.card_state).name}, {st.sample_counter} samples")
            elif st.drive_state == 0:
                out.append(f"card {ax.axis} has not heard its drive (node {ax.drive_node})")
        return out

    # ------------------------------------------------------------------ supervision
    def poll(self) -> list[Node]:
        """Check every process once; report exits and restart per policy. Returns the restarted nodes."""
        restarted: list[Node] = []
        if self.state not in (SystemState.UP, SystemState.FAULT):
            return restarted
        policy = self.system.supervise.restart
        with self._lock:
            for node in self.nodes:
                if node.proc is None or node.state != "running":
                    continue
                code = node.proc.poll()
                if code is None:
                    continue
                node.exit_code = code
                node.state = "exited"
                how = f"killed by signal {signal.Signals(-code).name}" if code < 0 else f"exited with status {code}"
                self.event(node.name, f"process {node.proc.pid} {how}")
                wanted = policy is RestartPolicy.ALWAYS or (policy is RestartPolicy.ON_FAILURE and code != 0)
                if node.role is Role.RECORDER:
                    continue  # a recording is not part of the control system: reported only
                if not node.restartable:
                    self.state = SystemState.FAULT
                    self.event(node.name, "lost: the system is in FAULT (the bus and the plant cannot be restarted)")
                elif not wanted:
                    self.event(node.name, f"not restarted (restart policy {policy.value})")
                elif node.restarts >= self.system.supervise.max_restarts:
                    node.state = "failed"
                    self.event(node.name, f"not restarted: it already was {node.restarts} times (max_restarts)")
                else:
                    node.restarts += 1
                    self.spawn(node)
                    self.event(node.name, f"restarted as pid {node.pid} (restart {node.restarts})")
                    restarted.append(node)
        for node in restarted:
            if self.on_restart is not None:
                try:
                    self.on_restart(node)
                except Exception as exc:  # reported, the supervision goes on
                    self.event(node.name, f"re-attach failed: {exc}")
        return restarted

    def supervise_in_thread(self) -> None:
        """Poll in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            return

        def loop() -> None:
            while not self._stop_thread.wait(POLL_INTERVAL):
                self.poll()

        self._thread = threading.Thread(target=loop, name=f"supervise-{self.system.name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ stop
    def stop(self) -> None:
        """Stop every process (cards, drives, plant, then the bus) and remove the system's files. Idempotent."""
        if self.state is SystemState.STOPPED and not any(n.proc for n in self.nodes) and self.memory is None:
            _remove_files(self.system)
            return
        self.state = SystemState.STOPPING
        self._stop_thread.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2)
        self._thread = None
        # SYNC after the cards and drives: a card's last command (servo off) is applied on a SYNC
        order = [Role.CARD, Role.DRIVE, Role.SYNC, Role.PLANT, Role.RECORDER, Role.BUS]
        timeout = self.system.supervise.stop_timeout
        for role in order:
            group = [n for n in self.nodes if n.role is role and n.proc is not None]
            for node in group:
                if node.proc is not None and node.proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        node.proc.send_signal(signal.SIGTERM)
            for node in group:
                assert node.proc is not None
                try:
                    node.proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in %g s: killed", node.name, timeout)
                    node.proc.kill()
                    node.proc.wait(timeout=timeout)
                node.exit_code = node.proc.returncode
                node.state = "stopped"
                node.proc = None
        if self.memory is not None:
            self.memory.close()
            self.memory = None
        _remove_files(self.system)
        self.state = SystemState.STOPPED

    # ------------------------------------------------------------------ state file
    def snapshot(self) -> dict[str, Any]:
        return {
            "name": self.system.name,
            "source": self.system.source,
            "supervisor_pid": os.getpid(),
            "state": self.state.value,
            "time_mode": self.system.time_mode.value,
            "bus": self.system.bus.can,
            "memory": self.system.memory,
            "sample_period": self.system.sample_period,
            "nodes": [{"name": n.name, "role": n.role.value, "axis": n.axis, "pid": n.pid, "state": n.state,
                       "restarts": n.restarts, "exit_code": n.exit_code, "log": str(n.log_path),
                       "started_at": n.started_at} for n in self.nodes],
            "events": [e.as_dict() for e in self.events],
        }

    def _write_state(self) -> None:
        if self.state is SystemState.STOPPED:
            return
        path = state_path(self.system.name)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with self._lock:
            tmp.write_text(json.dumps(self.snapshot(), indent=1))
            os.chmod(tmp, 0o600)
            tmp.replace(path)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie is not running)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except (ProcessLookupError, PermissionError):
            return False
        return True


def _is_hil_process(pid: int) -> bool:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"hil" in cmd


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _remove_files(system: System) -> None:
    from hil.memory import remove

    remove(system.memory)
    if system.bus.emulated:
        (run_dir() / f"{system.bus.name}.bus").unlink(missing_ok=True)
        (run_dir() / f"{system.bus.name}.bus.json").unlink(missing_ok=True)
    state_path(system.name).unlink(missing_ok=True)
    for tmp in run_dir().glob(f".{system.name}.system.json.*.tmp"):
        tmp.unlink(missing_ok=True)
    _remove_loop_files(system.name)


def _remove_loop_files(name: str) -> list[str]:
    """The loop figures a system's nodes left (a killed node cannot remove its own)."""
    gone = []
    for path in [*run_dir().glob(f"{name}.*.loop.json"), *run_dir().glob(f".{name}.*.loop.json.*.tmp")]:
        path.unlink(missing_ok=True)
        gone.append(path.name)
    return gone


# ---------------------------------------------------------------------------------------------- down


def running_systems() -> list[str]:
    return sorted(p.name[: -len(".system.json")] for p in run_dir().glob("*.system.json"))


def down(name: str, timeout: float = 15.0) -> list[str]:
    """Stop system ``name`` from any process: ask its supervisor, else kill what its state file lists.

    Returns what was done (one line each); idempotent (nothing running: an empty list).
    """
    from hil.memory import memory_path, remove

    done: list[str] = []
    path = state_path(name)
    state: dict[str, Any] = {}
    if path.exists():
        with contextlib.suppress(OSError, ValueError):
            state = json.loads(path.read_text())
    sup = int(state.get("supervisor_pid") or 0)
    if sup and sup != os.getpid() and _alive(sup) and _is_hil_process(sup):
        os.kill(sup, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while _alive(sup) and time.monotonic() < deadline:
            time.sleep(0.02)
        if _alive(sup):
            os.kill(sup, signal.SIGKILL)
            done.append(f"supervisor {sup} did not stop in {timeout:g} s: killed")
        else:
            done.append(f"stopped system {name} (supervisor {sup})")
    pids = [int(n["pid"]) for n in state.get("nodes", []) if n.get("pid")]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        live = [p for p in pids if _alive(p) and _is_hil_process(p)]
        for pid in live:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
            done.append(f"sent {sig.name} to {pid}")
        deadline = time.monotonic() + 3.0
        while any(_alive(p) for p in live) and time.monotonic() < deadline:
            time.sleep(0.02)
    bus_name = str(state.get("bus", f"hil:{name}")).split(":", 1)[-1].split(",", 1)[0]
    if memory_path(state.get("memory", name)).exists():
        remove(state.get("memory", name))
        done.append(f"removed memory {state.get('memory', name)}")
    for leftover in (run_dir() / f"{bus_name}.bus", run_dir() / f"{bus_name}.bus.json", path):
        if leftover.exists():
            leftover.unlink(missing_ok=True)
            done.append(f"removed {leftover.name}")
    done += [f"removed {gone}" for gone in _remove_loop_files(name)]
    return done


# ---------------------------------------------------------------------------------------------- supervisor


def run_supervisor(system: System, ready: Callable[[Launcher], None] | None = None) -> int:
    """The body of ``hil up``'s supervisor process: start, download, supervise until SIGTERM/SIGINT."""
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    from hil.host.host import download_all, redownload

    launcher = Launcher(system)
    launcher.on_restart = lambda node: redownload(launcher, node)
    try:
        launcher.start(release=True)
        launcher.wait_ready()
        download_all(launcher)
        launcher.event("system", "up")
        if ready is not None:
            ready(launcher)
        while not stop.is_set():
            launcher.poll()
            stop.wait(POLL_INTERVAL)
    except HilError as exc:
        launcher.event("system", f"failed: {exc}")
        print(f"error: {exc}", file=sys.stderr, flush=True)
        launcher.stop()
        return 1
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        launcher.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.host.launcher SYSTEM [--name NAME]``: the detached supervisor ``hil up`` starts."""
    import argparse

    from hil.host.system import load_system

    parser = argparse.ArgumentParser(prog="hil-supervisor")
    parser.add_argument("system", nargs="?")
    parser.add_argument("--name")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        system = load_system(args.system, args.name)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return run_supervisor(system)


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: hil.host.host imports hil.host.launcher,
    # and two copies of the module would mean two Role enums that never compare equal.
    from hil.host import launcher as _launcher

    sys.exit(_launcher.main())
