"""``hil host``: the host's tools against a running system (started with ``hil up``).

    hil host download --axis 1 pid --param kp=8 --param kd=2.26
    hil host servo on --all            (off, reset; --axis N for one)
    hil host move 1=0.5 2=-0.3 [--scale 0.5]       joint space, jerk-limited, pre-tested
    hil host move --cartesian 0.4,0.2,0.1,0        SCARA tool x,y,z,phi (m, m, m, rad)
    hil host step 1=1.0 2=1.0 --duration 2
    hil host log --duration 5 --signals position1,error1 --output run.mat [--can run.log]

Every command attaches to the system named by ``--system`` (a profile or .toml file; default:
scara). A move that is not permissible is refused with a one-line error and nothing moves.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("host", help="the host: download, servo, move, step, log",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(title="host commands", metavar="ACTION", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--system", help="system file or profile (default scara)")
        p.add_argument("--name", help="the system's name if it was started under another (hil up --name)")

    p = sub.add_parser("download", help="download a control algorithm into a card")
    common(p)
    p.add_argument("--axis", type=int, required=True)
    p.add_argument("model", help="firmware model name (see docs/firmware.md)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(func=_download)

    p = sub.add_parser("servo", help="servo on / off / reset")
    common(p)
    p.add_argument("action", choices=("on", "off", "reset"))
    group = p.add_mutually_exclusive_group()
    group.add_argument("--axis", type=int, action="append")
    group.add_argument("--all", action="store_true", help="every axis (the default)")
    p.set_defaults(func=_servo)

    p = sub.add_parser("move", help="a jerk-limited move, pre-tested against the joint limits")
    common(p)
    p.add_argument("targets", nargs="*", metavar="AXIS=POSITION", help="joint targets (rad or m)")
    p.add_argument("--cartesian", metavar="X,Y,Z,PHI", help="SCARA tool pose instead (m, m, m down, rad)")
    p.add_argument("--scale", type=float, default=1.0, help="fraction of the velocity/acceleration/jerk limits")
    p.add_argument("--settle", type=float, default=0.2, help="seconds to hold at the end")
    p.set_defaults(func=_move)

    p = sub.add_parser("step", help="step the setpoints and hold them")
    common(p)
    p.add_argument("targets", nargs="+", metavar="AXIS=POSITION")
    p.add_argument("--duration", type=float, default=2.0)
    p.set_defaults(func=_step)

    p = sub.add_parser("log", help="log signals every sample into a MATLAB file and CSV")
    common(p)
    p.add_argument("--duration", type=float, required=True, help="seconds of bus time")
    p.add_argument("--signals", help="comma-separated (default: setpoint, position, error, velocity, dac per axis)")
    p.add_argument("--output", required=True, help=".mat file (the CSV goes beside it)")
    p.add_argument("--can-log", metavar="FILE", help="also record the CAN traffic (hil bus record; .log .asc .blf ...)")
    p.set_defaults(func=_log)


def _pairs(items: list[str], what: str, kind: type = float) -> dict[Any, float]:
    from hil.errors import ConfigError

    out: dict[Any, float] = {}
    for item in items:
        key, eq, value = item.partition("=")
        try:
            out[kind(key) if kind is int else key.strip()] = float(value)
        except ValueError:
            eq = ""
        if not eq:
            raise ConfigError(f"bad {what} {item!r}: expected KEY=VALUE")
    return out


def _host(args: argparse.Namespace) -> Any:
    from hil.host.session import Host
    from hil.host.system import load_system

    return Host.attach(load_system(args.system, args.name))


def _download(args: argparse.Namespace) -> int:
    with _host(args) as host:
        result = host.download(args.axis, args.model, _pairs(args.param, "--param"))
    print(f"axis {args.axis}: {result.model_name} v{result.model_version} running, CRC 0x{result.crc32:08X}, "
          f"{result.length} bytes in {result.elapsed * 1e3:.1f} ms")
    return 0


def _servo(args: argparse.Namespace) -> int:
    with _host(args) as host:
        axes = args.axis
        if args.action == "on":
            host.servo_on(axes)
        elif args.action == "off":
            host.servo_off(axes)
        else:
            host.reset(axes)
            host.run(0.05)
        chosen = axes or [a.axis for a in host.system.axes]
        print(", ".join(f"axis {a}: {'on' if host.servo_is_on(a) else 'off'}" for a in chosen))
    return 0


def _move(args: argparse.Namespace) -> int:
    from hil.errors import ConfigError
    from hil.host.trajectory import Pose

    with _host(args) as host:
        if args.cartesian:
            try:
                x, y, z, phi = (float(v) for v in args.cartesian.split(","))
            except ValueError:
                raise ConfigError(f"--cartesian {args.cartesian!r}: expected X,Y,Z,PHI") from None
            traj = host.plan_cartesian(Pose(x, y, z, phi))
        else:
            if not args.targets:
                raise ConfigError("give joint targets AXIS=POSITION or --cartesian X,Y,Z,PHI")
            traj = host.plan_move(_pairs(args.targets, "target", int), args.scale)
        host.play(traj, args.settle)
        print(f"moved axes {', '.join(map(str, traj.axes))} in {traj.duration:.3f} s: "
              + ", ".join(f"{a}={host.position(a):.4f}" for a in traj.axes))
    return 0


def _step(args: argparse.Namespace) -> int:
    with _host(args) as host:
        traj = host.step(_pairs(args.targets, "target", int), args.duration)
        print(", ".join(f"axis {a}: setpoint {traj.final[a]:.4f}, at {host.position(a):.4f}" for a in traj.axes))
    return 0


def _log(args: argparse.Namespace) -> int:
    with _host(args) as host:
        signals = [s.strip() for s in args.signals.split(",")] if args.signals else None
        logger = host.start_log(signals)
        if args.can_log:
            host.start_recorder(args.can_log)
        host.run(args.duration)
        host.stop_log()
        frames = host.stop_recorder() if args.can_log else 0
        mat, csv = logger.save(args.output)
    print(f"logged {args.duration:g} s to {mat} and {csv}" + (f"; {frames} CAN frames to {args.can_log}"
                                                              if args.can_log else ""))
    return 0
