"""The protocol conformance suite: checks CANopen nodes from the outside, over the bus only.

* :mod:`hil.conformance.clauses` — the clauses (CiA 301 / CiA 402 sections, seed 000 §4.2 steps);
* :mod:`hil.conformance.tester` — the tester's bus connection, raw SDO, the cyclic master;
* :mod:`hil.conformance.probe` — a drive as the checks see it (NMT, SDO, the CiA 402 handshake);
* :mod:`hil.conformance.layouts` — the frame layouts (DBC) the checks encode and decode with;
* :mod:`hil.conformance.options` — the options, declared once for the command, the plugin and ``Config``;
* :mod:`hil.conformance.plugin` — the pytest plugin (``-p hil.conformance.plugin``, ``--hil-can``);
* :mod:`hil.conformance.checks` — the checks, one module per family;
* ``hil conformance`` (:mod:`hil.cli.conformance`) runs them and writes the report.

docs/conformance.md lists what is checked and how to run it against emulated and real nodes.
"""

from __future__ import annotations

from pathlib import Path

CHECKS_DIR = Path(__file__).resolve().parent / "checks"
