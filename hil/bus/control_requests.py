"""The bus server's control requests (``info``, ``hold``, ``release``, ``inject``, ``busoff``,
``shutdown``): what ``hil status``, ``hil bus inject`` and the launcher ask of a running bus.

:class:`ControlRequests` is mixed into :class:`hil.bus.server.BusServer`; a request that cannot be
done gets ``{"ok": false, "error": ...}`` and changes nothing.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from hil.bus import shm
from hil.bus.faults import FaultRule, FaultRules
from hil.bus.modes import TimeMode
from hil.bus.ring_hosting import Client
from hil.bus.shared_bus import SharedBus
from hil.bus.timing import TimingModel
from hil.errors import ConfigError

log = logging.getLogger("hil.bus")


class ControlRequests:
    """The control-request part of the bus server (``self`` is the :class:`BusServer`)."""

    # what it uses of the server (declared here for the type checker)
    name: str
    mode: TimeMode
    hold: bool
    stopping: bool
    seq: int
    busy_ns: int
    timing: TimingModel
    faults: FaultRules
    shared: SharedBus | None
    clients: dict[int, Client]
    segment_ids: dict[str, int]

    if TYPE_CHECKING:
        def clock_ns(self) -> int: ...
        def stalled_s(self, client: Client) -> float: ...
        def _shared_info(self) -> dict[str, Any]: ...
        def _arm_shared(self, rule: FaultRule) -> None: ...
        def _segment_id(self, seg_name: str) -> int: ...
        def _deliver_error_to(self, client: Client) -> None: ...

    def _request(self, client: Client, request: Any) -> Any:
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            return {"ok": False, "error": "a request is an object with a 'cmd'"}
        cmd = request["cmd"]
        try:
            if cmd == "info":
                return {"ok": True, **self.info()}
            if cmd == "hold":
                self.hold = True
                if self.shared is not None:
                    self.shared.header.hold = 1
                return {"ok": True}
            if cmd == "release":
                self.hold = False
                if self.shared is not None:
                    with self.shared.locked():
                        self.shared.header.hold = 0
                        if self.mode == TimeMode.LOCKSTEP:
                            self.shared.advance()
                return {"ok": True}
            if cmd == "inject":
                rule = FaultRule.from_request(request)
                if rule.segment is not None:
                    rule.segment_id = self._segment_id(rule.segment)
                if self.shared is not None:
                    self._arm_shared(rule)
                else:
                    if len(self.faults.rules) >= shm.MAX_RULES:
                        raise ConfigError(f"at most {shm.MAX_RULES} fault rules armed at once")
                    self.faults.add(rule)
                log.warning("bus %s: fault injected by %s: %s", self.name, client.name, rule.describe())
                return {"ok": True, "rule": rule.describe()}
            if cmd == "busoff":
                target = self._find_client(request.get("client"))
                target.busoff = bool(request.get("on", True))
                if self.shared is not None and target.slot is not None:
                    slot = self.shared.slots[target.slot]
                    slot.busoff = int(target.busoff)
                    if not target.busoff:
                        slot.tx_errors = 0
                log.warning("bus %s: client %s %s by %s", self.name, target.name,
                            "forced bus-off" if target.busoff else "recovered from bus-off", client.name)
                if target.busoff:
                    if self.shared is not None and target.slot is not None:
                        self.shared.deliver_error(target.slot)
                    else:
                        self._deliver_error_to(target)
                return {"ok": True}
            if cmd == "shutdown":
                self.stopping = True
                return {"ok": True}
        except (ConfigError, ValueError, KeyError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": False, "error": f"unknown command {cmd!r}"}

    def _find_client(self, ref: Any) -> Client:
        for client in self.clients.values():
            if ref in (client.cid, client.name):
                return client
        raise KeyError(f"no client {ref!r} on bus {self.name}")

    def info(self) -> dict[str, Any]:
        if self.shared is not None:
            return self._shared_info()
        now = self.clock_ns()
        return {
            "name": self.name, "mode": self.mode, "now_ns": now, "frames": self.seq, "hold": self.hold,
            "bitrate": self.timing.bitrate, "data_bitrate": self.timing.data_bitrate,
            "load": (self.busy_ns / now) if self.timing.enabled and now > 0 else None,
            "faults": self.faults.describe_all(), "injected": self.faults.log[-50:],
            "clients": [
                {"id": c.cid, "name": c.name, "timed": c.timed, "submitted": c.submitted, "delivered": c.delivered,
                 "busoff": c.busoff, "tx_errors": c.tx_errors, "rx_errors": c.rx_errors,
                 "stalled_s": self.stalled_s(c), "pid": c.pid,
                 "segments": [n for n, g in self.segment_ids.items() if g in c.segments]}
                for c in self.clients.values() if c.ready
            ],
        }
