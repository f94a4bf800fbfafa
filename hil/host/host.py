"""The old name of :mod:`hil.host.session`, kept only for bench/system.py: import ``Host`` from
``hil.host`` or ``hil.host.session``. Delete this file once nothing imports ``hil.host.host``."""

from __future__ import annotations

from hil.host.session import Host, HostError

__all__ = ["Host", "HostError"]
