"""Fixtures of the drive tests (defined in drive_support, which the tests import by its own name)."""

from drive_support import channel, drive_and_network, wire

__all__ = ["channel", "drive_and_network", "wire"]
