"""The CSA12-style servo drive: a CANopen CiA 402 node with current and speed loops and an encoder.

``ServoDrive(bus, node_id).run()`` serves a python-can bus; ``DriveNode`` is the same drive without
an I/O loop. See ``docs/drive.md``.
"""

from hil.servo_drive.alarms import Alarm, ErrorCode
from hil.servo_drive.cia402 import State, Transition
from hil.servo_drive.drive import ServoDrive
from hil.servo_drive.node import DriveNode
from hil.servo_drive.objects import DRIVE_OD, Mode

__all__ = ["DRIVE_OD", "Alarm", "DriveNode", "ErrorCode", "Mode", "ServoDrive", "State", "Transition"]
