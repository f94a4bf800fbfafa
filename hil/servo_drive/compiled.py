"""The drive's steady state in hil/servo_drive/_loop.c: :class:`CompiledDriveLoop` runs ServoDrive's steps there.

Where it holds, a lock-step drive spends its samples in C: operation enabled in an analog mode (the D/A
code is the current or the speed command: the seed's wiring), NMT operational, no alarm and no held
cause, no SDO transfer, no heartbeat consumer, parameters applied, the shaft on the ``mech`` segment of
its own ring-transport bus. :meth:`CompiledDriveLoop.run` checks that before each batch, sets the loop's
constants and state from the Python objects, runs up to 256 SYNCs and copies the state back. A step the
loop does not take (any other frame, an alarm found, a timer of the Python path, a frame delayed or two
at one instant) goes back with its frames untouched, and ServoDrive's own step does it. The frames,
values and instants are the Python path's, bit for bit (tests/servo_drive/test_drive_compiled.py runs
both on one bus).
"""

from __future__ import annotations

import logging
import math
import struct
from typing import TYPE_CHECKING, Any

from hil import compiled, futex
from hil.bus import wire
from hil.bus.client import HilBus
from hil.bus.shm import NEVER, WAKES
from hil.canopen.node import HEARTBEAT_TIME, SDO_IDLE, TIME_EPS, NmtState
from hil.canopen.pdo import INHIBIT_UNIT
from hil.canopen.protocol import FunctionCode, State
from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB
from hil.loopstats import LoopStats, record_rows
from hil.plant.link import SEGMENT as MECH_SEGMENT
from hil.servo_drive import amplifier as amp_module
from hil.servo_drive import node as node_module
from hil.servo_drive import objects as o
from hil.servo_drive.link import SegmentLink

if TYPE_CHECKING:
    from collections.abc import Callable

    from hil.servo_drive.drive import ServoDrive

log = logging.getLogger(__name__)

#: hil/servo_drive/_loop.c (None: not built, or HIL_PURE_PYTHON)
_loop = compiled.load("hil.servo_drive._loop")

#: the objects the loop changes, by the names of the loop's value slots (_loop.VALUES)
LIVE_KEYS = {"position": o.K_POSITION_ACTUAL, "encoder": o.K_ENCODER_COUNTER, "velocity": o.K_VELOCITY_ACTUAL,
             "speed_monitor": o.K_SPEED_MONITOR, "torque": o.K_TORQUE_ACTUAL, "current": o.K_CURRENT_ACTUAL,
             "current_monitor": o.K_CURRENT_MONITOR, "statusword": o.K_STATUSWORD, "analog": o.K_ANALOG_COMMAND}
#: the modes the loop runs: the analog command is the current (or the speed) command
ANALOG_MODES = (o.Mode.ANALOG_CURRENT, o.Mode.NO_MODE, o.Mode.ANALOG_SPEED)
INTEGER_FORMATS = "bBhHiIqQ"


