"""The host session: the host PC of a running system as a Python API (SYSTEM.md §7), for scripts and pytest.

    from hil.host import Host, load_system
    with Host.up(load_system("scara"), record="run/can.log") as host:   # starts every process
        host.servo_on()                                  # all axes hold where they are
        host.step({1: 1.0, 2: 1.0}, duration=2.0, log=["position1", "error1"])
        host.move({1: 0.0, 2: 0.0})                      # jerk-limited, pre-tested against the limits
        host.logger.save("run/step.mat")
    # leaving the block stops every process and removes the memory and the bus socket

    host = Host.attach(load_system("scara"))             # a system started by `hil up`

**Time.** The host reaches the global memory only at its own instants ``(k + 1/2) T`` of the
bus clock, half a period away from the cards and drives, which work at ``k T + 10 us`` and
``k T + 20 us``. On a lock-step bus the host is a timed client: the emulated clock does not pass an
instant until the host has done its work there and waits (:meth:`Host.tick`), so everything the
host writes lands at the same emulated instant in every run, and a run is deterministic although
host, cards, drives and plant are separate processes. While the host computes, the whole system
waits for it; between calls (e.g. while a test asserts) the clock is held.

**Downloads** go through :func:`hil.host.transfer.download` (the card answers the handshake from a
thread even while the clock is held) and are checked at the next instant: the card's status must
show the image's CRC.

**Supervision.** With :meth:`Host.up` the launcher's supervision runs in a thread of this process;
a restarted card is re-attached by the host at its next instant: its algorithm is downloaded again
and its drive reset, the command block (servo request and setpoint) being what it was.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from firmware_models import FirmwareError
from firmware_models.errors import ImageErrorCode
from hil.bus.spec import open_bus
from hil.bus.timebase import timebase_for
from hil.canopen.protocol import COB_ID_MASK, EMCY_BASE, FunctionCode, Statusword, node_of
from hil.errors import ConfigError, HilError
from hil.host import axes as axes_api
from hil.host.launcher import Launcher, LaunchError
from hil.host.logger import SignalLogger
from hil.host.processes import RECORDER_CLIENT, Node, NodeState, Role, log_path, recorder_node
from hil.host.readiness import card_running, not_ready
from hil.host.scales import axis_scale
from hil.host.system import System
from hil.host.trajectory import JointLimits, Pose, Trajectory, cartesian_move, joint_move, step
from hil.host.transfer import SYSTEM_TIMEOUT, download
from hil.memory import ControlMode, GlobalMemory, ServoRequest

log = logging.getLogger("hil.host")

READY_EMULATED = 5.0  # s of bus time for every card to report ready
EMCY_LENGTH = 8  # bytes of an EMCY frame
HEARTBEAT_LENGTH = 1  # bytes of a heartbeat (or boot-up) frame


class HostError(HilError):
    """A host operation failed (a card refused, did not answer, or the system is not up)."""


@dataclass
class DriveEvent:
    """An EMCY a drive sent: bus time, error code, error register, alarm number."""

    time: float
    node: int
    code: int
    register: int
    alarm: int


@dataclass
class NodeWatch:
    """What the host saw of one CANopen node: last heartbeat (bus time) and its NMT state."""

    last_heartbeat: float | None = None
    nmt_state: int | None = None
    emcys: list[DriveEvent] = field(default_factory=list)


class Host:
    """The host of one running system (see the module docstring)."""

    def __init__(self, system: System, launcher: Launcher | None = None, *, timed: bool | None = None,
                 client_name: str = "host") -> None:
        self.system = system
        self.launcher = launcher
        self.period = system.sample_period
        self.mem = GlobalMemory.open(system.memory, side="host")
        self.scales = {ax.axis: axis_scale(system, ax) for ax in system.axes}
        self.limits = {ax.axis: JointLimits.of(ax.limits) for ax in system.axes}
        self._setpoints: dict[int, axes_api.SetpointWriter] = {}  # axis -> its writer, made at its first write
        self.nodes: dict[int, NodeWatch] = {}
        ids = [ax.drive_node for ax in system.axes] + [ax.card_node for ax in system.axes if ax.card_node]
        filters = [{"can_id": base + n, "can_mask": COB_ID_MASK, "extended": False}
                   for base in (EMCY_BASE, FunctionCode.HEARTBEAT) for n in ids]
        timed = system.lockstep if timed is None else timed
        options: dict[str, Any] = {"can_filters": filters}
        if system.bus.emulated:
            # the session keeps the lock-step clock between its runs on purpose: not a stalled client
            options.update(timed=timed and system.lockstep, client_name=client_name, holds_clock=True)
        try:
            self.bus: can.BusABC = open_bus(system.bus.spec, **options)
        except BaseException:
            self.mem.close()
            raise
        self.clock = timebase_for(self.bus)
        self.k = math.floor(self.clock.now() / self.period - 0.5)  # the last instant passed
        self.missed = 0
        self.logger: SignalLogger | None = None
        self._hooks: list[Callable[[Host], None]] = []
        self._restarted: queue.SimpleQueue[Node] = queue.SimpleQueue()
        self._restart_pending = False  # set after each put: tick() tests it without a call per sample
        self._status_views: dict[int, Any] = {}  # axis -> its card's status view, found at its first read
        self._reattach: dict[int, int] = {}  # axis -> the status seq its dead card left
        self.recorder: Node | None = None
        self._closed = False

    # ------------------------------------------------------------------ life cycle
    @classmethod
    def up(cls, system: System, record: str | Path | None = None, download: bool = True,
           supervise: bool = True) -> Host:
        """Start ``system`` from nothing and attach a host to it (timed on a lock-step bus).

        ``record``: a python-can log file (``.log`` for byte-comparable logs, ``.asc``, ``.blf``, …)
        written by ``hil bus record``, which joins the bus before every node (so the log holds their
        first frames in every run). ``download``: download each axis's firmware from the system file.
        """
        if record is not None:
            _check_recordable(system)
        launcher = Launcher(system, record=None if record is None else _fresh(Path(record)))
        launcher.start(release=False)
        host: Host | None = None
        try:
            host = cls(system, launcher)
            host.recorder = next((n for n in launcher.nodes if n.role is Role.RECORDER), None)
            launcher.release()
            host.wait_ready()
            if download:
                host.download_all()
            if supervise:
                launcher.on_restart = host._on_restart
                launcher.supervise_in_thread()
            return host
        except BaseException:
            if host is not None:
                host.close()
            launcher.stop()
            raise

    @classmethod
    def attach(cls, system: System, timed: bool | None = None) -> Host:
        """Attach to a running system (started by ``hil up``)."""
        from hil.memory import memory_path

        if not memory_path(system.memory).exists():
            raise HostError(f"system {system.name!r} is not up (no global memory {system.memory!r}); "
                            f"start it with: hil up {system.source.split(' ')[0]}")
        return cls(system, None, timed=timed)

    def close(self) -> None:
        """Detach (and, when this host started the system, stop it). Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.recorder is not None:
                self.stop_recorder()
        finally:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.mem.close()
            if self.launcher is not None:
                self.launcher.stop()

    def __enter__(self) -> Host:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------ recording
    def start_recorder(self, path: str | Path) -> None:
        """Record the bus's primary segment to ``path`` with ``hil bus record`` (a process of its own).

        Returns once the recorder has joined the bus; on a lock-step bus the host holds the clock
        meanwhile, so no frame is missed. :meth:`stop_recorder` (or :meth:`close`) ends it.
        """
        _check_recordable(self.system)
        if self.recorder is not None:
            raise HostError("a recording is already running")
        node = recorder_node(self.system, _fresh(Path(path)))
        if self.launcher is not None:
            self.launcher.nodes.append(node)
            self.launcher.spawn(node)
        else:
            with open(node.log_path, "ab") as out:
                node.proc = subprocess.Popen(node.argv, stdin=subprocess.DEVNULL, stdout=out,
                                             stderr=subprocess.STDOUT)
            node.state = NodeState.RUNNING
        self.recorder = node
        deadline = time.monotonic() + self.system.supervise.ready_timeout
        while RECORDER_CLIENT not in self._client_names():
            if node.proc is not None and node.proc.poll() is not None:
                raise HostError(f"hil bus record exited with status {node.proc.returncode}; see {node.log_path}")
            if time.monotonic() > deadline:
                raise HostError(f"the CAN recorder did not join the bus in time; see {node.log_path}")
            time.sleep(0.02)

    def _client_names(self) -> list[str]:
        from hil.bus.client import control

        with control(self.system.bus.name, timeout=2.0) as bus:
            return [str(c["name"]) for c in bus.request("info")["clients"] if c["segments"]]

    def stop_recorder(self, drain_timeout: float = 10.0) -> int:
        """Stop the recorder; it writes every frame the bus delivered to it before it exits (HostError if
        it wrote fewer). Returns the frame count."""
        node, self.recorder = self.recorder, None
        if node is None or node.proc is None:
            raise HostError("no recording is running")
        want = None
        deadline = time.monotonic() + drain_timeout
        with contextlib.suppress(HilError, OSError):
            from hil.bus.client import control

            with control(self.system.bus.name, timeout=2.0) as bus:
                for client in bus.request("info")["clients"]:
                    if client["name"] == RECORDER_CLIENT:
                        want = int(client["delivered"])
        node.state = NodeState.STOPPING  # not a crash: the supervision leaves it alone
        node.proc.terminate()
        try:
            node.proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except Exception:
            node.proc.kill()
            node.proc.wait(timeout=5)
        node.proc = None
        node.state = NodeState.STOPPED
        text = node.log_path.read_text(errors="replace") if node.log_path.exists() else ""
        got = None
        for line in reversed(text.splitlines()):
            if line.startswith("recorded "):
                got = int(line.split()[1])
                break
        if want is not None and got is not None and got < want:
            raise HostError(f"the CAN recorder wrote {got} of the {want} frames the bus delivered to it")
        return got or 0

    # ------------------------------------------------------------------ the clock
    def now(self) -> float:
        return self.clock.now()

    @property
    def instant(self) -> float:
        """Bus time of the host's current instant."""
        return (self.k + 0.5) * self.period

    def tick(self, samples: int = 1) -> None:
        """Advance to the host's next instant(s); at each, handle frames, restarts and the hooks."""
        for _ in range(samples):
            target = self.k + 1
            late = math.floor(self.clock.now() / self.period - 0.5 + 1e-9)
            if late >= target:  # paced and late (or attached mid-run): skip, the grid does not drift
                self.missed += late - target + 1
                target = late + 1
            deadline = (target + 0.5) * self.period
            while (msg := self.clock.recv_until(deadline)) is not None:
                self._on_frame(msg)
            self.k = target
            if self._restart_pending or self._reattach:
                self._handle_restarts()
            for hook in list(self._hooks):
                hook(self)
            if self.logger is not None:
                self.logger.sample(self.instant, self.k)

    def run(self, duration: float) -> None:
        """Let ``duration`` seconds of bus time pass (tick through them)."""
        self.tick(max(0, round(duration / self.period)))

    def run_free(self, duration: float) -> None:
        """Let ``duration`` s of bus time pass without the host's per-sample instants (no logging, no
        setpoints written): the host waits once, so the system runs as fast as it can without it."""
        end = self.clock.now() + duration
        while (msg := self.clock.recv_until(end)) is not None:
            self._on_frame(msg)
        self.k = math.floor(self.clock.now() / self.period - 0.5)

    def run_until(self, condition: Callable[[], bool], timeout: float, what: str = "condition",
                  wall_timeout: float | None = None) -> None:
        """Tick until ``condition()`` holds; HostError after ``timeout`` s of bus time (or wall time)."""
        end = self.instant + timeout
        wall_end = time.monotonic() + (wall_timeout if wall_timeout is not None else max(60.0, 20 * timeout))
        while not condition():
            if self.instant >= end or time.monotonic() > wall_end:
                raise HostError(f"{what}: not reached within {timeout:g} s of bus time")
            self.tick()

    def _on_frame(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if (node := node_of(cob, FunctionCode.HEARTBEAT)) is not None and len(msg.data) == HEARTBEAT_LENGTH:
            w = self.nodes.setdefault(node, NodeWatch())
            w.last_heartbeat = float(msg.timestamp)
            w.nmt_state = msg.data[0]
        elif (node := node_of(cob, EMCY_BASE)) is not None and len(msg.data) == EMCY_LENGTH:
            w = self.nodes.setdefault(node, NodeWatch())
            data = bytes(msg.data)
            w.emcys.append(DriveEvent(float(msg.timestamp), node, int.from_bytes(data[0:2], "little"), data[2],
                                      data[3]))

    # ------------------------------------------------------------------ readiness
    def card_status(self, axis: int) -> Any:
        view = self._status_views.get(axis) if type(axis) is int else None  # 1.0 etc.: mem.card refuses it
        if view is None:
            view = self.mem.card(axis - 1).status
            self._status_views[axis] = view
        return view.read()

    def not_ready(self) -> list[str]:
        """Why the cards are not ready yet (empty when every card runs and has heard its drive)."""
        return not_ready(self.mem, self.system)

    def wait_ready(self, timeout: float = READY_EMULATED) -> None:
        """Tick until every card runs and sees its drive."""
        try:
            self.run_until(lambda: not self.not_ready(), timeout, "system ready")
        except HostError:
            raise LaunchError(f"not ready after {timeout:g} s of bus time: {'; '.join(self.not_ready())} "
                              f"(logs in {log_path(self.system.name, '*')})") from None

    # ------------------------------------------------------------------ downloads
    def download(self, axis: int, model: str, params: Mapping[str, float] | None = None,
                 timeout: float = SYSTEM_TIMEOUT) -> Any:
        """Download ``model`` with ``params`` into ``axis``'s card and wait (ticking) until it runs there."""
        self.system.axis(axis)
        try:
            result = download(self.mem, axis, model, dict(params or {}), timeout=timeout, wait_active=False)
        except FirmwareError as exc:
            raise HostError(f"axis {axis}: {model}: {exc}") from None
        self.run_until(lambda: self.card_status(axis).algorithm_crc == result.crc32
                       or self.card_status(axis).download_error != 0, 1.0, f"axis {axis}: switch to {model}")
        st = self.card_status(axis)
        if st.algorithm_crc != result.crc32:
            raise HostError(f"axis {axis}: the card refused {model} at the sample boundary: "
                            f"{ImageErrorCode(st.download_error).name}")
        return result

    def download_all(self) -> None:
        for ax in self.system.axes:
            if ax.firmware is not None:
                self.download(ax.axis, ax.firmware.model, ax.firmware.params)

    def _on_restart(self, node: Node) -> None:
        """The supervision thread's news of a restarted node: handled at the next instant."""
        self._restarted.put(node)
        self._restart_pending = True

    def _handle_restarts(self) -> None:
        self._restart_pending = False  # before the queue is drained: a restart put meanwhile is seen next time
        while not self._restarted.empty():
            node = self._restarted.get()
            if node.role is Role.CARD and node.axis is not None:
                # the dead card's last status stays in memory: wait for a status the new card writes
                self._reattach[node.axis] = self.mem.card(node.axis - 1).status.seq
        for axis in list(self._reattach):
            st = self.card_status(axis)
            proc = self.launcher.node(f"card{axis}").proc if self.launcher else None
            if proc is None or proc.poll() is not None:
                del self._reattach[axis]
                continue
            if st.seq == self._reattach[axis] or not card_running(st):
                continue  # the new card has not run a sample yet
            del self._reattach[axis]
            ax = self.system.axis(axis)
            try:
                if ax.firmware is not None and self.system.supervise.redownload:
                    self.download(axis, ax.firmware.model, ax.firmware.params)
                self.reset([axis])
                if self.launcher is not None:
                    self.launcher.event(f"card{axis}", "re-attached: algorithm downloaded again, drive reset")
            except HilError as exc:
                if self.launcher is not None:
                    self.launcher.event(f"card{axis}", f"re-attach failed: {exc}")

    # ------------------------------------------------------------------ servo and setpoints
    def _axes(self, axes: Iterable[int] | None) -> list[int]:
        if axes is None:
            return [ax.axis for ax in self.system.axes]
        out = list(axes)
        for a in out:
            self.system.axis(a)
        return out

    def position(self, axis: int) -> float:
        """Actual joint position (rad or m) from the card's status."""
        return float(self.scales[axis].from_counts(self.card_status(axis).position))

    def setpoint(self, axis: int) -> float:
        return float(self.scales[axis].from_counts(self.mem.card(axis - 1).command.setpoint_position))

    def set_setpoints(self, positions: Mapping[int, float], velocities: Mapping[int, float] | None = None) -> None:
        """Write position (and velocity feed-forward) setpoints, joint units, into the command blocks."""
        for axis, q in positions.items():
            v = 0.0 if velocities is None else float(velocities.get(axis, 0.0))
            self._setpoint_writer(axis).write(q, v)

    def _setpoint_writer(self, axis: int) -> axes_api.SetpointWriter:
        writer = self._setpoints.get(axis)
        if writer is None:
            writer = self._setpoints[axis] = axes_api.SetpointWriter(self.mem, axis, self.scales[axis])
        return writer

    def servo_on(self, axes: Iterable[int] | None = None, wait: bool = True, timeout: float = 1.0) -> None:
        """Servo on, holding the present position (setpoint = actual), position control."""
        chosen = self._axes(axes)
        for axis in chosen:
            st = self.card_status(axis)
            self.mem.card(axis - 1).command.write(setpoint_position=st.position, setpoint_velocity=0,
                                                  control_mode=int(ControlMode.POSITION),
                                                  servo_request=int(ServoRequest.ON))
        if wait:
            try:
                self.run_until(lambda: all(self.servo_is_on(a) for a in chosen), timeout,
                               f"servo on of axes {chosen}")
            except HostError as e:
                raise HostError(f"{e}; {self._where(a for a in chosen if not self.servo_is_on(a))}") from None

    def servo_off(self, axes: Iterable[int] | None = None, wait: bool = True, timeout: float = 1.0) -> None:
        chosen = self._axes(axes)
        for axis in chosen:
            axes_api.servo_off(self.mem, axis)
        if wait:
            self.run_until(lambda: not any(self.servo_is_on(a) for a in chosen), timeout,
                           f"servo off of axes {chosen}")

    def reset(self, axes: Iterable[int] | None = None) -> None:
        """Servo reset (CSA12 step 2): the card raises the drive's fault-reset bit on every change."""
        for axis in self._axes(axes):
            axes_api.servo_reset(self.mem, axis)

    def _where(self, axes: Iterable[int]) -> str:
        """Where each axis stands, for an error: its card's state and faults, its drive's state."""
        parts = []
        for axis in axes:
            st = axes_api.read_status(self.mem, axis)
            faults = st.faults.name if st.faults else "no fault"
            drive = st.drive_state.name if st.drive_state is not None else "not heard"
            parts.append(f"axis {axis}: card {st.card_state.name} ({faults}), drive {drive} "
                         f"(0x{st.statusword:04X})")
        return "; ".join(parts)

    def servo_is_on(self, axis: int) -> bool:
        """The axis's drive shows OPERATION ENABLED and no fault (its statusword in the card's status)."""
        return bool(self.card_status(axis).drive_state & Statusword.OPERATION_ENABLED) and not self.drive_faulted(axis)

    def drive_faulted(self, axis: int) -> bool:
        return bool(self.card_status(axis).drive_state & Statusword.FAULT)

    # ------------------------------------------------------------------ moves
    def start_positions(self, axes: Iterable[int]) -> dict[int, float]:
        """Where a move starts: the present setpoint of a servo-on axis, else the actual position."""
        return {a: self.setpoint(a) if self.servo_is_on(a) else self.position(a) for a in axes}

    def plan_move(self, target: Mapping[int, float], scale: float = 1.0) -> Trajectory:
        return joint_move(self.start_positions(target), target, self.limits, self.period, scale)

    def plan_cartesian(self, pose: Pose, speed: float = 0.5, acceleration: float = 2.0,
                       jerk: float = 20.0) -> Trajectory:
        if self.system.plant is None or self.system.plant.model != "scara" or len(self.system.axes) < 4:
            raise ConfigError("Cartesian moves are for the 4-axis SCARA")
        start = self.start_positions((1, 2, 3, 4))
        return cartesian_move([start[a] for a in (1, 2, 3, 4)], pose, self.limits, self.period, speed,
                              acceleration, jerk)

    def play(self, trajectory: Trajectory, settle: float = 0.0) -> None:
        """Write the trajectory's setpoints, one sample per host instant, then hold for ``settle`` s."""
        off = [a for a in trajectory.axes if not self.servo_is_on(a)]
        if off:
            raise HostError(f"axes {off} are not servo on (hil host servo on); nothing moved")
        writers = [self._setpoint_writer(a) for a in trajectory.axes]
        # rows as lists of floats (the values float() gives), each axis's writer in order: set_setpoints'
        # writes without the two dicts per sample
        for positions, velocities in zip(trajectory.positions.tolist(), trajectory.velocities.tolist(), strict=True):
            for writer, q, v in zip(writers, positions, velocities, strict=True):
                writer.write(q, v)
            self.tick()
        self.run(settle)

    def move(self, target: Mapping[int, float], scale: float = 1.0, settle: float = 0.0) -> Trajectory:
        """A joint-space move, planned and pre-tested first (TrajectoryError: nothing moves)."""
        traj = self.plan_move(target, scale)
        self.play(traj, settle)
        return traj

    def move_cartesian(self, pose: Pose, settle: float = 0.0, **limits: float) -> Trajectory:
        traj = self.plan_cartesian(pose, **limits)
        self.play(traj, settle)
        return traj

    def step(self, target: Mapping[int, float], duration: float) -> Trajectory:
        """A step command: the setpoints jump to ``target`` now and are held for ``duration`` s."""
        traj = step(self.start_positions(target), target, self.limits, self.period, duration)
        off = [a for a in traj.axes if not self.servo_is_on(a)]
        if off:
            raise HostError(f"axes {off} are not servo on; nothing moved")
        self.set_setpoints(traj.final)
        self.run(duration)
        return traj

    # ------------------------------------------------------------------ logging
    def start_log(self, signals: Sequence[str] | None = None) -> SignalLogger:
        """Sample ``signals`` (default: setpoint, position, error, velocity, D/A of every axis) every instant."""
        chosen = list(signals) if signals else SignalLogger.default_signals([a.axis for a in self.system.axes])
        self.logger = SignalLogger(self.mem, self.scales, chosen, self.period)
        return self.logger

    def stop_log(self) -> SignalLogger:
        if self.logger is None:
            raise HostError("no log running")
        logger, self.logger = self.logger, None
        return logger

    # ------------------------------------------------------------------ hooks
    def add_hook(self, hook: Callable[[Host], None]) -> None:
        self._hooks.append(hook)

    def remove_hook(self, hook: Callable[[Host], None]) -> None:
        """Stop calling ``hook`` (one added with :meth:`add_hook`; no error if it is not there)."""
        with contextlib.suppress(ValueError):
            self._hooks.remove(hook)


def _check_recordable(system: System) -> None:
    if not system.bus.emulated:
        raise ConfigError("recording needs the emulated bus (use python-can's can.logger on a real one)")


def _fresh(path: Path) -> Path:
    """``path`` for a new recording: its folder made, an old log removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    return path
