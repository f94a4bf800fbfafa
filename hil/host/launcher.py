"""Start, supervise and stop a whole system: the bus, the global memory, the plant, a drive and a card per
axis, and the SYNC producer (the nodes of :func:`hil.host.processes.build_nodes`).

    from hil.host.launcher import Launcher
    launcher = Launcher(load_system("scara"))
    launcher.start()              # every node its own process, logs in run_dir()/NAME.ROLE.log
    launcher.wait_ready()
    ...
    launcher.stop()               # idempotent; removes the memory file and the bus socket

On an emulated lock-step bus the bus is started held (``--hold``), so the clock stays at 0 until
every node (and a timed host, if one attaches) has joined; :meth:`Launcher.release` lets it run.
The state of a running system is kept in ``run_dir()/NAME.system.json`` (pids, logs, restarts,
exit codes, events), which ``hil status`` and ``hil down`` read from other processes, and in the
memory header's ``system_state``.

Supervision (:meth:`Launcher.poll`, called from a loop or a thread): a process that exits while the
system is up is reported; drives, cards and the SYNC producer are restarted per the file's
``supervise.restart`` policy (at most ``max_restarts`` times each) and ``on_restart`` is called so
the host can download a restarted card's algorithm again (it must not block: ``poll`` waits for
it). The SYNC producer holds no state: it resumes on the same k T grid. The bus and the plant hold
state no restart can restore: their loss puts the system in FAULT, and once the bus is gone no node
is restarted (none could reach it).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.host.placement import available_cpus, cpu_plan, pin
from hil.host.processes import (
    RECORDER_CLIENT,
    Event,
    Node,
    NodeState,
    Role,
    alive,
    build_nodes,
    card_available,
    log_path,
    state_path,
    tail,
)
from hil.host.system import CpuIdle, RestartPolicy, System
from hil.host.teardown import remove_files
from hil.memory import SystemState
from hil.realtime import IDLE_ENV, CpuIdleRequest
from hil.rundir import run_dir

log = logging.getLogger("hil.host.launcher")

POLL_INTERVAL = 0.01  # s between supervision polls
EVENTS_KEPT = 100


def uniq_not_ready(mem: Any, system: System) -> list[str]:
    """A seed 002 system is ready once every UNIQ card fills its sensor structure with its amplifier's
    readings (its sample counter moves and the amplifier-off bit is clear)."""
    from hil.memory import UniqFault

    out: list[str] = []
    for ax in system.axes:
        st = mem.card(ax.card).sensors.read()
        if st.sample_counter == 0:
            out.append(f"UNIQ card {ax.axis}: no sample yet")
        elif st.fault_status & UniqFault.AMPLIFIER_OFF:
            out.append(f"UNIQ card {ax.axis}: its amplifier is off or silent")
    return out


class LaunchError(HilError):
    """A system could not be started (a node failed or did not become ready in time)."""


class Launcher:
    """The processes of one system, started from its :class:`System`."""

    def __init__(self, system: System, on_restart: Callable[[Node], None] | None = None,
                 with_cards: bool | None = None, record: Path | None = None) -> None:
        self.system = system
        self.on_restart = on_restart
        self.with_cards = card_available() if with_cards is None else with_cards
        self.nodes: list[Node] = build_nodes(system, self.with_cards, record)
        self.cpus = cpu_plan(self.nodes, [a.axis for a in system.axes], available_cpus(), system.supervise.cpus,
                             system.lockstep)
        self.idle = CpuIdleRequest()  # held while the system runs, with [supervise] cpu_idle = "poll"
        self.state = SystemState.STOPPED
        self.events: list[Event] = []
        self.memory: Any = None
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self.stopping = threading.Event()  # set when stop() begins: helpers (re-attach threads) give up
        self.helpers: list[threading.Thread] = []  # threads working for the supervision, joined by stop()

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

    def _set_state(self, state: SystemState) -> None:
        self.state = state
        if self.memory is not None:
            self.memory.header.system_state = int(state)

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
            if pid and alive(pid):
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
        attaches and calls :meth:`release`). ``timeout``: wall seconds for each role's nodes to join
        (default: the system's ``ready_timeout``).
        """
        from hil.memory import GlobalMemory

        self.check_not_running()
        s = self.system
        timeout = s.supervise.ready_timeout if timeout is None else timeout
        if s.supervise.cpu_idle is CpuIdle.POLL and (why := self.idle.hold()) is not None:
            log.info("CPU idle latency not held (%s): wake-ups pay the CPUs' idle exits", why)
        try:
            self.memory = GlobalMemory.create(s.memory, axes=len(s.axes), sample_period=s.sample_period,
                                              card_layout=s.layout)
            self._set_state(SystemState.STARTING)
            self._write_state()
            # one role after the other, each once the roles before it have joined: a frame sent while
            # the clock is held reaches only the nodes joined by then, so in a free-for-all a card
            # that beat its drive saw the drive's boot-up and sent NMT start again (the log then
            # depended on which process started first)
            for _, group in itertools.groupby(self.nodes, key=lambda n: n.role):
                deadline = time.monotonic() + timeout  # per role: a loaded machine starts slowly, not never
                for node in group:
                    self.spawn(node)
                if node.role is Role.BUS:
                    self._wait_bus(deadline)
                else:
                    self.wait_joined(deadline)
            if release:
                self.release()
            self._set_state(SystemState.RUNNING)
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
            if self.system.supervise.cpu_idle is CpuIdle.SLEEP:
                env[IDLE_ENV] = "sleep"  # nor do the real-time nodes ask for it
            node.proc = subprocess.Popen(node.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         env=env)
        finally:
            out.close()
        cpu = self.cpus.get(node.name)
        if cpu is not None:
            pin(node.proc.pid, cpu, node.name)
        node.state = NodeState.RUNNING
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
                raise LaunchError(f"{node.name} exited with status {node.proc.returncode} while starting; "
                                  f"{node.log_path}:\n{tail(node.log_path)}")

    def bus_info(self) -> dict[str, Any]:
        from hil.bus.client import control

        with control(self.system.bus.name, timeout=2.0) as bus:
            return bus.request("info")

    def joined(self) -> set[str]:
        """Names of the nodes whose bus client has joined (matched by the pid in the client name)."""
        if not self.system.bus.emulated:
            return {n.name for n in self.nodes if n.proc is not None}
        info = self.bus_info()
        clients = [c for c in info["clients"] if c["segments"]]
        names = [str(c["name"]) for c in clients]
        pids = {str(c.get("pid")) for c in clients} | {name.rsplit("-", 1)[-1] for name in names}
        out = {n.name for n in self.nodes if n.role is not Role.BUS and str(n.pid) in pids}
        if RECORDER_CLIENT in names:  # `hil bus record` names its client without a pid
            out |= {n.name for n in self.nodes if n.role is Role.RECORDER}
        return out

    def wait_joined(self, deadline: float) -> None:
        """Wait until every node (the recorder included) has joined the bus."""
        import can

        want = {n.name for n in self.nodes if n.role is not Role.BUS and n.proc is not None}
        have: set[str] = set()
        slow = ""
        while True:
            self._check_started()
            try:
                have = self.joined()
                slow = ""
            except can.CanTimeoutError as exc:  # a bus that answers late is not a failure before the deadline:
                slow = f"; {exc}"  # real-time nodes starting on every core can hold it back
            if want <= have:
                return
            if time.monotonic() > deadline:
                raise LaunchError(f"nodes did not join the bus in time: {', '.join(sorted(want - have))} "
                                  f"(logs in {run_dir()}){slow}")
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
        from hil.host.readiness import not_ready

        if self.memory is None or not self.with_cards:
            return []
        if self.system.is_uniq:
            return uniq_not_ready(self.memory, self.system)
        return not_ready(self.memory, self.system)

    # ------------------------------------------------------------------ supervision
    def bus_lost(self) -> bool:
        """Whether the system's bus server (a node of the system) has exited."""
        return any(n.role is Role.BUS and n.proc is not None and n.proc.poll() is not None for n in self.nodes)

    def poll(self) -> list[Node]:
        """Check every process once; report exits and restart per policy. Returns the restarted nodes."""
        restarted: list[Node] = []
        if self.state not in (SystemState.RUNNING, SystemState.FAULT):
            return restarted
        policy = self.system.supervise.restart
        with self._lock:
            bus_lost = self.bus_lost()
            for node in self.nodes:
                if node.proc is None or node.state is not NodeState.RUNNING:
                    continue
                code = node.proc.poll()
                if code is None:
                    continue
                node.exit_code = code
                node.state = NodeState.EXITED
                how = f"killed by signal {signal.Signals(-code).name}" if code < 0 else f"exited with status {code}"
                self.event(node.name, f"process {node.proc.pid} {how}")
                wanted = policy is RestartPolicy.ALWAYS or (policy is RestartPolicy.ON_FAILURE and code != 0)
                if node.role is Role.RECORDER:
                    continue  # a recording is not part of the control system: reported only
                if not node.restartable:
                    self._set_state(SystemState.FAULT)
                    self.event(node.name, "lost: the system is in FAULT (the bus and the plant cannot be restarted)")
                elif bus_lost:
                    self.event(node.name, "not restarted: the bus is gone, it could not reach it")
                elif not wanted:
                    self.event(node.name, f"not restarted (restart policy {policy.value})")
                elif node.restarts >= self.system.supervise.max_restarts:
                    node.state = NodeState.FAILED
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
            while not self.stopping.wait(POLL_INTERVAL):
                self.poll()

        self._thread = threading.Thread(target=loop, name=f"supervise-{self.system.name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ stop
    def stop(self) -> None:
        """Stop every process (cards, drives, plant, then the bus) and remove the system's files. Idempotent."""
        if self.state is SystemState.STOPPED and not any(n.proc for n in self.nodes) and self.memory is None:
            self.idle.release()
            remove_files(self.system)
            return
        self._set_state(SystemState.STOPPING)
        self.stopping.set()
        for thread in [self._thread, *self.helpers]:
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=self.system.supervise.stop_timeout)
        self._thread = None
        self.helpers.clear()
        # SYNC after the cards and drives: a card's last command (servo off) is applied on a SYNC
        order = [Role.VME, Role.CARD, Role.UNIQ, Role.DRIVE, Role.AMP, Role.SYNC, Role.PLANT, Role.RECORDER, Role.BUS]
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
                node.state = NodeState.STOPPED
                node.proc = None
        self._set_state(SystemState.STOPPED)
        self.idle.release()
        if self.memory is not None:
            self.memory.close()
            self.memory = None
        remove_files(self.system)

    # ------------------------------------------------------------------ state file
    def snapshot(self) -> dict[str, Any]:
        return {
            "name": self.system.name,
            "source": self.system.source,
            "supervisor_pid": os.getpid(),
            "state": self.state.name.lower(),
            "time_mode": self.system.time_mode.value,
            "bus": self.system.bus.can,
            "memory": self.system.memory,
            "sample_period": self.system.sample_period,
            "heartbeat": self.system.heartbeat,
            "nodes": [n.as_dict() for n in self.nodes],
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
