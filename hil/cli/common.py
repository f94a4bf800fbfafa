"""What the subcommands share: the ``--can`` option, naming a system, and a node process's stop signals and
resources.

**One rule for names.** Every command that addresses a system defaults to the default system,
``scara`` (:data:`hil.bus.spec.DEFAULT_SYSTEM`, what ``hil up`` starts): its bus ``hil:scara``
(the ``--can`` default), its global memory ``scara`` (``hil mem -m``), its name (``hil status``,
``hil down``, ``hil host``, ``hil monitor``). ``--system NAME`` names another one everywhere: a
running system's name, a shipped profile or a ``.toml`` file; the older spellings (a positional
NAME, ``--name``, ``-m/--mem``) still work.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
from collections.abc import Callable, Iterator
from types import FrameType
from typing import TYPE_CHECKING, Protocol

from hil.bus.spec import DEFAULT_BUS, DEFAULT_SYSTEM, FORMS

if TYPE_CHECKING:
    from hil.host.system import System

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
SignalHandler = Callable[[int, FrameType | None], None]
DEFAULT_CAN = DEFAULT_BUS  # the default system's bus


def add_can_argument(parser: argparse.ArgumentParser, default: str = DEFAULT_CAN) -> None:
    """The one ``--can`` option; parsed later with :func:`hil.bus.parse_bus_spec`."""
    parser.add_argument(
        "--can",
        default=default,
        metavar="IFACE:CHANNEL",
        help=f"CAN bus to use (default {default}): {FORMS}",
    )


def load_named_system(spec: str | None, name: str | None = None) -> System:
    """The system ``--system SPEC`` names: a running system's name (its supervisor's state file says which
    file it was started from), else a shipped profile or a ``.toml`` file; None is the default system.
    ``name``: the name it runs under when that differs (``hil up --name``)."""
    from hil.host.system import load_system, source_path
    from hil.host.teardown import read_state

    if spec is not None and name is None and (state := read_state(spec)).get("source"):
        return load_system(source_path(str(state["source"])), spec)
    return load_system(spec, name)


def system_name(name: str | None, system: str | None) -> str:
    """The running system a command names: NAME or --system (a name, profile or file), else the only one up,
    else the default system."""
    from hil.errors import ConfigError
    from hil.host.system import profile_names
    from hil.host.teardown import read_state, running_systems

    if name and system and name != system:
        raise ConfigError(f"give the system once: SYSTEM {name!r} or --system {system!r}")
    given = name or system
    if given is None:
        names = running_systems()
        if len(names) > 1:
            raise ConfigError(f"several systems are up ({', '.join(names)}): name one")
        return names[0] if names else DEFAULT_SYSTEM
    if read_state(given) or not (given in profile_names() or given.endswith(".toml") or "/" in given):
        return given  # a system's name: up, or to wait for
    return load_named_system(given).name


def system_can(system: str) -> str:
    """The ``--can`` of the system ``--system`` names: a running system's bus, a profile's or a file's, else
    ``hil:NAME`` (a bus started on its own: ``hil bus serve NAME``)."""
    from hil.host.system import profile_names
    from hil.host.teardown import read_state

    if read_state(system) or system in profile_names() or system.endswith(".toml") or "/" in system:
        return load_named_system(system).bus.can
    return f"hil:{system}"


class NodeStop(BaseException):
    """Raised by a node's stop-signal handler, so that a blocked receive or a held lock-step clock cannot
    keep the node (a BaseException: no ``except Exception`` on the way swallows it)."""


class Stoppable(Protocol):
    """A node's loop that stops at its next sample boundary; ``waiting`` while it is blocked on the bus."""

    waiting: bool

    def stop(self) -> None: ...


def raise_stop(signum: int, frame: FrameType | None) -> None:
    """The stop-signal handler of a node that may be interrupted anywhere."""
    raise NodeStop


def stop_handler(running: Callable[[], Stoppable | None]) -> SignalHandler:
    """The stop-signal handler of a node that finishes its sample: ``running()`` is its loop once built.

    Before the loop exists, and while it waits on the bus, the signal interrupts (:class:`NodeStop`);
    otherwise the loop is asked to stop at its next sample boundary.
    """

    def on_signal(signum: int, frame: FrameType | None) -> None:
        node = running()
        if node is None:
            raise NodeStop
        node.stop()
        if node.waiting:
            raise NodeStop

    return on_signal


@contextlib.contextmanager
def node_resources(handler: SignalHandler) -> Iterator[contextlib.ExitStack]:
    """The stop signals go to ``handler`` while the node runs. On leaving, the previous handlers come
    back first (a second signal then ends the process at once), then every resource registered on the
    yielded stack is released, the last registered first."""
    old = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    resources = contextlib.ExitStack()
    try:
        yield resources
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)
        resources.close()
