"""hil: a hardware-in-the-loop emulator for multi-axis robot controllers.

Every box of the controller (joint cards, servo drives, the robot's mechanics, the host and the
CAN wire) is its own OS process; they talk over a virtual CAN bus reached through python-can and
a file-backed "global memory" of 32K x 16-bit words.
"""

__version__ = "0.1.0"
