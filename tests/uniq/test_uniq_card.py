"""The UNIQ card (``hil uniq``) and its amplifier (``hil amp``) as real processes on a lock-step bus with the
real plant (tests/uniq/uniq_rig.py): the card fills its sensor structure from the amplifier's readings
every 125 µs and takes its commands from its dual-port RAM; the amplifier drives the plant over the mech
segment."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from uniq_rig import counters, rig

from hil.amplifier import GEAR_RATIO, MotorParams
from hil.memory import DriveMode, UniqFault
from hil.plant.link import TORQUE_ID_BASE, TORQUE_LAYOUT, ShaftState, shaft_frame
from hil.uniq.link import COMMAND_ID_BASE, Sensed, pack_sensed, sensed_frame
from hil.uniq.params import TORQUE_LSB, VELOCITY_LSB

ELBOW = 3


def test_card_and_amplifier_drive_the_elbow_from_the_dual_port_torque(run_dir: Path) -> None:
    with rig(run_dir, "uq") as r:
        r.mem.card(ELBOW - 1).dpram.write(torque_command=round(100.0 / TORQUE_LSB), drive_mode=DriveMode.CURRENT)
        r.plant(str(ELBOW), duration=0.1)
        r.amp(ELBOW, 0.1)
        r.card(ELBOW, 0.1)
        r.release()
        lines = r.finish()
        s = r.mem.card(ELBOW - 1).sensors.read()
    amp, card = counters(lines[f"amp{ELBOW}"]), counters(lines[f"uniq{ELBOW}"])
    # 8 kHz for 0.1 s of bus time: every card sample stored once (seq), each with a fresh sensed frame
    # once the amplifier had the plant's first shaft state (at 1 ms)
    assert s.seq == s.sample_counter == card["samples"] and 790 <= card["samples"] <= 801, (s, card)
    assert card["sensed"] == amp["commands"] == amp["periods"] and 780 <= amp["periods"] <= 800, (amp, card)
    assert amp["torque_frames"] == amp["periods"] // 8 and amp["missed_commands"] == 0 and amp["bad_frames"] == 0
    assert s.fault_status == 0, UniqFault(s.fault_status)
    # the strain gauge shows the commanded 100 N*m (the mean motor torque of the last period, times the gear)
    assert abs(s.phys.strain_torque - 100.0) < 10.0, s.phys.strain_torque
    assert abs(s.phys.bus_voltage - 80.0) < 2.0 and s.phys.motor_temperature >= 20.0
    # the elbow turned (coarse output resolver, joint side: it started at 0)
    assert 0.005 < s.phys.coarse_resolver < 0.5, s.phys.coarse_resolver
    assert 0 < s.pwm < 255 and s.regenerating == 0


def test_a_torque_above_the_motor_limit_is_clamped_and_reported(run_dir: Path) -> None:
    limit = MotorParams().torque_limit * GEAR_RATIO
    with rig(run_dir, "uql") as r:
        r.mem.card(ELBOW - 1).dpram.write(torque_command=round(1.25 * limit / TORQUE_LSB))
        with can.Bus(interface="hil", channel=f"{r.name}/mech") as listener:
            r.plant(str(ELBOW), duration=0.03)
            r.amp(ELBOW, 0.03)
            r.card(ELBOW, 0.03)
            r.release()
            lines = r.finish()
            torques = [TORQUE_LAYOUT.unpack(m.data)[0] for m in iter(lambda: listener.recv(timeout=0.5), None)
                       if m.arbitration_id == TORQUE_ID_BASE + ELBOW]
        s = r.mem.card(ELBOW - 1).sensors.read()
    assert s.fault_status & UniqFault.TORQUE_LIMIT and not s.fault_status & UniqFault.AMPLIFIER_OFF
    assert counters(lines[f"uniq{ELBOW}"])["torque_limits"] == s.sample_counter
    # what it delivers at the joint: the limit on the mean, never the request; each millisecond's mean
    # swings by tens of N*m about it, the loop feeding back its aliased 8 kHz readings (Fig. 4, §7.1)
    delivered = [GEAR_RATIO * t for t in torques[5:]]
    assert len(delivered) > 20 and abs(sum(delivered) / len(delivered) - limit) < 0.05 * limit, delivered
    assert max(delivered) < 1.25 * limit, delivered  # below the request (deterministic: lock-step)


def test_bad_frames_on_both_links_are_counted_and_stop_nothing(run_dir: Path) -> None:
    nan = float("nan")
    with rig(run_dir, "uqx") as r, can.Bus(interface="hil", channel=f"{r.name}/amp", extra_segments="mech") as evil:
        r.plant(str(ELBOW), duration=0.02)
        r.amp(ELBOW, 0.02)
        r.card(ELBOW, 0.02)
        sensed = sensed_frame(ELBOW)
        pack_sensed(sensed, Sensed(nan, 0.0, nan, 80.0, 0.0, 20.0, 0.0, True))
        for msg in (sensed,  # to the card: a NaN reading
                    can.Message(arbitration_id=COMMAND_ID_BASE + ELBOW, data=b"\x01", channel="amp"),  # too short
                    shaft_frame(ShaftState(ELBOW, nan, 1e9), channel="mech")):  # to the amplifier: no such shaft
            evil.send(msg)
        r.release()
        lines = r.finish()
        s = r.mem.card(ELBOW - 1).sensors.read()
    amp, card = counters(lines[f"amp{ELBOW}"]), counters(lines[f"uniq{ELBOW}"])
    assert card["bad_frames"] == 1 and amp["bad_frames"] == 2, (amp, card)
    assert card["samples"] == s.sample_counter > 150 and amp["commands"] == amp["periods"] > 150
    assert s.fault_status == 0 and abs(s.phys.bus_voltage - 80.0) < 1.0


@pytest.mark.parametrize("routine", ["seed", "fixed"])
def test_voltage_control_the_seed_routine_drops_out_on_a_small_opposing_torque(run_dir: Path, routine: str) -> None:
    """§7.3: a small torque against the velocity command; the delivered routine's regeneration term
    (k_r |tau| / |w|, truncated) is 0 and the braking bridge never closes; the fixed one brakes."""
    with rig(run_dir, f"uqv{routine[0]}") as r:
        r.mem.card(ELBOW - 1).dpram.write(torque_command=round(-0.5 / TORQUE_LSB), drive_mode=DriveMode.VOLTAGE,
                                          velocity_command=round(0.5 / VELOCITY_LSB))
        r.plant(str(ELBOW), duration=0.02)
        r.amp(ELBOW, 0.02)
        r.card(ELBOW, 0.02, "--routine", routine)
        r.release()
        lines = r.finish()
        s = r.mem.card(ELBOW - 1).sensors.read()
    card = counters(lines[f"uniq{ELBOW}"])
    assert card["voltage_samples"] == card["samples"] == s.sample_counter and card["current_samples"] == 0
    if routine == "seed":
        assert s.fault_status & UniqFault.REGEN_DROPOUT and s.pwm == 0 and s.regenerating == 1
        assert card["dropouts"] == card["samples"]
    else:
        assert not s.fault_status & UniqFault.REGEN_DROPOUT and s.pwm > 0 and card["dropouts"] == 0
