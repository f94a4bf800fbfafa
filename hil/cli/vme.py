"""``hil vme``: a CPU card of seed 002's VME cage running the support modules (docs/uniq.md, "The VME cage").

    hil vme --can hil:uniq --memory uniq --axes 2,3 --mode current --path joint-line \\
            --start 0,0,-0.6 --goal 0,0,0.6 --kp 4000,4000 --kd 300,300 --log run.mat

Every 1 ms (at k ms + 62.5 µs of the bus clock) it reads the UNIQ cards' sensor structures, runs the I/O
program, the observer, the trajectory generator, the controller (eq. 1 with Ki = 0 and two gain sets
under current control, eq. 2 under voltage control) and the data logger, and writes each card's dual-port
RAM (torque, drive mode, velocity command). The trajectory is pre-tested before anything starts; on a
running system the host commands further moves (``hil host move``, through the VME region's request
record: hil.vme.mover).
At the end (--duration, SIGTERM or SIGINT) it writes the MATLAB file and prints one line of counters.

With ``--module KIND`` it is one support module on its own CPU card (hil.vme.split: io, observer,
trajectory, controller, storage, logger), at its instant of the period, exchanging through the memory's
VME region; only the controller writes the dual-port RAMs, only the logger writes --log.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from hil import loopstats, realtime
from hil.bus.spec import DEFAULT_SYSTEM, open_bus, parse_bus_spec
from hil.cli.common import NodeStop, add_can_argument, node_resources, raise_stop
from hil.errors import ConfigError

log = logging.getLogger("hil.vme")
NOTHING = [{"can_id": 0x7FF, "can_mask": 0x7FF}]  # no frame is for the cage: it runs on its own timer


def floats(text: str | None, n: int | None = None, what: str = "values") -> tuple[float, ...]:
    if text is None or text == "":
        return ()
    try:
        out = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(out) != n:
        raise ConfigError(f"{what}: expected {n} values, got {len(out)}")
    return out


def add_subparser(subparsers: Any) -> None:
    from hil.vme.modules import VelocitySource
    from hil.vme.split import ModuleKind
    from hil.vme.trajectory import PathKind

    p = subparsers.add_parser("vme", help="run the VME cage's support modules (seed 002)", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_can_argument(p)
    p.add_argument("--memory", default=DEFAULT_SYSTEM, metavar="NAME", help="global memory name")
    p.add_argument("--module", choices=["all", *(k.value for k in ModuleKind)], default="all",
                   help="one support module as its own process (default: all of them in this one)")
    p.add_argument("--axes", default="1,2,3", help="the cards it drives, 1-based (default 1,2,3)")
    p.add_argument("--mode", choices=("current", "voltage"), default="current")
    p.add_argument("--path", choices=[k.value for k in PathKind], default=PathKind.HOLD.value)
    p.add_argument("--start", default="0,-1.5707963,0", help="start pose, 3 joint angles (rad); the pose of "
                   "the joints it does not drive")
    p.add_argument("--goal", help="joint line: 3 angles (rad); Cartesian line: the wrist x,y,z (m)")
    p.add_argument("--amplitude", help="joint sine: 3 amplitudes (rad)")
    p.add_argument("--frequency", type=float, default=0.5, help="joint sine: Hz")
    p.add_argument("--move-duration", type=float, default=0.0, help="s: a sine's length, a line's least")
    p.add_argument("--legs", type=int, default=1, help="joint line: legs start -> goal -> start ...")
    p.add_argument("--lead-in", type=int, default=0, help="joint sine: whole periods of amplitude ramp in and "
                   "out (0: it starts at full velocity, which the pretest refuses)")
    p.add_argument("--delay", type=float, default=0.0, help="s at the start pose before the move")
    p.add_argument("--limits", default="1.5,5,50", help="velocity,acceleration,jerk limits of every joint")
    p.add_argument("--kp", help="high-speed Kp per driven axis (N*m/rad)")
    p.add_argument("--kd", help="high-speed Kd per driven axis (N*m s/rad; current control)")
    p.add_argument("--kp-low", help="low-speed Kp per driven axis (default: the high ones)")
    p.add_argument("--kd-low", help="low-speed Kd per driven axis (default: the high ones)")
    p.add_argument("--tolerance", type=float, default=0.1, help="rad/s: the gain sets switch here")
    p.add_argument("--no-feedforward", action="store_true", help="current control without the model's torques")
    p.add_argument("--velocity", choices=[v.value for v in VelocitySource], default=VelocitySource.OBSERVER.value)
    p.add_argument("--payload", type=float, default=15.0, help="kg, the model's (the plant's)")
    p.add_argument("--log", type=Path, help="MATLAB file the data logger writes at the end")
    p.add_argument("--duration", type=float, help="stop after this many seconds of bus time")
    realtime.add_argument(p)
    loopstats.add_argument(p)
    p.set_defaults(func=run)


def build(args: argparse.Namespace) -> tuple[tuple[int, ...], Any, Any, Any]:
    """The axes, controller configuration, pre-tested trajectory and model of the command line."""
    from hil.memory import DriveMode
    from hil.vme.cage import SERVO_PERIOD
    from hil.vme.modules import ArmModel, ControllerConfig, Gains, VelocitySource
    from hil.vme.trajectory import Limits, PathKind, PathSpec, Trajectory

    axes = tuple(int(v) for v in floats(args.axes, what="--axes"))
    if not axes or any(a not in (1, 2, 3) for a in axes) or len(set(axes)) != len(axes):
        raise ConfigError(f"--axes: distinct axes among 1, 2, 3, got {args.axes!r}")
    n = len(axes)
    kp = floats(args.kp, n, "--kp") or (2000.0,) * n
    kd = floats(args.kd, n, "--kd") or (0.0,) * n
    kp_low = floats(args.kp_low, n, "--kp-low") or kp
    kd_low = floats(args.kd_low, n, "--kd-low") or kd
    lim = Limits(*floats(args.limits, 3, "--limits"))
    start = floats(args.start, 3, "--start")
    kind = PathKind(args.path)
    spec = PathSpec(kind, start, floats(args.goal, 3, "--goal"), floats(args.amplitude, 3, "--amplitude"),
                    args.frequency, args.move_duration, args.delay, args.legs, args.lead_in)
    traj = Trajectory(spec, [lim] * 3)
    traj.pretest(SERVO_PERIOD)
    mode = DriveMode.CURRENT if args.mode == "current" else DriveMode.VOLTAGE
    cfg = ControllerConfig(mode, [Gains(p, d) for p, d in zip(kp, kd, strict=True)],
                           [Gains(p, d) for p, d in zip(kp_low, kd_low, strict=True)], args.tolerance,
                           not args.no_feedforward, VelocitySource(args.velocity))
    return axes, cfg, traj, ArmModel(args.payload, start)


def run(args: argparse.Namespace) -> int:
    from hil.vme.cage import Cage

    axes, cfg, traj, model = build(args)
    spec = parse_bus_spec(args.can)
    if spec.is_emulated:
        spec = replace(spec, options={"timed": True, **dict(spec.options)})
    if args.module != "all":
        return run_module(args, spec, axes, cfg, traj, model)
    cage: Cage | None = None
    loop: loopstats.LoopStats | None = None
    with node_resources(raise_stop) as resources:
        try:
            mem, bus = _attach(resources, args.memory, spec)
            rt = realtime.apply_for_bus(bus, realtime.Role.HOST, enabled=not args.no_realtime)
            cage = Cage(bus, mem, axes, cfg, traj, model)
            loop = loopstats.LoopStats("vme", cage.period, cage.timebase.now, path=args.loop_stats,
                                       extra={"realtime": rt.as_dict(), "modules": cage.module_seqs,
                                              "cage": cage.monitor})
            resources.callback(loop.remove)
            log.info("VME cage: axes %s, %s control, %s path (%s)", axes, args.mode, args.path, rt.summary())
            until = None if args.duration is None else cage.timebase.now() + args.duration
            record = loop.record

            def on_tick(instant: float, spent: float) -> None:
                loop.extra["modules"] = cage.module_seqs
                cage.mmi.update(cage.storage)  # (the figures' monitor dict, kept current in place)
                record(instant, spent)

            cage.run(until=until, on_tick=on_tick)
        except NodeStop:
            log.info("VME cage: stopping on signal")
    if cage is not None:
        if args.log is not None:
            cage.save(args.log, {"mode": args.mode, "path": args.path})
        print(f"vme cage: {cage.stats.summary()}{' ' + loop.summary() if loop else ''}", file=sys.stdout,
              flush=True)
    return 0


def _attach(resources: Any, memory: str, spec: Any) -> tuple[Any, Any]:
    """The cage's global memory (host side) and its bus client, each closed with ``resources``."""
    from hil.memory import GlobalMemory

    mem = GlobalMemory.open(memory, side="host")
    resources.callback(mem.close)
    bus = open_bus(spec, can_filters=NOTHING)
    resources.callback(bus.shutdown)
    return mem, bus


