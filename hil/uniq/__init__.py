"""Seed 002's UNIQ system as processes (docs/uniq.md): the PWM amplifier of an axis (``hil amp``) and its
N80C196KC joint controller card (``hil uniq``), which talk over the bus's ``NAME/amp`` segment every
125 µs; the amplifier reaches the plant over ``NAME/mech`` the way a servo drive does.

Layer 4 (docs/architecture.md): it imports the amplifier model, the card's routines, the global memory,
the plant's link declarations and the bus.
"""
