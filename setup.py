"""Only the optional compiled accelerators live here; everything else is in pyproject.toml.

``hil._native`` (hil/_native.c: futex lock, wait and wake for the shared-memory bus) and
``hil.amplifier._rl`` (hil/amplifier/_rl.c: the PWM amplifier's switching-interval loop, the Python
loop restated to the bit, so no fused multiply-adds) are built by ``pip install`` when a C compiler is
present; without one the install goes on and the pure-Python paths run (HIL_PURE_PYTHON=1 selects
them on purpose). ``hil.plant._step`` (hil/plant/_step.c: the plant's RK4 sub-steps, with the SCARA's and
the UNIQ arm's dynamics in hil/plant/_dynamics.c, restated to the bit) is built the same way; sin and cos stay library calls there,
so that no pair of them is fused into one sincos.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("hil._native", ["hil/_native.c"], optional=True, extra_compile_args=["-O2"]),
                   Extension("hil.amplifier._rl", ["hil/amplifier/_rl.c"], optional=True,
                             extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.plant._step", ["hil/plant/_step.c", "hil/plant/_dynamics.c"], optional=True,
                             depends=["hil/plant/_step.h"],
                             extra_compile_args=["-O2", "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos"])])
