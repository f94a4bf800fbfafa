"""The CAN side of hil: the emulated bus, the one --can option, and the node-side clock."""

from hil.bus.spec import DEFAULT_BUS, BusSpec, open_bus, parse_bus_spec
from hil.bus.timebase import Periodic, Timebase, timebase_for

__all__ = ["DEFAULT_BUS", "BusSpec", "Periodic", "Timebase", "open_bus", "parse_bus_spec", "timebase_for"]
