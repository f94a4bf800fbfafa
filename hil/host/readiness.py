"""Whether the cards of a system run: read from their status blocks in the global memory.

A card runs once its status shows samples and a state past BOOT; it is ready once it has also
heard its drive (a statusword in its status). The launcher, the host and the supervisor's
re-attach of a restarted card all ask these two questions.
"""

from __future__ import annotations

from typing import Any

from hil.host.system import System
from hil.memory import CardState


def card_running(status: Any) -> bool:
    """Whether a card's status (a record of its status block) shows its sample loop running."""
    return status.sample_counter > 0 and status.card_state not in (CardState.OFF, CardState.BOOT)


def not_ready(mem: Any, system: System) -> list[str]:
    """Why the cards of ``system`` are not ready yet, one line per card (empty when all are)."""
    out: list[str] = []
    for ax in system.axes:
        st = mem.card(ax.card).status.read()
        if not card_running(st):
            out.append(f"card {ax.axis}: {CardState(st.card_state).name}, {st.sample_counter} samples")
        elif st.drive_state == 0:
            out.append(f"card {ax.axis}: no word from its drive (node {ax.drive_node})")
    return out
