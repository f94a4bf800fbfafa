"""The exception tree of hil, one root with typed leaves.

    HilError
     +-- ConfigError          bad --can string, bad system file, bad option value
     +-- BusUnavailableError  no emulated bus of that name runs (says how to start one)
     +-- ProtocolError        a malformed packet on the emulator's own wire protocol
     +-- MemoryFault          global-memory access errors (see hil.memory)
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error hil raises on purpose."""


class ConfigError(HilError, ValueError):
    """A user-supplied setting (option, spec string, file) is not valid."""


class BusUnavailableError(HilError, ConnectionError):
    """The emulated bus asked for is not running or went away."""


class ProtocolError(HilError):
    """A peer sent something that is not a packet of the emulator's wire protocol."""


class MemoryFault(HilError):
    """Base of global-memory access errors."""
