"""The CiA 402 motion modes the drive closes itself: pp, pv, tq, homing and csp (IEC 61800-7-201).

:class:`Motion` turns the mode's objects into the speed target of the drive's speed loop (position
modes: a P position loop on the plant's shaft plus the set-point's velocity as feed-forward) or the
current target (profile torque), once per drive cycle, and keeps the mode's statusword bits (10
target reached, 12 and 13 mode specific). The analog modes, csv and cst stay in
:mod:`hil.servo_drive.node` (their per-SYNC path is the system's and is not touched).

Units: positions in encoder counts (0x6064), velocities in rpm (0x606C), accelerations in rpm/s,
torque in per mille of rated torque. Controlword events (new set-point, homing start) come from the
node when the controlword is written (:meth:`Motion.controlword`), so an SDO master's short pulse
of bit 4 between two cycles is not lost.

Contracts (docs/drive.md "Modes"):

* pp (1): a rising edge of bit 4 takes 0x607A (absolute, or with bit 6 relative to the last target)
  and sets bit 12 (set-point acknowledge) until bit 4 falls, both shown when it is written; with
  bit 5 the move changes at once, without it a set-point given during a move is buffered and started
  when the move ends; bit 10
  when the profile has ended and the position is within 0x6067 for 0x6068 ms; halt (bit 8) stops
  on 0x6084 and holds; bit 10 then shows standstill;
* pv (3): 0x60FF reached on 0x6083/0x6084; bit 10 within 0x606D of the target, bit 12 speed zero;
  halt ramps to 0;
* tq (4): 0x6071 reached with the slope 0x6087; bit 10 when the ramp is at the target; halt ramps to 0;
* homing (6): bit 4 rising starts 0x6098: 35 and 37 take the current position as the home position
  (0x6064 := 0x607C) at once; 33 / 34 move at 0x6099:2 negative / positive (0x609A) to the next
  encoder index pulse (one per motor revolution), whose position becomes 0x607C, then stop; bits
  13 12 10: 0 0 1 not started or interrupted (bit 4 fell, halt), 0 0 0 in progress, 0 1 0 attained
  while stopping, 0 1 1 done, 1 0 0 error (a method not supported);
* csp (8): 0x607A each cycle, the difference of two targets as the velocity feed-forward; bit 12
  follows the command; bit 10 within 0x6067; halt holds the position where it began.
"""

from __future__ import annotations

import math
from enum import IntEnum

from hil.canopen.od import Value
from hil.canopen.protocol import Controlword, Statusword
from hil.servo_drive import objects as o
from hil.servo_drive.objects import Mode
from hil.servo_drive.params import DriveParams
from hil.servo_drive.profiles import Trapezoid, ramp

NEW_SETPOINT = 1 << 4  # pp: new set-point; homing: start
CHANGE_IMMEDIATELY = 1 << 5
RELATIVE = 1 << 6
HALT = int(Controlword.HALT)
TARGET_REACHED = int(Statusword.TARGET_REACHED)
BIT12 = 1 << 12  # pp: set-point acknowledge; pv: speed zero; homing: attained; csp: follows the command
BIT13 = 1 << 13  # homing: error
MODE_BITS = TARGET_REACHED | BIT12 | BIT13  # the statusword bits a motion mode defines (bits 10, 12, 13)
#: homing methods (0x6098): the current position is home (35: CiA 402 before 2016, 37: today) and the
#: index pulse in the negative (33) or positive (34) direction
HOME_HERE = (35, 37)
HOME_INDEX = {33: -1.0, 34: 1.0}
HOMING_METHODS = (*sorted(HOME_INDEX), *HOME_HERE)
MOTION_MODES = (Mode.PROFILE_POSITION, Mode.PROFILE_VELOCITY, Mode.PROFILE_TORQUE, Mode.HOMING,
                Mode.CYCLIC_SYNC_POSITION)
PP, PV, TQ, HM, CSP = MOTION_MODES
Values = dict[tuple[int, int], Value]
K_TARGET_POSITION = (o.TARGET_POSITION, 0)
K_PROFILE_VELOCITY, K_PROFILE_ACCEL, K_PROFILE_DECEL = (o.PROFILE_VELOCITY, 0), (o.PROFILE_ACCELERATION, 0), \
    (o.PROFILE_DECELERATION, 0)
K_TORQUE_SLOPE, K_HOMING_METHOD, K_HOME_OFFSET = (o.TORQUE_SLOPE, 0), (o.HOMING_METHOD, 0), (o.HOME_OFFSET, 0)
K_ZERO_SPEED, K_HOMING_ACCEL = (o.HOMING_SPEEDS, 2), (o.HOMING_ACCELERATION, 0)
K_POSITION_WINDOW, K_POSITION_WINDOW_TIME = (o.POSITION_WINDOW, 0), (o.POSITION_WINDOW_TIME, 0)


