"""The UNIQ card's voltage control and its regeneration routine (seed 002 §5.2, §7.2, §7.3).

**Voltage control (§5.2).** No current feedback: "the net PWM signal is simply the sum of the
velocity-dependent and torque-dependent terms". The card works in integers on the dual-port RAM's
words, ``tau`` (torque command) and ``w`` (velocity command), both signed 16-bit::

    w_term = (kv * w) / 2^16        counts: cancels the back-EMF at the commanded velocity
    t_term = (kt * tau) / 2^16      counts: the holding torque; kt puts the motor limit at ~24
                                    counts at zero velocity (§7.2)

with C's division (truncation toward zero). The count is the sum, clamped
to 0..255 (motoring: ``|sum|``, the direction its sign).

**Regeneration (§3.3, §7.3).** When the sum opposes the torque command the motor delivers power:
the card switches the bridge from torquing to braking and the returned power into the load
resistors (``regen``). The braking bridge shorts the pair for ``pwm/255`` of a period, so its mean
voltage is ``(1 - pwm/255) V``: the same sum needs the complementary count ``255 - |sum|``. The
two routines differ for small torque commands that oppose the velocity command ("current
regeneration" as the delivered firmware tests it):

* ``SEED``, the delivered firmware as §7.3 describes it: "during current regeneration, if the
  torque command is small enough [``|tau| < tau_small``], the second term is computed as being
  proportional to the commanded torque and inversely proportional to the velocity command"::

      pwm = (kr * |tau|) / |w| + |t_term|      (integer divisions)

  so "the PWM command actually decreases as the size of the velocity command increases" and
  "due to discretization errors, a small torque command may make the PWM signal small or even
  zero": with ``kr * |tau| < |w|`` and ``|t_term| < 1`` both truncate to 0, the braking bridge
  never closes and the amplifier drops out (no torque at all) whenever the torque command turns
  against the motion (Fig. 7).
* ``FIXED``: the sum and its complementary count there too (the "modest changes to the PWM
  equations", §7.3).

A plain module like :mod:`firmware_models.uniq_current` (the same :class:`PwmCommand`, and the same
:meth:`step_values` tuple of it for the card's 8 kHz path).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from firmware_models.uniq_current import PWM_MAX, PwmCommand, PwmValues

Q16 = 1 << 16


class RegenRoutine(Enum):
    SEED = "seed"  # §7.3 as delivered: dropouts
    FIXED = "fixed"


def _div(a: int, b: int) -> int:
    """C's integer division: truncation toward zero."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


@dataclass(frozen=True, slots=True)
class VoltageLoopParams:
    """Integer gains in the card's units: counts per raw word, Q16."""

    kv: int  # counts per velocity-command LSB, Q16
    kt: int  # counts per torque-command LSB, Q16
    kr: int  # the SEED regeneration term: counts * (velocity LSB) / (torque LSB)
    tau_small: int  # torque-command LSBs: below this the SEED routine takes its regeneration branch
    tau_limit: int  # torque-command LSBs: the motor limit
    routine: RegenRoutine = RegenRoutine.SEED

    def __post_init__(self) -> None:
        for name in ("kv", "kt", "kr", "tau_small", "tau_limit"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 0 <= value < (1 << 31)):
                raise ValueError(f"voltage loop {name} must be an integer 0..2^31-1, got {value!r}")

    @classmethod
    def from_motor(cls, *, ke: float, resistance_loop: float, kt: float, v_bus: float, gear: float,
                   torque_lsb: float, velocity_lsb: float, tau_limit: float, kr: int = 1,
                   tau_small: float = 20.0, routine: RegenRoutine = RegenRoutine.SEED) -> VoltageLoopParams:
        """Gains from the motor: ``kv`` = back-EMF counts per commanded joint velocity; ``kt`` = the
        stall counts ``255 R i / V_bus`` per commanded joint torque, so the limit lands at ~24 counts
        (§7.2). ``torque_lsb``/``velocity_lsb`` are the dual-port words' scales (N·m, rad/s at the
        joint); ``tau_small`` and ``tau_limit`` are in N·m at the joint."""
        kv = PWM_MAX * ke * gear / v_bus * velocity_lsb
        kt_counts = PWM_MAX * resistance_loop / (kt * gear * v_bus) * torque_lsb
        return cls(round(kv * Q16), round(kt_counts * Q16), kr, round(tau_small / torque_lsb),
                   round(tau_limit / torque_lsb), routine)


class VoltageLoop:
    """§5.2 voltage control with the selectable §7.3 regeneration routine."""

    def __init__(self, params: VoltageLoopParams) -> None:
        self.p = params

    def step(self, torque_command: int, velocity_command: int) -> PwmCommand:
        """Raw dual-port words in, the PWM command out (see the module docstring)."""
        return PwmCommand(*self.step_values(torque_command, velocity_command))

    def step_values(self, torque_command: int, velocity_command: int) -> PwmValues:
        """:meth:`step`'s command as a plain tuple (the card's 8 kHz path: no object per sample)."""
        p = self.p
        limit = abs(torque_command) > p.tau_limit
        tau = max(-p.tau_limit, min(p.tau_limit, int(torque_command)))
        w = int(velocity_command)
        t_term = _div(p.kt * tau, Q16)
        if tau * w < 0 and p.routine is RegenRoutine.SEED and abs(tau) < p.tau_small:
            count = min(PWM_MAX, p.kr * abs(tau) // abs(w) + abs(t_term))
            return count, w < 0, True, limit, False
        total = _div(p.kv * w, Q16) + t_term
        count = min(PWM_MAX, abs(total))
        sat = abs(total) > PWM_MAX
        if total * tau < 0:
            return PWM_MAX - count, total < 0, True, limit, sat
        return count, total < 0 and count > 0, False, limit, sat