def run_module(args: argparse.Namespace, spec: Any, axes: tuple[int, ...], cfg: Any, traj: Any, model: Any) -> int:
    """One support module on its own CPU card (hil.vme.split), until --duration or a signal."""
    from hil.vme.cage import SERVO_PERIOD, CageStats, serve
    from hil.vme.split import ModuleCard, ModuleKind

    kind = ModuleKind(args.module)
    card: ModuleCard | None = None
    loop: loopstats.LoopStats | None = None
    stats = CageStats()
    with node_resources(raise_stop) as resources:
        try:
            mem, bus = _attach(resources, args.memory, spec)
            set_wake = getattr(bus, "set_wake_filters", None)
            if set_wake is not None:
                set_wake([])
            rt = realtime.apply_for_bus(bus, realtime.Role.HOST, enabled=not args.no_realtime)
            from hil.bus.timebase import timebase_for

            tb = timebase_for(bus)
            card = ModuleCard(kind, mem, axes, cfg, traj, model, SERVO_PERIOD)
            node = f"vme-{kind.value}"
            modules = {kind.value: card.seq}  # (the figures' dicts, kept current in place every period)
            extra: dict[str, Any] = {"realtime": rt.as_dict(), "modules": modules}
            if kind == ModuleKind.CONTROLLER:
                extra["cage"] = card.monitor
            loop = loopstats.LoopStats(node, SERVO_PERIOD, tb.now, path=args.loop_stats, extra=extra)
            resources.callback(loop.remove)
            log.info("VME %s card: axes %s, %s control (%s)", kind.value, axes, args.mode, rt.summary())
            until = None if args.duration is None else tb.now() + args.duration
            record, figures, key, mover = loop.record, loop.extra, kind.value, card.mover
            update = card.mmi.update if kind == ModuleKind.CONTROLLER else None

            def on_tick(instant: float, spent: float) -> None:
                assert card is not None
                modules[key] = card.seq
                if update is not None:
                    update(card.g)
                elif mover is not None:  # the answer to the host's last move request (its record's words)
                    figures["move"] = mover.answer
                record(instant, spent)

            serve(tb, SERVO_PERIOD, card.offset, card.tick, None, stats, until, on_tick)  # (signals stop it)
        except NodeStop:
            log.info("VME %s card: stopping on signal", kind.value)
    if card is not None:
        stats.bad_records = card.bad_records
        if kind == ModuleKind.LOGGER and args.log is not None:
            card.logger.save(args.log, {"axes": list(axes), "mode": args.mode, "path": args.path})
        print(f"vme {kind.value}: {stats.summary()}{' ' + loop.summary() if loop else ''}", file=sys.stdout,
              flush=True)
    return 0
