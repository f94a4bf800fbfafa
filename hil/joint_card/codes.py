"""The card's per-sample path in plain ints: the enums' values as the memory and the bus carry them, and the
control modes in which the model runs or the host's feedforward reaches the D/A (hil/joint_card/card.py and
its compiled loop, hil/joint_card/compiled.py, both read them here)."""

from __future__ import annotations

from firmware_models.errors import ImageErrorCode
from hil.canopen.protocol import FunctionCode
from hil.memory import AlgorithmControl, ControlMode, ServoRequest

SYNC_ID = int(FunctionCode.SYNC)
_SERVO_ON = int(ServoRequest.ON)
_ALGO_STOP, _ALGO_RESET_STATE = int(AlgorithmControl.STOP), int(AlgorithmControl.RESET_STATE)
_MODE_IDLE, _MODE_CURRENT = int(ControlMode.IDLE), int(ControlMode.CURRENT)
_IMAGE_OK = int(ImageErrorCode.OK)
RUN_MODES = frozenset(int(m) for m in (ControlMode.POSITION, ControlMode.VELOCITY, ControlMode.TRAJECTORY,
                                         ControlMode.VOLTAGE))
FEEDFORWARD_MODES = (RUN_MODES | {_MODE_CURRENT}) - {_MODE_IDLE}  # the host's feedforward reaches the D/A
