"""Control algorithms as firmware models: the code a joint card runs, installed with the package.

Every model, built-in (``pid``, ``pd_sched``, ``state_space``, ``adaptive_ct``, ``current_pi``) or
third-party, is found through one list: the ``hil.firmware_models`` entry point group (the
built-ins are declared in ``pyproject.toml``; see :mod:`firmware_models.registry`). Importing this
package loads no model: the base class, errors, fixed point and registry only (no numpy), so the
global memory can read :class:`ImageErrorCode` from here at import time.
"""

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
from firmware_models.registry import REGISTRY, Registry, get_model, model_names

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
    "cycle_budget",
    "get_model",
    "model_names",
]
