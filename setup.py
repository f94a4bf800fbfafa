"""Only the optional compiled accelerators live here; everything else is in pyproject.toml.

Each restates a pure-Python path to the bit and is built by ``pip install`` when a C compiler is
present; without one the install goes on and the Python paths run (``HIL_PURE_PYTHON=1`` selects them
on purpose, hil/compiled.py):

* ``hil._native`` (hil/_native.c, _native_futex.c, _native_messages.c): futex lock, wait and wake,
  the ring transport's send, pull and clock, and the received frames' can.Message, for the
  shared-memory bus; its C API (hil/_native_api.h) for a node loop compiled in another extension;
* ``hil.memory._frame`` (hil/memory/_frame.c): a global-memory record's store (sequence, words, CRC-32)
  in one call;
* ``hil.amplifier._rl`` (hil/amplifier/_rl.c, the model in hil/amplifier/_rl_core.h): the PWM
  amplifier's switching-interval loop;
* ``hil.uniq._fast`` (hil/uniq/_fast.c): the UNIQ card's and amplifier's whole 8 kHz loops (their wait,
  frames, sample and model), many card periods per call, on hil._native's C API;
  ``HIL_PURE_PYTHON=hil.uniq._fast`` switches off that one alone;
* ``hil.joint_card._loop`` (hil/joint_card/_loop.c): the joint card's steady-state samples (the servo on, the
  model running: its wait, feedback, memory reads and writes, converters, frames; the model's own step
  called as Python), many per call, on hil._native's C API;
* ``hil.servo_drive._loop`` (hil/servo_drive/_loop.c): the servo drive's steady-state steps (operation
  enabled, an analog mode: its frames, timers, TPDOs and one SYNC of its physics), many per call, on
  hil._native's C API; the Python path takes every other step;
* ``hil.plant._loop`` (hil/plant/_loop.c): the plant process's periods (its wait, the torque frames, the
  drives' silence check, the shaft frames; the integration called as Python), many per call, on
  hil._native's C API;
* ``hil.plant._step`` (hil/plant/_step.c, with the SCARA's and the UNIQ arm's dynamics in
  hil/plant/_dynamics.c): the plant's RK4 sub-steps.

The numeric ones are compiled without fused multiply-adds (``-ffp-contract=off``), and the plant's sin
and cos stay library calls, so that no pair of them becomes one sincos: the same doubles as Python's.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("hil._native", ["hil/_native.c", "hil/_native_futex.c", "hil/_native_messages.c"],
                             depends=["hil/_native.h", "hil/_native_api.h"], optional=True, extra_compile_args=["-O2"]),
                   Extension("hil.amplifier._rl", ["hil/amplifier/_rl.c"], depends=["hil/amplifier/_rl_core.h"],
                             optional=True, extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.memory._frame", ["hil/memory/_frame.c"], optional=True, extra_compile_args=["-O2"],
                             libraries=["z"]),
                   Extension("hil.uniq._fast", ["hil/uniq/_fast.c"],
                             depends=["hil/_native_api.h", "hil/amplifier/_rl_core.h"], optional=True,
                             libraries=["z"], extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.joint_card._loop", ["hil/joint_card/_loop.c"],
                             depends=["hil/_native_api.h", "hil/_loop_queue.h"],
                             optional=True, libraries=["z"], extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.servo_drive._loop", ["hil/servo_drive/_loop.c"],
                             depends=["hil/_native_api.h", "hil/_loop_queue.h"],
                             optional=True, extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.plant._loop", ["hil/plant/_loop.c"],
                             depends=["hil/_native_api.h", "hil/_loop_queue.h"],
                             optional=True, extra_compile_args=["-O2", "-ffp-contract=off"]),
                   Extension("hil.plant._step", ["hil/plant/_step.c", "hil/plant/_dynamics.c"], optional=True,
                             depends=["hil/plant/_step.h"],
                             extra_compile_args=["-O2", "-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos"])])
