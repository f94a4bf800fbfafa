"""``hil host``: the host's tools against a running system (started with ``hil up``).

    hil host download --axis 1 pid --param kp=8 --param kd=2.26
    hil host servo on --all            (off, reset; --axis N for one)
    hil host move 1=0.5 2=-0.3 [--scale 0.5]       joint space, jerk-limited, pre-tested, checked on arrival
    hil host move --cartesian 0.4,0.2,0.1,0        SCARA tool x,y,z,phi (m, m, m, rad)
    hil host move --system uniq 3=0.3              a seed 002 system: the VME cage's trajectory generator plays it
    hil host move --system uniq --cartesian 0.5,0,0.2            the UNIQ wrist x,y,z (m)
    hil host move --system uniq --sine 0,0,0.2 --frequency 0.75 --duration 1.4 [--lead-in 1]
    hil host step 1=1.0 2=1.0 --duration 2
    hil host log --duration 5 --signals position1,error1 --output run.mat [--can-log run.log]

Every command attaches to the system named by --system: a running system's name, a shipped
profile or a .toml file (default: scara, the system a bare hil up starts).

A move whose target is beyond an axis's soft limits ([axis.limits] of the system file) is refused
with a one-line error and nothing moves. A move that is played succeeds (exit 0) only when, within
--timeout s of bus time after its end, every axis is within --tolerance of its target and no axis
went beyond its soft limits on the way (a controller's overshoot); otherwise it prints where each
axis is and exits 1.

On a seed 002 system (``layout = "uniq"``) the move goes to the VME cage's trajectory generator through the
global memory (hil/cli/uniq_move.py): it pre-tests the path from the pose it commands and refuses it (one
line, exit 1, nothing moves) or plays it; the arrival is checked as above. A sine (``--sine``, one amplitude
per axis) is ramped in and out over ``--lead-in`` whole periods.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

DEFAULT_TOLERANCE = 0.005  # rad or m: how close to its target a move must end
DEFAULT_ARRIVAL = 2.0  # s of bus time a move may take, after its trajectory, to come within the tolerance


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("host", help="the host: download, servo, move, step, log",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(title="host commands", metavar="ACTION", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--system", metavar="SYSTEM",
                       help="a running system's name, a profile or a .toml file (default scara)")
        p.add_argument("--name", help="with a profile or file: the name it runs under (hil up --name)")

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
    p.add_argument("--settle", type=float, default=0.2, help="seconds to hold at the end (default 0.2)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"how close to its target each axis must end, rad or m (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--timeout", type=float, default=DEFAULT_ARRIVAL,
                   help=f"seconds of bus time after the settle to come within it (default {DEFAULT_ARRIVAL:g})")
    p.add_argument("--json", action="store_true", help="print the outcome per axis as JSON")
    p.add_argument("--sine", metavar="AMP,AMP,AMP", help="seed 002: a sine about the held pose, one amplitude "
                   "per axis (rad)")
    p.add_argument("--frequency", type=float, default=0.5, help="seed 002 sine: Hz (default 0.5)")
    p.add_argument("--duration", type=float, default=0.0, help="seed 002 sine: seconds at full amplitude "
                   "(whole periods); a line: its least duration")
    p.add_argument("--lead-in", type=int, default=1, help="seed 002 sine: whole periods of amplitude ramp in "
                   "and out (default 1)")
    p.set_defaults(func=_move)

    p = sub.add_parser("step", help="step the setpoints and hold them")
    common(p)
    p.add_argument("targets", nargs="+", metavar="AXIS=POSITION")
    p.add_argument("--duration", type=float, default=2.0, help="seconds of bus time to hold them (default 2)")
    p.set_defaults(func=_step)

    p = sub.add_parser("log", help="log signals every sample into a MATLAB file and CSV")
    common(p)
    p.add_argument("--duration", type=float, required=True, help="seconds of bus time (> 0)")
    p.add_argument("--signals", help="comma-separated (default: setpoint, position, error, velocity, dac per axis)")
    p.add_argument("--output", required=True, help=".mat file (the CSV goes beside it); checked before recording")
    p.add_argument("--can-log", metavar="FILE", help="also record the CAN traffic (hil bus record; .log .asc .blf ...)")
    p.add_argument("--json", action="store_true", help="print the files written as JSON")
    p.set_defaults(func=_log)


def _pairs(items: list[str], what: str, kind: type = float) -> dict[Any, float]:
    from hil.errors import ConfigError

    out: dict[Any, float] = {}
    form = "AXIS=POSITION such as 1=0.5 (axes numbered from 1)" if kind is int else "KEY=VALUE"
    for item in items:
        key, eq, value = item.partition("=")
        try:
            out[kind(key) if kind is int else key.strip()] = float(value)
        except ValueError:
            eq = ""
        if not eq or (kind is int and int(key) < 1):
            raise ConfigError(f"bad {what} {item!r}: expected {form}")
        if not math.isfinite(float(value)):
            raise ConfigError(f"bad {what} {item!r}: the value must be a finite number")
    return out


def _host(args: argparse.Namespace) -> Any:
    from hil.cli.common import load_named_system
    from hil.host.session import Host

    return Host.attach(load_named_system(args.system, args.name))


def _seconds(value: float, option: str, allow_zero: bool = True) -> float:
    """A number of seconds an option gives: finite and >= 0 (> 0 unless ``allow_zero``), else a one-line error."""
    from hil.errors import ConfigError

    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(f"{option} must be a finite number of seconds {'>=' if allow_zero else '>'} 0, "
                          f"got {value:g}")
    return value


def _download(args: argparse.Namespace) -> int:
    params = _pairs(args.param, "--param")  # checked before attaching
    with _host(args) as host:
        result = host.download(args.axis, args.model, params)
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
    from hil.host.session import HostError
    from hil.host.trajectory import Pose

    _seconds(args.settle, "--settle")
    _seconds(args.timeout, "--timeout")
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        raise ConfigError(f"--tolerance must be a finite number > 0, got {args.tolerance:g} (rad or m)")
    uniq = _uniq_system(args)
    if uniq is not None:
        return _move_uniq(args, uniq)
    if args.sine:
        raise ConfigError("--sine: only a seed 002 system (layout = \"uniq\") plays sines")
    pose: Pose | None = None
    targets: dict[Any, float] = {}
    if args.cartesian:  # the targets are checked before attaching, like the options
        try:
            x, y, z, phi = (float(v) for v in args.cartesian.split(","))
        except ValueError:
            raise ConfigError(f"--cartesian {args.cartesian!r}: expected X,Y,Z,PHI") from None
        pose = Pose(x, y, z, phi)
    elif not args.targets:
        raise ConfigError("give joint targets AXIS=POSITION or --cartesian X,Y,Z,PHI")
    else:
        targets = _pairs(args.targets, "target", int)
    with _host(args) as host:
        traj = host.plan_cartesian(pose) if pose is not None else host.plan_move(targets, args.scale)
        target = traj.final
        start = {a: host.position(a) for a in traj.axes}
        seen = {a: (start[a], start[a]) for a in traj.axes}  # lowest, highest actual position

        def watch(h: Any) -> None:
            for a in traj.axes:
                q = h.position(a)
                seen[a] = (min(seen[a][0], q), max(seen[a][1], q))

        def arrived() -> bool:
            return all(abs(host.position(a) - target[a]) <= args.tolerance for a in traj.axes)

        host.add_hook(watch)
        host.play(traj, args.settle)
        try:
            host.run_until(arrived, args.timeout, "arrival")
        except HostError:
            pass  # reported per axis below
        finally:
            host.remove_hook(watch)
        problems: list[str] = []
        lines: list[str] = []
        outcome: dict[str, Any] = {"axes": {}, "duration": traj.duration, "tolerance": args.tolerance}
        for a in traj.axes:
            q, lim = host.position(a), host.limits[a]
            err = q - target[a]
            lo, hi = seen[a]
            # an axis that starts beyond a soft limit (after an overshoot) may move back from there
            arrived_a = abs(err) <= args.tolerance
            inside = min(lim.lower, start[a]) <= lo and hi <= max(lim.upper, start[a])
            outcome["axes"][str(a)] = {"target": target[a], "position": q, "error": err, "lowest": lo,
                                       "highest": hi, "within_tolerance": arrived_a, "inside_soft_limits": inside}
            line = f"axis {a}: target {target[a]:.4f}, at {q:.4f} (error {err:+.4f})"
            if not arrived_a:
                problems.append(f"axis {a} is {abs(err):.4f} from its target {target[a]:g} (tolerance "
                                f"{args.tolerance:g}) {args.settle + args.timeout:g} s after the trajectory")
            if not inside:
                worst = lo if lo < min(lim.lower, start[a]) else hi
                problems.append(f"axis {a} went to {worst:.4f} on the way, beyond its soft limits "
                                f"{lim.lower:g}..{lim.upper:g} (the controller's overshoot)")
                line += f", went to {worst:.4f}: beyond the soft limits"
            lines.append(line)
        outcome["ok"] = not problems
        if args.json:
            print(json.dumps(outcome))
        else:
            print("\n".join(lines))
        if problems:
            raise HostError("move not completed: " + "; ".join(problems))
        if not args.json:
            print(f"moved axes {', '.join(map(str, traj.axes))} in {traj.duration:.3f} s, each within "
                  f"{args.tolerance:g} of its target")
    return 0


def _uniq_system(args: argparse.Namespace) -> Any:
    """The system if it is a seed 002 one (else None: the seed 000 path loads it again and reports its errors)."""
    from hil.cli.common import load_named_system
    from hil.errors import HilError

    try:
        system = load_named_system(args.system, args.name)
    except HilError:
        return None
    return system if system.is_uniq else None


def _move_uniq(args: argparse.Namespace, system: Any) -> int:
    """A move on a seed 002 system: requested from the VME cage's trajectory generator (hil/cli/uniq_move.py)."""
    from hil.cli import uniq_move
    from hil.errors import ConfigError
    from hil.host.session import Host, HostError

    if args.sine:
        if args.targets or args.cartesian:
            raise ConfigError("--sine plays about the held pose: give no targets and no --cartesian with it")
        for value, option in ((args.frequency, "--frequency"), (args.duration, "--duration")):
            if not math.isfinite(value):
                raise ConfigError(f"{option} must be a finite number, got {value:g}")
        move = uniq_move.sine_move(system, args.sine, args.frequency, args.duration, args.lead_in)
    elif args.cartesian:
        move = uniq_move.cartesian_move(args.cartesian)
    elif args.targets:
        move = uniq_move.joint_move(system, _pairs(args.targets, "target", int))
    else:
        raise ConfigError("give joint targets AXIS=POSITION, --cartesian X,Y,Z or --sine AMP,AMP,AMP")
    uniq_move.request(system, move, 0, args.scale)  # the limits and values checked before attaching
    _seconds(args.duration, "--duration")
    with Host.attach(system) as host:
        out = uniq_move.run(host, move, scale=args.scale, settle=args.settle, tolerance=args.tolerance,
                            timeout=args.timeout)
    print(json.dumps(out) if args.json else "\n".join(uniq_move.lines(out)))
    if out["problems"]:
        raise HostError("move not completed: " + "; ".join(out["problems"]))
    return 0


