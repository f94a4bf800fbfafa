"""``hil systems list``: the shipped system profiles (hil/systems/*.toml), one line each.

    hil systems list
    hil up PROFILE --dry-run       the effective system of one, as TOML, without starting it

A profile is started with ``hil up PROFILE`` (``scara`` is the default system); a copy of its file,
edited, is started with ``hil up my.toml``. :func:`system_toml` writes a system as the TOML that
``hil up --dry-run`` prints: every setting, the defaults filled in, loadable again unchanged.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.host.system import System

BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("systems", help="the shipped system profiles", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(title="systems commands", metavar="ACTION", required=True)
    lister = sub.add_parser("list", help="one line per shipped profile")
    lister.add_argument("--json", action="store_true", help="print the profiles as JSON")
    lister.set_defaults(func=_list)


def _list(args: argparse.Namespace) -> int:
    from hil.bus.spec import DEFAULT_SYSTEM
    from hil.host.system import load_system, profile_names

    rows: list[dict[str, Any]] = []
    for name in profile_names():
        s = load_system(name)
        rows.append({"profile": name, "default": name == DEFAULT_SYSTEM, "name": s.name, "axes": len(s.axes),
                     "time_mode": str(s.time_mode), "sample_period": s.sample_period, "can": s.bus.can,
                     "plant": s.plant.model if s.plant else None, "description": s.description})
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    width = max(len(r["profile"]) for r in rows)
    for r in rows:
        mark = " (default)" if r["default"] else ""
        print(f"{r['profile']:{width}}  {r['axes']} axes, {r['time_mode']}, {r['sample_period'] * 1e3:g} ms, "
              f"{r['can']}: {r['description']}{mark}")
    print("start one with: hil up PROFILE; see it whole with: hil up PROFILE --dry-run")
    return 0


# ----------------------------------------------------------------------------------------------- TOML

def _key(key: str) -> str:
    return key if BARE_KEY.match(key) else json.dumps(key)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)  # Python's int and float spellings (1e-05, inf) are TOML's
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }" if value else "{}"
    raise TypeError(f"no TOML form for {value!r}")


def _table(header: str, items: Iterable[tuple[str, Any]]) -> list[str]:
    return [header, *(f"{_key(k)} = {_value(v)}" for k, v in items if v is not None)]


def system_toml(system: System) -> str:
    """``system`` as a system file: every setting with its defaults filled in (None: not written, the
    loader's default)."""
    s = system
    lines = [f"# the effective system of {s.source}, as hil up starts it", ""]
    lines += _table("[system]", [("name", s.name), ("description", s.description), ("time_mode", str(s.time_mode)),
                                 ("sample_period", s.sample_period), ("layout", s.layout),
                                 ("heartbeat", s.heartbeat)])
    lines += ["", *_table("[bus]", [("can", s.bus.can), ("quantum", s.bus.quantum), ("bitrate", s.bus.bitrate),
                                    ("transport", s.bus.transport)])]
    if s.plant is not None:
        p = s.plant
        lines += ["", *_table("[plant]", [("model", p.model), ("payload", p.payload), ("initial", p.initial),
                                         ("friction", p.friction), ("rotor_inertia", p.rotor_inertia)])]
    v = s.supervise
    lines += ["", *_table("[supervise]", [("restart", v.restart.value), ("max_restarts", v.max_restarts),
                                         ("ready_timeout", v.ready_timeout), ("stop_timeout", v.stop_timeout),
                                         ("redownload", v.redownload), ("cpus", v.cpus.value)])]
    for a in s.axes:
        lines += ["", *_table("[[axis]]", [("axis", a.axis), ("drive_node", a.drive_node),
                                           ("card_node", 0 if a.card_node is None else a.card_node)])]
        if a.drive:
            lines += _table("[axis.drive]", a.drive.items())
        if a.firmware is not None:
            lines += _table("[axis.firmware]", [("model", a.firmware.model), ("params", a.firmware.params)])
        if a.uniq is not None:  # seed 002: the amplifier's parameters and the card's settings
            if a.uniq.amplifier:
                lines += _table("[axis.amplifier]", a.uniq.amplifier.items())
            lines += _table("[axis.uniq]", [("routine", a.uniq.routine), ("kp", a.uniq.kp)])
        lim = a.limits
        lines += _table("[axis.limits]", [("lower", lim.lower), ("upper", lim.upper), ("velocity", lim.velocity),
                                          ("acceleration", lim.acceleration), ("jerk", lim.jerk)])
    if s.vme is not None:
        lines += ["", *_table("[vme]", [("mode", s.vme.mode), ("kp", list(s.vme.kp) or None),
                                        ("kd", list(s.vme.kd) or None)])]
    return "\n".join(lines) + "\n"
