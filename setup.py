"""Only the optional compiled accelerator lives here; everything else is in pyproject.toml.

``hil._native`` (hil/_native.c: futex lock, wait and wake for the shared-memory bus) is built by
``pip install`` when a C compiler is present; without one the install goes on and hil.futex uses
its ctypes path (HIL_PURE_PYTHON=1 selects that path on purpose).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("hil._native", ["hil/_native.c"], optional=True, extra_compile_args=["-O2"]),
                   Extension("hil.amplifier._rl", ["hil/amplifier/_rl.c"], optional=True,
                             extra_compile_args=["-O2", "-ffp-contract=off"])])
