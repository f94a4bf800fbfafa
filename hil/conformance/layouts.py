"""The frame layouts of the nodes under test: the DBC given, or the one generated from hil's drive.

:class:`Layouts` is what the checks encode and decode every PDO with (by signal name, never by
position): the DBC file given with ``--hil-dbc`` for the nodes it declares, otherwise the DBC of the
committed ``docs/generated/hil.dbc`` in a source tree, otherwise one generated from
:mod:`hil.servo_drive.objects` for the node id asked for.
"""

from __future__ import annotations

from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from hil.canopen.dbc import cyclic_database
from hil.canopen.pdo import PDO_COUNT
from hil.canopen.protocol import TPDO_BASES, cob_id
from hil.servo_drive.alarms import ErrorCode
from hil.servo_drive.generate import DBC_NAME, OUT_DIR
from hil.servo_drive.objects import DRIVE_OD, MODES_DISPLAY, Mode


class Layouts:
    """The frame layouts of a node (see the module docstring)."""

    def __init__(self, dbc: Path | None) -> None:
        self._file: Database | None = None
        if dbc is None:
            committed = OUT_DIR / DBC_NAME  # docs/generated/hil.dbc in a source tree
            dbc = committed if committed.is_file() else None
        self.source = str(dbc) if dbc is not None else "generated from hil.servo_drive.objects"
        if dbc is not None:
            loaded = cantools.database.load_file(str(dbc))
            assert isinstance(loaded, Database)
            self._file = loaded
        self._generated: dict[int, Database] = {}

    def database(self, node: int) -> Database:
        tpdo1 = cob_id(TPDO_BASES[0], node)
        if self._file is not None and any(m.frame_id == tpdo1 for m in self._file.messages):
            return self._file
        if node not in self._generated:
            self._generated[node] = cyclic_database(
                DRIVE_OD, [node], device="Drive", choices={(MODES_DISPLAY, 0): {int(m): m.name for m in Mode}},
                emcy_codes={int(c): c.name for c in ErrorCode})
        return self._generated[node]

    def message(self, node: int, kind: str) -> Message:
        """``kind``: RPDO1, TPDO1, Heartbeat, EMCY, ... of ``node``."""
        return self.database(node).get_message_by_name(f"Drive{node}_{kind}")

    def kind(self, node: int, signal: str, direction: str) -> str:
        """The PDO (``TPDO2``, ...) of ``node`` whose layout carries ``signal``: the lowest-numbered one.
        ``direction``: "TPDO" or "RPDO". KeyError when none does."""
        db = self.database(node)
        for number in range(1, PDO_COUNT + 1):
            try:
                message = db.get_message_by_name(f"Drive{node}_{direction}{number}")
            except KeyError:
                continue
            if any(s.name == signal for s in message.signals):
                return f"{direction}{number}"
        raise KeyError(f"no {direction} of node {node} carries {signal} ({self.source})")
