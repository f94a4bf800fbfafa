"""The bus's time modes (docs/architecture.md, "Time"): one declaration for the bus, its clients and
the system files (``time_mode = "paced"``)."""

from __future__ import annotations

import enum


class TimeMode(enum.StrEnum):
    #: the bus clock is the wall clock since the bus started
    PACED = "paced"
    #: the clock is emulated: it moves to the next event when every timed client waits
    LOCKSTEP = "lockstep"
