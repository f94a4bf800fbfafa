"""The supervisor process ``hil up`` starts: ``python -m hil.host.supervisor SYSTEM [--name NAME]``.

It starts the system (:class:`~hil.host.launcher.Launcher`), downloads every axis's firmware,
reports "up" in the state file and polls every process every 10 ms until SIGTERM or SIGINT. A
restarted card is re-attached in a thread of its own (:class:`Reattach`): once the new card has
written a status of its own, its algorithm is downloaded again and its drive reset. The polling
goes on meanwhile, so a second failure is seen at the next poll, whatever the re-attach waits for.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable

from hil.errors import ConfigError, HilError
from hil.host.axes import servo_reset
from hil.host.launcher import POLL_INTERVAL, Launcher
from hil.host.processes import Node, Role
from hil.host.readiness import card_running
from hil.host.system import System, load_system
from hil.host.transfer import SYSTEM_TIMEOUT, download


def download_all(launcher: Launcher, timeout: float = SYSTEM_TIMEOUT) -> None:
    """Download every axis's firmware of the system file (untimed: the clock runs on its own)."""
    for ax in launcher.system.axes:
        if ax.firmware is not None and launcher.with_cards:
            download(launcher.memory, ax.axis, ax.firmware.model, ax.firmware.params, timeout=timeout)


class Reattach(threading.Thread):
    """Re-attach a restarted card: wait until it runs, download its algorithm again, reset its drive.

    Runs beside the supervision (``start()``); the outcome is an event of the card's node.
    """

    def __init__(self, launcher: Launcher, node: Node) -> None:
        super().__init__(name=f"reattach-{node.name}", daemon=True)
        self.launcher = launcher
        self.node = node
        assert node.axis is not None
        self.ax = launcher.system.axis(node.axis)
        # the dead card's last status stays until the new one writes: wait for a status of the new card
        self.dead_seq = launcher.memory.card(self.ax.card).status.seq

    def run(self) -> None:
        try:
            self.reattach()
        except HilError as exc:
            if not self.launcher.stopping.is_set():
                self.launcher.event(self.node.name, f"re-attach failed: {exc}")

    def reattach(self) -> None:
        launcher, ax = self.launcher, self.ax
        mem = launcher.memory
        deadline = time.monotonic() + launcher.system.supervise.ready_timeout
        proc = self.node.proc
        while True:
            st = mem.card(ax.card).status.read()
            if st.seq != self.dead_seq and card_running(st):
                break
            if proc is None or proc.poll() is not None or self.node.proc is not proc:
                raise HilError(f"the restarted card {ax.axis} exited before it came up")
            if time.monotonic() > deadline:
                raise HilError(f"the restarted card {ax.axis} did not come up in "
                               f"{launcher.system.supervise.ready_timeout:g} s")
            if launcher.stopping.wait(POLL_INTERVAL):
                return  # the system stops: nothing to re-attach
        if ax.firmware is not None and launcher.system.supervise.redownload:
            download(mem, ax.axis, ax.firmware.model, ax.firmware.params, timeout=SYSTEM_TIMEOUT)
        servo_reset(mem, ax.axis)
        launcher.event(self.node.name, "re-attached: algorithm downloaded again, drive reset")


def reattach_in_thread(launcher: Launcher) -> Callable[[Node], None]:
    """The supervisor's ``on_restart``: a restarted card is re-attached by a :class:`Reattach` thread."""

    def on_restart(node: Node) -> None:
        if node.role is Role.CARD and node.axis is not None and launcher.memory is not None:
            helper = Reattach(launcher, node)
            launcher.helpers[:] = [t for t in launcher.helpers if t.is_alive()] + [helper]
            helper.start()

    return on_restart


def run_supervisor(system: System, ready: Callable[[Launcher], None] | None = None) -> int:
    """The body of ``hil up``'s supervisor process: start, download, supervise until SIGTERM/SIGINT."""
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    launcher = Launcher(system)
    launcher.on_restart = reattach_in_thread(launcher)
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
        return 1
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        launcher.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.host.supervisor SYSTEM [--name NAME]``: the detached supervisor ``hil up`` starts."""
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
    sys.exit(main())
