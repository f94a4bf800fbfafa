"""hil.plant: the robot's mechanics (seed 000 SCARA, seed 002 UNIQ arm) and the plant process.

Build a model by name (``registry.create("scara", payload=2.0)``), integrate it with
:class:`Plant` (motor torques in, motor shaft angle and velocity out), or run it on a bus with
:class:`hil.plant.process.PlantProcess`.
"""

from hil.plant import registry
from hil.plant.integrator import Plant
from hil.plant.model import AxisParams, JointKind, Model
from hil.plant.scara import Scara, ScaraParams
from hil.plant.uniq import Uniq, UniqParams

__all__ = ["AxisParams", "JointKind", "Model", "Plant", "Scara", "ScaraParams", "Uniq", "UniqParams", "registry"]
