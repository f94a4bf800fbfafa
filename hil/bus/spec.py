"""The one bus option: ``--can INTERFACE:CHANNEL[,key=value...]``, parsed in one place.

Every command and the Python API open their CAN bus through :func:`open_bus`, so the emulated bus
(``hil:NAME``), an in-process bus for unit tests (``virtual:NAME``) and a real adapter
(``socketcan:can0``, or any other python-can interface) are interchangeable.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field
from typing import Any

import can

from hil.errors import BusUnavailableError, ConfigError

DEFAULT_SYSTEM = "scara"  # the default system's name: its bus, its memory, what a bare ``hil up`` starts
DEFAULT_BUS = f"hil:{DEFAULT_SYSTEM}"


class NoSocketCanError(BusUnavailableError, can.CanInitializationError):
    """``--can socketcan:...`` on a kernel without SocketCAN (no AF_CAN address family)."""


def _forbidden(interface: str) -> bool:
    """Interfaces that send to multicast groups: this project talks over loopback only."""
    return "multicast" in interface

FORMS = (
    "hil:NAME (the emulated bus), virtual:NAME (in-process), socketcan:can0, "
    "or any python-can INTERFACE:CHANNEL[,key=value...]"
)


def _parse_value(text: str) -> Any:
    lowered = text.lower()
    if lowered in ("true", "yes", "on"):
        return True
    if lowered in ("false", "no", "off"):
        return False
    try:
        return int(text, 0)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


@dataclass(frozen=True)
class BusSpec:
    """A parsed ``--can`` value: which python-can interface, which channel, extra arguments."""

    interface: str
    channel: str
    options: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        extra = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.interface}:{self.channel}{extra}"

    @property
    def is_emulated(self) -> bool:
        return self.interface == "hil"

    def open(self, **overrides: Any) -> can.BusABC:
        """Open the bus through the ordinary python-can factory."""
        kwargs = {**self.options, **overrides}
        try:
            return can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except OSError as exc:
            if self.interface == "socketcan" and exc.errno == errno.EAFNOSUPPORT:
                raise NoSocketCanError(
                    f"--can {self}: this kernel has no SocketCAN (address family AF_CAN not supported); load its "
                    "modules (modprobe can-raw; vcan for a virtual one) or use --can hil:NAME; make test-socketcan "
                    "runs the socketcan lane in a guest kernel that has them") from None
            raise


def parse_bus_spec(text: str | BusSpec) -> BusSpec:
    """Parse ``INTERFACE:CHANNEL[,key=value...]``; a bare ``NAME`` means ``hil:NAME``."""
    if isinstance(text, BusSpec):
        return text
    text = text.strip()
    if not text:
        raise ConfigError(f"empty --can value; valid forms: {FORMS}")
    head, *extras = text.split(",")
    interface, sep, channel = head.partition(":")
    if not sep:
        interface, channel = "hil", head
    interface, channel = interface.strip(), channel.strip()
    if not interface or not channel:
        raise ConfigError(f"bad --can value {text!r}; valid forms: {FORMS}")
    if _forbidden(interface):
        raise ConfigError(f"--can {interface}: not allowed (it sends to multicast groups); valid forms: {FORMS}")
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(i for i in can.VALID_INTERFACES if not _forbidden(i)))
        raise ConfigError(f"unknown CAN interface {interface!r} in --can {text!r}; known interfaces: {known}")
    options: dict[str, Any] = {}
    for extra in extras:
        key, eq, value = extra.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"bad option {extra!r} in --can {text!r}: expected key=value; valid forms: {FORMS}")
        options[key.strip()] = _parse_value(value.strip())
    return BusSpec(interface, channel, options)


def open_bus(spec: str | BusSpec = DEFAULT_BUS, **overrides: Any) -> can.BusABC:
    """Parse ``spec`` and open it: the one way every hil process gets its CAN bus."""
    return parse_bus_spec(spec).open(**overrides)