class Homing(IntEnum):
    """Where a homing run is: not started or interrupted, searching, stopping, done, failed."""

    IDLE = 0
    SEARCHING = 1
    STOPPING = 2
    DONE = 3
    ERROR = 4


#: the statusword bits 13, 12, 10 of each homing state (while searching: none)
HOMING_BITS = {Homing.IDLE: TARGET_REACHED, Homing.SEARCHING: 0, Homing.STOPPING: BIT12,
               Homing.DONE: TARGET_REACHED | BIT12, Homing.ERROR: BIT13}


class Motion:
    """The set-points of the drive's own motion modes, stepped once per cycle."""

    def __init__(self) -> None:
        self.p = DriveParams()
        self.dt = 1e-3
        self.profile = Trapezoid()
        self.bits = 0
        self.shift = 0  # counts added to the encoder's position: 0x6064 = raw + shift (homing sets it)
        self.reset()

    def configure(self, p: DriveParams, dt: float) -> None:
        self.p, self.dt = p, dt

    def reset(self) -> None:
        """A new mode or OPERATION ENABLED entered: the set-points start from the actual state."""
        self.fresh = True
        self.target: float | None = None  # pp: the active target (counts)
        self.buffered: float | None = None  # pp: the next one (no change-set-immediately)
        self.last_target = 0.0  # pp relative moves: the last target given
        self.acknowledged = False
        self.in_window = 0  # cycles the position has been within the window
        self.velocity = 0.0  # pv: the ramped velocity (rpm); homing: its search velocity
        self.torque = 0.0  # tq: the ramped torque (per mille)
        self.last_csp: float | None = None
        self.hold: float | None = None  # csp halt: the position held
        self.homing = Homing.IDLE
        self.method = 0
        self.start_turn: int | None = None
        self.bits = 0

    # --- unit conversions -------------------------------------------------------------------------
    def _counts_per_s(self, rpm: float) -> float:
        return rpm * self.p.counts_per_rev / 60.0

    def _rpm(self, counts_per_s: float) -> float:
        return counts_per_s * 60.0 / self.p.counts_per_rev

    # --- controlword events (when it is written) --------------------------------------------------
    def controlword(self, mode: Mode, value: int, previous: int, values: Values) -> None:
        rising = value & NEW_SETPOINT and not previous & NEW_SETPOINT
        falling = previous & NEW_SETPOINT and not value & NEW_SETPOINT
        if mode is PP:
            if rising:
                target = float(values[K_TARGET_POSITION])
                if value & RELATIVE:
                    target += self.last_target if self.target is not None or self.buffered is not None else \
                        self.profile.position
                self.last_target = target
                if self.target is None or value & CHANGE_IMMEDIATELY or self._settled():
                    self.target, self.buffered, self.in_window = target, None, 0
                    self.bits &= ~TARGET_REACHED  # a new move: reached again only in its window
                else:
                    self.buffered = target
                self.acknowledged = True
                self.bits |= BIT12
            elif falling:
                self.acknowledged = False
                self.bits &= ~BIT12
        elif mode is HM:
            if rising:
                method = int(values[K_HOMING_METHOD])
                self.homing = Homing.SEARCHING if method in HOMING_METHODS else Homing.ERROR
                self.method = method
                self.start_turn = None
                self.velocity = 0.0
            elif falling and self.homing in (Homing.SEARCHING, Homing.STOPPING):
                self.homing = Homing.IDLE  # interrupted
            self.bits = HOMING_BITS[self.homing]  # shown at once: the start is taken when it is written

    def _settled(self) -> bool:
        return self.target is not None and self.profile.position == self.target and self.profile.at_rest

    # --- every cycle --------------------------------------------------------------------------------
    def targets(self, mode: Mode, values: Values, controlword: int, position: int,
                velocity: float) -> tuple[float | None, float]:
        """(speed target rpm or None, current target A) of ``mode``; the mode's statusword bits in
        :attr:`bits`. ``position`` is 0x6064 (counts), ``velocity`` 0x606C (rpm) of this cycle."""
        halt = bool(controlword & HALT)
        if self.fresh:
            self.fresh = False
            self.profile.reset(float(position), self._counts_per_s(velocity) if mode is not CSP else 0.0)
            self.velocity = velocity
            self.torque = 0.0
            self.last_csp = None
        if mode is PV:
            return self._pv(values, halt, velocity), 0.0
        if mode is TQ:
            return None, self._tq(values, halt)
        if mode is CSP:
            return self._csp(values, halt, position), 0.0
        if mode is HM:
            return self._homing(values, halt, position, velocity), 0.0
        return self._pp(values, halt, position, velocity), 0.0

    def _position_loop(self, setpoint: float, feed_forward: float, position: int) -> float:
        """Speed target [rpm]: the set-point's velocity plus Kp times the position error."""
        return self._rpm(feed_forward + self.p.position_kp * (setpoint - position))

    def _window(self, error: float, values: Values) -> bool:
        """Within 0x6067 for 0x6068 ms (counted in cycles)."""
        if abs(error) <= values[K_POSITION_WINDOW]:  # type: ignore[operator]
            self.in_window += 1
        else:
            self.in_window = 0
        return self.in_window * self.dt * 1000.0 >= values[K_POSITION_WINDOW_TIME]  # type: ignore[operator]

    def _pp(self, values: Values, halt: bool, position: int, velocity: float) -> float:
        profile, dt = self.profile, self.dt
        v_max = self._counts_per_s(float(values[K_PROFILE_VELOCITY]))
        accel = self._counts_per_s(float(values[K_PROFILE_ACCEL]))
        decel = self._counts_per_s(float(values[K_PROFILE_DECEL]))
        bits = BIT12 if self.acknowledged else 0
        if halt:
            profile.stop(decel, dt)
            if profile.at_rest and abs(velocity) <= values[(o.VELOCITY_WINDOW, 0)]:  # type: ignore[operator]
                bits |= TARGET_REACHED
        else:
            target = profile.position if self.target is None else self.target
            done = profile.step(target, v_max, accel, decel, dt)
            if done and self.buffered is not None:
                self.target, self.buffered, self.in_window = self.buffered, None, 0
            elif done and self._window(target - position, values):
                bits |= TARGET_REACHED
        self.bits = bits
        return self._position_loop(profile.position, profile.velocity, position)

    def _pv(self, values: Values, halt: bool, velocity: float) -> float:
        target = 0.0 if halt else float(values[(o.TARGET_VELOCITY, 0)])
        limit = self.p.max_speed
        target = max(-limit, min(limit, target))
        self.velocity = ramp(self.velocity, target, float(values[K_PROFILE_ACCEL]),
                             float(values[K_PROFILE_DECEL]), self.dt)
        window = values[(o.VELOCITY_WINDOW, 0)]
        bits = 0
        if self.velocity == target and abs(target - velocity) <= window:  # type: ignore[operator]
            bits |= TARGET_REACHED
        if abs(velocity) <= window:  # type: ignore[operator]
            bits |= BIT12
        self.bits = bits
        return self.velocity

    def _tq(self, values: Values, halt: bool) -> float:
        target = 0.0 if halt else float(values[(o.TARGET_TORQUE, 0)])
        slope = float(values[K_TORQUE_SLOPE])
        self.torque = ramp(self.torque, target, slope, slope, self.dt)
        self.bits = TARGET_REACHED if self.torque == target else 0
        return self.torque / 1000.0 * self.p.rated_current

    def _csp(self, values: Values, halt: bool, position: int) -> float:
        target = float(values[K_TARGET_POSITION])
        if halt:
            if self.hold is None:
                self.hold = float(position)
            self.last_csp = None
            self.bits = TARGET_REACHED if self._window(self.hold - position, values) else 0
            return self._position_loop(self.hold, 0.0, position)
        self.hold = None
        feed_forward = 0.0 if self.last_csp is None else (target - self.last_csp) / self.dt
        self.last_csp = target
        self.bits = BIT12 | (TARGET_REACHED if self._window(target - position, values) else 0)
        return self._position_loop(target, feed_forward, position)

    def _homing(self, values: Values, halt: bool, position: int, velocity: float) -> float | None:
        accel = float(values[K_HOMING_ACCEL])
        window = values[(o.VELOCITY_WINDOW, 0)]
        if halt and self.homing in (Homing.SEARCHING, Homing.STOPPING):
            self.homing = Homing.IDLE  # interrupted: hold where the ramp ends
            self.profile.reset(float(position))
        if self.homing is Homing.SEARCHING and self.method in HOME_HERE:
            delta = int(values[K_HOME_OFFSET]) - position
            self.shift += delta  # 0x6064 reads the home offset here from the next cycle on
            position += delta
            self.profile.reset(float(position))
            self.homing = Homing.DONE
        elif self.homing is Homing.SEARCHING:
            turn = math.floor((position - self.shift) / self.p.counts_per_rev)  # the encoder's own turns
            if self.start_turn is None:
                self.start_turn = turn
            elif turn != self.start_turn:  # an index pulse passed: the boundary between the two turns
                self.shift = int(values[K_HOME_OFFSET]) - max(turn, self.start_turn) * self.p.counts_per_rev
                self.homing = Homing.STOPPING
            if self.homing is Homing.SEARCHING:
                speed = HOME_INDEX[self.method] * float(values[K_ZERO_SPEED])
                self.velocity = ramp(self.velocity, speed, accel, accel, self.dt)
                self.bits = 0
                return self.velocity
        if self.homing is Homing.STOPPING:
            self.velocity = ramp(self.velocity, 0.0, accel, accel, self.dt)
            self.bits = BIT12
            if self.velocity != 0.0 or abs(velocity) > window:  # type: ignore[operator]
                return self.velocity
            self.homing = Homing.DONE
            self.profile.reset(float(position))
        self.bits = HOMING_BITS[self.homing]
        self.velocity = 0.0
        return self._position_loop(self.profile.position, 0.0, position)  # hold where it stopped
