"""``hil plant``: the robot's mechanics as a process on the mechanical link segment.

    hil plant --model scara --can hil:lab/mech [--period 0.001] [--payload 2] [--axes 1,2,3,4]

It sends every driven axis's motor shaft angle and velocity at each period boundary and holds the
last motor torque each drive sent (hil.plant.link). SIGTERM or SIGINT stops it; it then prints one
line of counters.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from hil import loopstats, realtime
from hil.bus.spec import open_bus, parse_bus_spec
from hil.cli.common import DEFAULT_CAN as DEFAULT_SYSTEM_CAN
from hil.cli.common import NodeStop, add_can_argument, node_resources, raise_stop
from hil.errors import ConfigError
from hil.plant import registry
from hil.plant.integrator import DEFAULT_MAX_STEP, Plant
from hil.plant.link import SEGMENT
from hil.plant.process import PlantProcess

log = logging.getLogger("hil.plant")

DEFAULT_CAN = f"{DEFAULT_SYSTEM_CAN}/{SEGMENT}"  # the default system's mechanical link segment


def _numbers(text: str, kind: type[int] | type[float], what: str) -> list[Any]:
    try:
        return [kind(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad {what} {text!r}: expected comma-separated numbers") from None


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("plant", help="the robot's mechanics (coupled multi-axis dynamics)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", choices=registry.names(), default="scara", help="plant model (default scara)")
    add_can_argument(parser, default=DEFAULT_CAN)
    parser.add_argument("--period", type=float, default=1e-3, help="sample period in s (default 0.001)")
    parser.add_argument("--payload", type=float, help="payload in kg (default: the model's, scara 2, uniq 15)")
    parser.add_argument("--axes", type=lambda s: _numbers(s, int, "axis list"), metavar="N,N,...",
                        help="joints to drive, numbered from 1 = their link axis numbers (default all); "
                             "the other joints are braked where they start")
    parser.add_argument("--initial", type=lambda s: _numbers(s, float, "initial position"), metavar="Q,Q,...",
                        help="initial joint positions (rad or m, joint side; default all 0)")
    parser.add_argument("--rotor-inertia", type=lambda s: _numbers(s, float, "rotor inertia"), metavar="J,J,...",
                        help="motor-side rotor inertia per joint in kg*m^2, reflected through the gears "
                             "(default: the model's)")
    parser.add_argument("--step", type=float, default=DEFAULT_MAX_STEP,
                        help=f"largest RK4 sub-step in s (default {DEFAULT_MAX_STEP:g})")
    parser.add_argument("--no-friction", action="store_true", help="switch joint friction off")
    parser.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(parser)
    loopstats.add_argument(parser)
    parser.set_defaults(func=run)


def build(args: argparse.Namespace) -> tuple[Plant, list[int] | None]:
    model = registry.create(args.model, payload=args.payload, rotor_inertia=args.rotor_inertia)
    axes: list[int] | None = args.axes
    active = None
    if axes is not None:
        if not axes or any(not 1 <= a <= model.n for a in axes) or len(set(axes)) != len(axes):
            raise ConfigError(f"--axes: distinct joint numbers 1..{model.n} of {model.describe()}, got {axes}")
        active = [a - 1 for a in axes]
    if args.initial is not None and len(args.initial) != model.n:
        raise ConfigError(f"--initial: {model.n} positions for {model.describe()}, got {len(args.initial)}")
    plant = Plant(model, max_step=args.step, friction=not args.no_friction, active=active, q0=args.initial)
    return plant, None if axes is None else sorted(axes)


def run(args: argparse.Namespace) -> int:
    if not args.period > 0:
        raise ConfigError(f"--period must be positive, got {args.period}")
    plant, axes = build(args)
    spec = parse_bus_spec(args.can)
    process: PlantProcess | None = None
    loop: loopstats.LoopStats | None = None
    with node_resources(raise_stop) as resources:
        try:
            bus = open_bus(spec)
            resources.callback(bus.shutdown)
            process = PlantProcess(bus, plant, args.period, axes=axes)
            # real-time once built: a start-up at a node's priority starves the bus server and the launcher
            rt = realtime.apply_for_bus(bus, realtime.Role.PLANT, enabled=not args.no_realtime)
            loop = loopstats.LoopStats("plant", args.period, process.timebase.now, path=args.loop_stats,
                                       extra={"realtime": rt.as_dict()})
            resources.callback(loop.remove)
            log.info("plant %s on %s: %d axes, period %g s (%s)", plant.model.describe(), spec, len(plant.active),
                     args.period, rt.summary())
            until = None if args.duration is None else process.timebase.now() + args.duration
            process.run(until=until, loop=loop)  # no duration: until a signal's NodeStop
        except NodeStop:
            log.info("plant: stopping on signal")
    if process is not None:
        fast = process.fast
        print(f"plant {args.model}: {process.stats.summary()} compiled_periods={fast.periods if fast else 0} "
              f"handed_back={fast.handed if fast else 0}{' ' + loop.summary() if loop else ''}",
              file=sys.stdout, flush=True)
    return 0
