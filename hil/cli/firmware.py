"""``hil firmware``: the installed firmware models (the control algorithms a card runs).

    hil firmware list              one line per model: name, version, cycle cost, what it is
    hil firmware show pid          its parameters (units, default, range, fixed-point format), cycle cost
    hil firmware show pid --json

Everything comes from the models themselves: the ``hil.firmware_models`` entry point group (the
built-ins and any installed third-party model) and each model's own parameter declaration. A
model's cycle cost is its declared C50 instruction cycles per sample, against the budget of its
default sample period (20 MIPS); a model whose cost depends on its parameters says so and gives
the cost with its example parameters. Download one with: hil host download --axis N MODEL --param K=V.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from firmware_models import FirmwareError, FirmwareModel, cycle_budget, get_model, model_names
from hil.errors import ConfigError


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("firmware", help="the installed firmware models: list, show NAME",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(title="firmware commands", metavar="ACTION", required=True)
    lister = sub.add_parser("list", help="one line per installed model")
    lister.add_argument("--json", action="store_true", help="print the models as JSON")
    lister.set_defaults(func=_list)
    show = sub.add_parser("show", help="a model's parameters, units, defaults and cycle cost")
    show.add_argument("model", metavar="NAME", help="a model name (hil firmware list)")
    show.add_argument("--json", action="store_true", help="print it as JSON")
    show.set_defaults(func=_show)


def _model(name: str) -> type[FirmwareModel]:
    try:
        return get_model(name)
    except FirmwareError as exc:
        raise ConfigError(str(exc)) from None


def cost(cls: type[FirmwareModel]) -> dict[str, Any]:
    """The declared cycles per sample and the budget of the default period; with the example parameters
    where the model computes its cost from them."""
    period = cls.default_sample_period
    depends = cls.cycle_cost is not FirmwareModel.cycle_cost
    cycles = cls(cls.example_params(period), period, check=False).cycle_cost() if depends else cls.cycles
    return {"cycles": cycles, "depends_on_parameters": depends, "sample_period": period,
            "budget": cycle_budget(period)}


def describe(cls: type[FirmwareModel]) -> dict[str, Any]:
    """What ``hil firmware show`` prints, as data."""
    params = [{"name": p.name, "units": p.units, "default": p.default, "minimum": p.minimum, "maximum": p.maximum,
               "format": p.fmt.name, "description": p.description} for p in cls.parameters]
    return {"name": cls.name, "version": cls.version, "description": cls.description, "source": cls.source,
            "module": f"{cls.__module__}.{cls.__qualname__}", "output": "D/A" if cls.uses_dac else "PWM",
            "command_units": cls.command_units, "sample_period_range": list(cls.sample_period_range),
            "bumpless": cls.supports_bumpless, "cost": cost(cls), "parameters": params}


def cost_text(c: dict[str, Any]) -> str:
    share = f"{c['cycles']} of {c['budget']} cycles per {c['sample_period'] * 1e3:g} ms sample " \
            f"({100 * c['cycles'] / c['budget']:.1f} %)"
    return f"{share}, with its example parameters (it depends on them)" if c["depends_on_parameters"] else share


def _list(args: argparse.Namespace) -> int:
    models = [describe(get_model(n)) for n in model_names()]
    if args.json:
        print(json.dumps([{k: m[k] for k in ("name", "version", "description", "output", "cost")} for m in models],
                         indent=1))
        return 0
    width = max((len(m["name"]) for m in models), default=4)
    for m in models:
        c = m["cost"]
        cycles = f"{c['cycles']}{'*' if c['depends_on_parameters'] else ''}"
        print(f"{m['name']:{width}}  v{m['version']:<3} {cycles:>6} cycles  {m['output']:3}  {m['description']}")
    if any(m["cost"]["depends_on_parameters"] for m in models):
        print("* with its example parameters: the cost depends on them")
    print(f"{len(models)} models; their parameters: hil firmware show NAME")
    return 0


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


def _show(args: argparse.Namespace) -> int:
    m = describe(_model(args.model))
    if args.json:
        print(json.dumps(m, indent=1))
        return 0
    lo, hi = m["sample_period_range"]
    print(f"{m['name']} v{m['version']}: {m['description']}")
    print(f"  source: {m['source'] or '-'}")
    print(f"  output: {m['output']} command in {m['command_units']}; sample periods {lo * 1e3:g}..{hi * 1e3:g} ms; "
          f"bumpless take-over: {'yes' if m['bumpless'] else 'no'}")
    print(f"  cost: {cost_text(m['cost'])}")
    rows = [("parameter", "units", "default", "range", "format", "description")]
    rows += [(p["name"], p["units"] or "-", _number(p["default"]) if p["default"] is not None else "(required)",
              f"{p['minimum']:g}..{p['maximum']:g}", p["format"], p["description"]) for p in m["parameters"]]
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  " + "  ".join(f"{cell:{w}}" for cell, w in zip(r[:5], widths, strict=True)) + f"  {r[5]}")
    return 0
