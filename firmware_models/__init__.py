"""Control algorithms as firmware models: the code a joint card runs, installed with the package.

Importing this package registers the built-in models (``pid``, ``pd_sched``, ``state_space``,
``adaptive_ct``, ``current_pi``); third-party models arrive through the ``hil.firmware_models``
entry point group (see :mod:`firmware_models.registry`).
"""

from firmware_models import adaptive, current_pi, pid, state_space
from firmware_models.base import (
    C50_INSTRUCTIONS_PER_SECOND,
    FirmwareModel,
    ParamSpec,
    ParamValue,
    SampleInputs,
    SampleOutputs,
    StabilityReport,
    cycle_budget,
)
from firmware_models.errors import FirmwareError, ImageErrorCode
from firmware_models.fixedpoint import FixedFormat
from firmware_models.registry import REGISTRY, Registry, get_model, model_names, register

__all__ = [
    "C50_INSTRUCTIONS_PER_SECOND",
    "REGISTRY",
    "FirmwareError",
    "FirmwareModel",
    "FixedFormat",
    "ImageErrorCode",
    "ParamSpec",
    "ParamValue",
    "Registry",
    "SampleInputs",
    "SampleOutputs",
    "StabilityReport",
    "adaptive",
    "current_pi",
    "cycle_budget",
    "get_model",
    "model_names",
    "pid",
    "register",
    "state_space",
]
