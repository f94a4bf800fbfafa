"""Run one ``hil`` subcommand as a system node without loading every other subcommand.

    python -m hil.host.node drive --axis 1 --can hil:scara,timed=true
    python -m hil.host.node plant --model scara --rotor-inertia 6e-5,6e-5,6e-5,6e-5 --can ...

``hil up`` starts each node this way: the arguments are exactly those of ``hil SUBCOMMAND ...``
(the same module's ``add_subparser``), but only that subcommand's module is imported, so a drive
or the bus does not pay for importing the firmware models and scipy (``hil --help`` imports every
subcommand: about 2 s of CPU per process on the development machine, times ten processes).

``plant`` accepts one extra option, ``--rotor-inertia J,J,...`` (motor side, kg*m^2 per joint),
which ``hil plant`` does not have: the plant model is then built with that rotor inertia
reflected on the diagonal of its mass matrix (``Scara(rotor_inertia=...)``, docs/plant.md).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from typing import Any

from hil.errors import HilError


def _plant_with_rotor_inertia(args: argparse.Namespace, inertia: list[float]) -> int:
    from hil.cli import plant as cli_plant
    from hil.plant import registry

    original = registry.create

    def create(name: str, *, payload: float | None = None) -> Any:
        model = original(name, payload=payload)
        if len(inertia) != model.n:
            raise HilError(f"--rotor-inertia: {model.n} values for {model.describe()}, got {len(inertia)}")
        factory: Any = type(model)  # Scara and Uniq take payload= and rotor_inertia=
        return factory(payload=payload, rotor_inertia=inertia)

    cli_plant.registry = _Registry(create)  # type: ignore[assignment]
    try:
        return int(cli_plant.run(args) or 0)
    finally:
        cli_plant.registry = registry


class _Registry:
    """The one call ``hil.cli.plant.build`` makes of the plant registry, with the rotor inertia applied."""

    def __init__(self, create: Any) -> None:
        self.create = create


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print("usage: python -m hil.host.node SUBCOMMAND [ARGS...]", file=sys.stderr)
        return 2
    inertia: list[float] | None = None
    if argv[0] == "plant" and "--rotor-inertia" in argv:
        i = argv.index("--rotor-inertia")
        inertia = [float(v) for v in argv[i + 1].split(",") if v.strip()]
        del argv[i : i + 2]
    module = importlib.import_module(f"hil.cli.{argv[0]}")
    parser = argparse.ArgumentParser(prog="hil")
    parser.add_argument("--debug", action="store_true")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    sub = parser.add_subparsers(metavar="COMMAND", required=True)
    module.add_subparser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        if inertia is not None:
            return _plant_with_rotor_inertia(args, inertia)
        return int(args.func(args) or 0)
    except (HilError, OSError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
