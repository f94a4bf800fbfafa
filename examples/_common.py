"""What the examples share: the command line (bus name, node id, EDS) and canopen's patience.

Not part of the examples' story: a canopen user has these three lines in every script.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from canopen.profiles.p402 import BaseNode402

EDS = Path(__file__).resolve().parents[1] / "docs" / "generated" / "servo_drive.eds"


def arguments(doc: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--channel", default="scara", help="the hil bus (hil bus serve NAME; default scara)")
    parser.add_argument("--node", type=int, default=1, help="the drive's node id (default 1)")
    parser.add_argument("--eds", default=str(EDS), help="the drive's EDS (default docs/generated/servo_drive.eds)")
    parser.add_argument("--slow", type=float, default=1.0,
                        help="multiply canopen's state-change timeouts (a loaded machine; default 1)")
    return parser.parse_args()


def patient(node: BaseNode402, factor: float) -> None:
    """canopen's waits (class attributes) times ``factor``: its defaults assume an idle host."""
    node.sdo.RESPONSE_TIMEOUT *= factor
    for name in ("TIMEOUT_SWITCH_STATE_FINAL", "TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_SWITCH_OP_MODE",
                 "TIMEOUT_CHECK_TPDO"):
        setattr(node, name, getattr(BaseNode402, name) * factor)