def _step(args: argparse.Namespace) -> int:
    _seconds(args.duration, "--duration")
    targets = _pairs(args.targets, "target", int)
    with _host(args) as host:
        traj = host.step(targets, args.duration)
        print(", ".join(f"axis {a}: setpoint {traj.final[a]:.4f}, at {host.position(a):.4f}" for a in traj.axes))
    return 0


def _writable(path: Path, option: str) -> None:
    """Fail now, with one line, when ``path`` cannot be written (not after the recording)."""
    from hil.errors import ConfigError

    existed = path.exists()
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot be written: {exc.strerror or exc}") from None
    if not existed:
        path.unlink(missing_ok=True)


def _log(args: argparse.Namespace) -> int:
    import can

    from hil.errors import ConfigError

    _seconds(args.duration, "--duration", allow_zero=False)
    mat = Path(args.output)
    if mat.suffix != ".mat":
        raise ConfigError(f"--output {args.output}: give a .mat file (the CSV goes beside it)")
    for path in (mat, mat.with_suffix(".csv")):
        _writable(path, "--output")
    if args.can_log:
        suffix = Path(args.can_log).suffix.lower()
        if suffix not in can.io.logger.MESSAGE_WRITERS:
            raise ConfigError(f"--can-log {args.can_log}: unknown log format {suffix or '(no suffix)'!r}; use one "
                              f"of {', '.join(sorted(can.io.logger.MESSAGE_WRITERS))}")
        _writable(Path(args.can_log), "--can-log")
    with _host(args) as host:
        signals = [s.strip() for s in args.signals.split(",")] if args.signals else None
        logger = host.start_log(signals)
        if args.can_log:
            host.start_recorder(args.can_log)
        host.run(args.duration)
        host.stop_log()
        frames = host.stop_recorder() if args.can_log else 0
        mat, csv = logger.save(mat)
    if args.json:
        print(json.dumps({"duration": args.duration, "mat": str(mat), "csv": str(csv), "can_log": args.can_log,
                          "can_frames": frames if args.can_log else None, "samples": len(logger.rows)}))
    else:
        print(f"logged {args.duration:g} s to {mat} and {csv}" + (f"; {frames} CAN frames to {args.can_log}"
                                                                  if args.can_log else ""))
    return 0
