"""Arguments shared by every subcommand."""

from __future__ import annotations

import argparse

from hil.bus.spec import DEFAULT_BUS, FORMS


def add_can_argument(parser: argparse.ArgumentParser, default: str = DEFAULT_BUS) -> None:
    """The one ``--can`` option; parsed later with :func:`hil.bus.parse_bus_spec`."""
    parser.add_argument(
        "--can",
        default=default,
        metavar="IFACE:CHANNEL",
        help=f"CAN bus to use (default {default}): {FORMS}",
    )