class CompiledDriveLoop:
    """Runs a :class:`~hil.servo_drive.drive.ServoDrive`'s steady-state steps in ``_loop.DriveLoop``."""

    def __init__(self, drive: ServoDrive, port: Any, can_gseg: int, mech_gseg: int,
                 late_after: float = math.inf) -> None:
        assert _loop is not None
        self.drive = drive
        self.late_after = late_after  # a sample ending this long after its SYNC is late (the LoopStats' figure)
        self.port = port
        self.can_gseg = can_gseg
        self.mech_gseg = mech_gseg
        self._slots = {key: k for k, key in enumerate(LIVE_KEYS[name] for name in _loop.VALUES)}
        self._done = (_loop.R_BATCH, _loop.R_UNTIL)
        self.loop = _loop.DriveLoop(base=port.shared.base, index=port.index, tid=futex.thread_id(), never=NEVER)
        c = self.loop
        c.wakes_flag = WAKES
        c.reject_flags = wire.EXTENDED | wire.REMOTE | wire.ERROR_FRAME | wire.FD
        c.shaft_reject_flags = wire.EXTENDED | wire.REMOTE | wire.ERROR_FRAME
        c.mech_gseg, c.can_gseg = mech_gseg, can_gseg
        c.shaft_id = drive.link._shaft_id
        c.nmt_byte = NmtState.OPERATIONAL.value
        c.slice, c.time_eps, c.lsb = drive.SLICE, TIME_EPS, LSB
        c.two_pi, c.rpm_per_rad_s = amp_module.TWO_PI, amp_module.RPM_PER_RAD_S
        c.warning_fraction = node_module.WARNING_FRACTION
        c.torque_reached_fraction = node_module.TORQUE_REACHED_FRACTION
        c.code_min, c.code_max, c.monitor_max = CODE_MIN, CODE_MAX, amp_module.MONITOR_MAX
        c.counter_modulus = o.COUNTER_MODULUS
        c.sw_internal_limit, c.sw_warning = node_module.SW_INTERNAL_LIMIT, node_module.SW_WARNING
        c.sw_target_reached = node_module.SW_TARGET_REACHED
        self.last_obstacle: str | None = "not run yet"  # why the last batch did not run (None: it ran)
        self.steps = 0  # steps run in C (and handed back) so far: the loop's figures
        self.handed = 0

    @classmethod
    def build(cls, drive: ServoDrive, late_after: float = math.inf) -> CompiledDriveLoop | None:
        """The compiled loop for ``drive``, or None where only the Python path runs."""
        bus = drive.bus
        if _loop is None or not isinstance(bus, HilBus) or drive.timebase is not bus:
            return None
        port = bus.loop_port()
        link = drive.link
        if port is None or not isinstance(link, SegmentLink) or link.channel != MECH_SEGMENT or link.bus is not bus:
            return None
        can_gseg, mech_gseg = bus.segment_id(None), bus.segment_id(MECH_SEGMENT)
        if can_gseg is None or mech_gseg is None:
            return None
        return cls(drive, port, can_gseg, mech_gseg, late_after)

    # -- the steady state ----------------------------------------------------------------------
    def _routes(self) -> list[tuple[int, tuple[int, int, bool], int]] | None:
        """(kind, route, flags) of each frame the loop may send; None where the loop cannot send them."""
        drive = self.drive
        assert _loop is not None and isinstance(drive.link, SegmentLink)
        torque = drive.link._torque
        routes = [(_loop.K_TORQUE, (self.mech_gseg, torque.arbitration_id, False), wire.frame_flags(torque))]
        if drive._next_heartbeat is not None:
            routes.append((_loop.K_HEARTBEAT, (self.can_gseg, FunctionCode.HEARTBEAT + drive.node_id, False), 0))
        for n, tpdo in enumerate(drive.tpdos):
            if tpdo.valid:
                if n >= _loop.MAX_TPDO or tpdo.frame is None or tpdo.frame.is_fd:
                    return None
                routes.append((_loop.K_TPDO + n, (self.can_gseg, tpdo.cob_id, False), 0))
        return routes

    def obstacle(self) -> str | None:
        """Why the drive is not in the state the loop runs (None: it is; checked before each batch)."""
        d = self.drive
        if not d.started or d.nmt is not NmtState.OPERATIONAL or d.state is not State.OPERATION_ENABLED:
            return f"NMT {d.nmt.name}, {d.state.name}"
        if d._mode not in ANALOG_MODES or d._motion_mode:
            return f"mode {d._mode.name}"
        if d._params_dirty or d.held or d.causes or d.alarms:
            return "parameters to apply, or an alarm"
        if d._calls or d._free_next is not None or not d._sync_seen:
            return "calls queued, or no SYNC yet"
        if d.sdo.state is not SDO_IDLE:
            return "an SDO transfer"
        if d.heartbeat_consumer.table:
            return "a heartbeat consumer"
        if d._filtered_generation != d.listen_generation or d._dt <= 0:
            return "filters or the cycle period to update"
        if d._next_heartbeat is not None and d.store.get_int(HEARTBEAT_TIME) <= 0:
            return "a heartbeat time of 0"
        if any(r.latched is not None for r in d.rpdos if r is not self._command_rpdo()):
            return "an RPDO latched (not the analog command's)"
        if d.amplifier.position_shift != d.motion.shift:
            return "a homing shift to apply"
        return None

    def _command_rpdo(self) -> Any:
        """The synchronous RPDO that maps the analog command alone (the loop takes it; any other RPDO's frame
        is the Python path's), or None."""
        return next((r for r in self.drive._sync_rpdos if r.keys == (o.K_ANALOG_COMMAND,)), None)

    def run(self, until: float | None, on_sample: Callable[[float], None] | None, loop: LoopStats | None) -> bool:
        """Steps in the loop; False when the next step is the Python path's to run."""
        obstacle = self.obstacle()
        routes = self._routes() if obstacle is None else None
        if obstacle is None and routes is None:
            obstacle = "a TPDO the loop cannot send"
        port, c = self.port, self.loop
        if obstacle is None and not self._to_loop():
            obstacle = "a TPDO mapping the loop cannot pack"
        got = port.hand_to_loop([route for _, route, _ in routes]) if obstacle is None and routes is not None else None
        if obstacle is None and got is None:
            obstacle = "frames queued for the Python path"
        if obstacle != self.last_obstacle:
            self.last_obstacle = obstacle
            log.debug("drive %d: %s", self.drive.node_id, obstacle or "compiled steps")
        if got is None:
            return False
        assert routes is not None and _loop is not None
        targets, generation = got
        for (kind, route, flags), frame_targets in zip(routes, targets, strict=True):
            c.route(kind, frame_targets, route[1], flags)
        try:
            reason = c.run(until, port._alive, generation, self.drive)
        finally:
            self._from_loop(routes, targets, generation)
        rows = c.rows()
        if loop is not None or on_sample is None:
            record_rows(rows, loop, None)
        else:
            for instant, *_ in rows:
                on_sample(instant)
        if reason == _loop.R_STEP:  # where: a line of hil/servo_drive/_loop.c (a maintainer's clue)
            log.debug("drive %d: a step handed back at _loop.c:%d", self.drive.node_id, c.why_line)
        return reason in self._done

    def _to_loop(self) -> bool:
        """Set the loop's constants and state from the drive; False where a TPDO's mapping is not one it packs."""
        assert _loop is not None
        d, c = self.drive, self.loop
        p, amp, link, values = d.p, d.amplifier, d.link, d.store.values
        c.held_ns = self.port.now_ns()
        for n in range(_loop.MAX_TPDO):
            tpdo = d.tpdos[n] if n < len(d.tpdos) else None
            if tpdo is None or not tpdo.valid:
                c.tpdo(n, None)
                continue
            live = self._live_fields(tpdo)
            if live is None:
                return False
            c.tpdo(n, tpdo.trans_type, tpdo.nbytes, tpdo.event_timer / 1000.0 if tpdo.event_timer else None,
                   tpdo.inhibit_time * INHIBIT_UNIT if tpdo.inhibit_time else None, tpdo.pack_values(values), live)
            c.tpdo_state(n, (tpdo.sync_count, tpdo.next_event, tpdo.inhibit_until, tpdo.pending, tpdo.last_sent))
        rpdo = self._command_rpdo()
        c.rpdo_cob = rpdo.cob_id if rpdo is not None else -1
        c.rpdo_size = rpdo.nbytes if rpdo is not None else 0
        c.rpdo_event_s = rpdo.event_s if rpdo is not None else 0.0
        c.rpdo_deadline = rpdo.deadline if rpdo is not None else math.inf
        c.has_latched = rpdo is not None and rpdo.latched is not None
        c.latched = int(rpdo.latched[0]) if rpdo is not None and rpdo.latched is not None else 0
        others = [r.deadline for r in d._watched_rpdos if r is not rpdo]
        c.other_due = min(others, default=math.inf)
        c.sync_cob = d._sync_cob
        c.values = tuple(int(values[key]) for key in LIVE_KEYS.values())
        speed_target = d._mode is o.Mode.ANALOG_SPEED
        c.speed_target_mode, c.speed_mode = speed_target, d._mode in node_module.SPEED_MODES
        c.analog_scale = p.analog_speed_scale if speed_target else p.analog_current_scale
        c.command_timeout, c.sync_loss_rule = p.command_timeout, bool(p.command_timeout)
        c.sync_loss_span = d._sync_loss_span
        c.heartbeat_period = d.store.get_int(HEARTBEAT_TIME) / 1000.0
        c.next_heartbeat = math.inf if d._next_heartbeat is None else d._next_heartbeat
        word = d._state_bits | node_module.SW_REMOTE
        c.base_word = word | node_module.SW_VOLTAGE_ENABLED if p.main_power else word
        c.main_power = bool(p.main_power)
        c.velocity_window = float(values[o.K_VELOCITY_WINDOW])
        c.dt, c.alpha, c.counts_per_rev = amp.dt, amp._alpha, float(amp._counts_per_rev)
        c.shaft_lost_syncs, c.position_shift = float(amp._shaft_lost_syncs), float(amp.position_shift)
        for name in ("max_speed", "speed_kp", "speed_ki", "peak_current", "overcurrent_threshold",
                     "overspeed_threshold", "following_error_threshold", "torque_constant", "rated_current",
                     "speed_monitor_scale"):
            setattr(c, name, float(getattr(p, name)))
        c.following_error_time = float(p.following_error_time)
        c.late_after = self.late_after
        for name, owner, attr in self._state():
            setattr(c, name, getattr(owner, attr))
        latest = link._latest
        c.has_latest = latest is not None
        if latest is not None:
            c.latest_angle, c.latest_velocity = latest
        c.has_last_sync = d._last_sync is not None
        c.last_sync = d._last_sync or 0.0
        return True

    def _from_loop(self, routes: list[tuple[int, tuple[int, int, bool], int]], targets: list[Any],
                   generation: int) -> None:
        assert _loop is not None
        d, c, port = self.drive, self.loop, self.port
        port.resume(c.held_ns)
        d._now = c.held_ns / 1e9
        by_kind = {kind: (route, flags, frame_targets) for (kind, route, flags), frame_targets in
                   zip(routes, targets, strict=True)}
        outbox = []
        for kind, data in c.take_outbox():
            (gseg, arb, _), flags, frame_targets = by_kind[kind]
            outbox.append((frame_targets, gseg, arb, flags, len(data), data))
        due, later = c.held()
        port.take_back(outbox, generation, due, later)
        for name, owner, attr in self._state():
            setattr(owner, attr, getattr(c, name))
        values = d.store.values
        for key, value in zip(LIVE_KEYS.values(), c.values, strict=True):
            values[key] = value
        link = d.link
        link._latest = (c.latest_angle, c.latest_velocity) if c.has_latest else None
        if c.has_last_sync:
            d._last_sync = c.last_sync
        d._next_heartbeat = None if c.next_heartbeat == math.inf else c.next_heartbeat
        rpdo = self._command_rpdo()
        if rpdo is not None:
            rpdo.deadline = c.rpdo_deadline
            rpdo.latched = (c.latched,) if c.has_latched else None
        for n, tpdo in enumerate(d.tpdos[:_loop.MAX_TPDO]):
            if tpdo.valid:
                tpdo.sync_count, tpdo.next_event, tpdo.inhibit_until, tpdo.pending, tpdo.last_sent = c.tpdo_state(n)
                tpdo.seen = None
        d._dynamic_bits = c.dynamic_bits
        amp = d.amplifier
        amp.limited = bool(c.limited)
        self.steps, self.handed = c.steps, c.handed

    def _live_fields(self, tpdo: Any) -> tuple[tuple[int, int, bool, int], ...] | None:
        """(offset, size, signed, value slot) of each mapped object the loop changes; None where one of them is
        not mapped as an integer."""
        fields = []
        offset = 0
        for entry in tpdo.entries:
            fmt = entry.dtype.fmt or ""
            size = struct.calcsize("<" + fmt)
            slot = self._slots.get(entry.key)
            if slot is not None:
                if fmt not in INTEGER_FORMATS:
                    return None
                fields.append((offset, size, fmt.islower(), slot))
            offset += size
        return tuple(fields)

    def _state(self) -> tuple[tuple[str, Any, str], ...]:
        """(the loop's member, the object, its attribute) of the state the loop keeps while it runs."""
        d, amp, link, counters = self.drive, self.drive.amplifier, self.drive.link, self.drive.counters
        return (("current", amp, "current"), ("current_command", amp, "current_command"),
                ("speed_command", amp, "speed_command"), ("integral", amp, "integral"),
                ("velocity_rpm", amp, "velocity_rpm"), ("last_angle", amp, "last_angle"),
                ("following_count", amp, "following_count"), ("link_frames", link, "frames"),
                ("link_frames_seen", link, "_frames_seen"), ("link_quiet", link, "quiet"),
                ("syncs_since_command", d, "_syncs_since_command"), ("c_frames", counters, "frames"),
                ("c_syncs", counters, "syncs"), ("c_rpdos", counters, "rpdos"), ("c_tpdos", counters, "tpdos"),
                ("c_dac_clamped", d.drive_counters, "dac_clamped"))


__all__ = ["ANALOG_MODES", "LIVE_KEYS", "CompiledDriveLoop"]

