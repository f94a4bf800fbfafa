"""Old name of :mod:`hil.plant.integrator` (a module named like its package), kept for importers not yet
moved: import :class:`~hil.plant.integrator.Plant` from :mod:`hil.plant.integrator` or :mod:`hil.plant`."""

from hil.plant.integrator import DEFAULT_MAX_STEP, FRICTION_STABILITY, Plant

__all__ = ["DEFAULT_MAX_STEP", "FRICTION_STABILITY", "Plant"]
