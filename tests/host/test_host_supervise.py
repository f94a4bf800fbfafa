"""Supervision: a killed card shows in hil status, its drive faults, the other axes keep running,
and the restart policy brings it back with its algorithm downloaded again."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.host.processes import alive
from hil.host.session import Host
from hil.host.status import collect
from hil.host.system import load_system
from hil.joint_card.image import build_image

pytestmark = pytest.mark.slow

COMMAND_TIMEOUT_ALARM = 5  # docs/drive.md: no command for 0x200A SYNCs (50 by default)


def card3_shown(name: str) -> bool:
    st = collect(name, probe=0.0)
    node = st.node("card3")
    killed = any(e["node"] == "card3" and "SIGKILL" in e["what"] for e in st.events)
    return (not node.alive) or killed or st.card(3).stale


@pytest.mark.timeout(240)
def test_killed_card_is_reported_its_drive_faults_others_run_and_it_comes_back(run_dir: object) -> None:
    system = load_system("scara", name=f"kill{os.getpid()}")
    ax3 = system.axis(3)
    assert ax3.firmware is not None
    crc3 = int.from_bytes(build_image(ax3.firmware.model, ax3.firmware.params, system.sample_period)[-4:], "little")
    with Host.up(system) as host:
        assert host.launcher is not None
        host.servo_on()
        host.run(0.2)
        assert all(host.servo_is_on(a) for a in (1, 2, 3, 4))
        assert host.card_status(3).algorithm_crc == crc3
        card3 = host.launcher.node("card3")
        old_pid = card3.pid
        assert old_pid is not None
        before = {a: host.card_status(a).sample_counter for a in (1, 2, 4)}
        t_kill = host.instant
        os.kill(old_pid, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while alive(old_pid) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not alive(old_pid)

        # 1. hil status shows it within 3 heartbeat periods (bus time)
        shown = None
        while host.instant <= t_kill + 3 * system.heartbeat:
            if card3_shown(system.name):
                shown = host.instant
                break
            host.tick()
        assert shown is not None, "the killed card did not show in hil status within 3 heartbeat periods"

        # 2. its drive goes to FAULT within its command timeout (50 SYNCs) and says so by EMCY
        timeout = 50 * system.sample_period
        host.run_until(lambda: any(e.alarm == COMMAND_TIMEOUT_ALARM for e in host.nodes[ax3.drive_node].emcys),
                       timeout + 0.01, "drive 3 command-timeout EMCY")
        emcy = next(e for e in host.nodes[ax3.drive_node].emcys if e.alarm == COMMAND_TIMEOUT_ALARM)
        assert t_kill < emcy.time <= t_kill + timeout + 2 * system.sample_period, (t_kill, emcy)

        # 3. the other axes keep running: counters advance, servos on, no drive fault
        host.run(0.05)
        for a in (1, 2, 4):
            st = host.card_status(a)
            assert st.sample_counter - before[a] >= round((host.instant - t_kill) / system.sample_period) - 2
            assert host.servo_is_on(a) and not host.drive_faulted(a), a
        assert not any(e.node != ax3.drive_node for w in host.nodes.values() for e in w.emcys)

        # 4. the restart policy brings card 3 back, its algorithm downloaded again, its drive reset and on
        dead_counter = host.card_status(3).sample_counter  # the dead card's last status stays in memory
        restarted = [False]  # once a status of the new card was seen (its counter started again from 0)

        def back() -> bool:
            st = host.card_status(3)
            # the new card's counter may pass the dead one's before it is switched on again (a loaded
            # machine re-attaches slowly while the clock runs): it is enough to have seen it start over
            restarted[0] = restarted[0] or st.sample_counter < dead_counter
            return (card3.restarts == 1 and card3.pid != old_pid and restarted[0]
                    and host.servo_is_on(3) and st.algorithm_crc == crc3)

        host.run_until(back, 30.0, "card 3 restarted and re-attached", wall_timeout=90.0)
        events = [e.what for e in host.launcher.events if e.node == "card3"]
        assert any("SIGKILL" in e for e in events) and any("re-attached" in e for e in events), events
        assert alive(card3.pid or 0)

        # hil status (the command) agrees
        out = subprocess.run([sys.executable, "-m", "hil.cli.main", "status", system.name, "--json"],
                             capture_output=True, text=True, timeout=60)
        status = json.loads(out.stdout)
        node = next(n for n in status["nodes"] if n["name"] == "card3")
        assert node["alive"] and node["restarts"] == 1
        assert [c["state"] for c in status["cards"]] == ["RUNNING"] * 4
    assert not any(alive(n.pid) for n in host.launcher.nodes if n.pid)
