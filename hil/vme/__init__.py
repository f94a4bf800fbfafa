"""Seed 002's VME cage: the support modules on its CPU cards (I/O program, observer, trajectory generator,
controller, data logger, global storage), exchanging with the UNIQ cards through the global memory
(docs/uniq.md, "The VME cage")."""
