"""System files: one TOML file describes a whole emulated controller (SYSTEM.md §2, issue 6 item 1).

    from hil.host.system import load_system
    system = load_system("scara")            # a shipped profile by name, or a path to a .toml file
    system.axes[0].firmware.model            # "pid"

A file has the tables ``[system]``, ``[bus]``, ``[plant]``, ``[supervise]`` and one ``[[axis]]``
per joint card (schema in docs/host.md). Every key is checked when the file is loaded: an unknown
key, a value of the wrong type or outside its range, an unknown plant or firmware model, firmware
parameters the model would refuse and drive parameters the drive would refuse all raise
:class:`SystemFileError` naming the file, the key path and the value, before anything starts.
Shipped profiles live in ``hil/systems/`` and are found by name (:func:`profile_names`).
"""

from __future__ import annotations

import math
import re
import reprlib
import tomllib
from dataclasses import dataclass, field, replace
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

from hil.bus.modes import TimeMode
from hil.bus.server import Transport
from hil.bus.spec import DEFAULT_SYSTEM, BusSpec, parse_bus_spec
from hil.errors import ConfigError
from hil.host.uniq_system import UniqCardConfig, VmeConfig, number_text, parse_uniq, parse_vme

PROFILE_PACKAGE = "hil"  # profiles are package data: hil/systems/*.toml
PROFILE_DIR = "systems"
DEFAULT_PROFILE = DEFAULT_SYSTEM  # what a bare `hil up` starts: the default system (hil.bus.spec)
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")
MAX_AXES = 8
MAX_FILE_BYTES = 256 * 1024  # a system file is a few KiB; anything this large is not one
MAX_NESTING = 8  # levels of tables and arrays a system file needs at most ([[axis]] > firmware > params: 4)
_SHOWN = reprlib.Repr()  # a value in an error message: one short line, however nested
_SHOWN.maxlevel, _SHOWN.maxstring, _SHOWN.maxother = 3, 60, 60


class SystemFileError(ConfigError):
    """A system file that cannot be used; the message names the file, the key and the value."""


class CpuPlacement(Enum):
    """Where the launcher lets the nodes run (docs/architecture.md "CPU placement")."""

    AUTO = "auto"  # spread in lock-step time; paced, the real-time scheduler's (it moves a woken node to a free CPU)
    SPREAD = "spread"  # an axis's nodes on one CPU, the axes round-robin; SYNC and the plant apart
    NONE = "none"  # wherever the kernel's scheduler puts them


class CpuIdle(Enum):
    """What idle CPUs do while the system runs (docs/architecture.md "CPU idle")."""

    POLL = "poll"  # the launcher asks for a 0 us wake-up latency (PM QoS): idle CPUs poll, wake-ups are quick
    SLEEP = "sleep"  # the kernel's own idle states: less power, slower wake-ups


class RestartPolicy(Enum):
    NEVER = "never"  # a crashed process is reported, nothing else
    ON_FAILURE = "on-failure"  # restarted when it exits with a non-zero status or a signal
    ALWAYS = "always"  # restarted whenever it exits while the system is up


@dataclass(frozen=True)
class BusConfig:
    spec: BusSpec  # hil:NAME (the emulated bus, started by hil up) or any python-can IFACE:CHANNEL
    quantum: float = 10e-6  # s, lock-step frame latency
    bitrate: float | None = None  # bit/s: model the wire's timing and measure bus load
    transport: str | None = None  # emulated bus: "ring" (shared-memory rings) or "relay"; None: the server's default

    @property
    def can(self) -> str:
        """The ``--can`` text of the bus (what the state file and the nodes' command lines carry)."""
        return str(self.spec)

    @property
    def emulated(self) -> bool:
        return self.spec.is_emulated

    @property
    def name(self) -> str:
        """The emulated bus's name (the channel of ``hil:NAME``)."""
        return self.spec.channel

    @property
    def mech(self) -> BusSpec:
        """The mechanical link segment of the emulated bus (``hil:NAME/mech``), where the plant sits."""
        return BusSpec("hil", f"{self.spec.channel}/mech")


@dataclass(frozen=True)
class PlantConfig:
    model: str
    payload: float | None = None
    initial: tuple[float, ...] | None = None
    friction: bool = True
    rotor_inertia: tuple[float, ...] | None = None  # kg*m^2 per joint, motor side (None: the model's default)


@dataclass(frozen=True)
class SuperviseConfig:
    restart: RestartPolicy = RestartPolicy.ON_FAILURE
    max_restarts: int = 3
    ready_timeout: float = 30.0  # wall s for each role's nodes to join, and for the cards to report ready
    stop_timeout: float = 5.0  # wall s a process gets between SIGTERM and SIGKILL
    redownload: bool = True  # download a restarted card's algorithm again
    cpus: CpuPlacement = CpuPlacement.AUTO  # where the nodes run
    cpu_idle: CpuIdle = CpuIdle.POLL  # what idle CPUs do meanwhile


@dataclass(frozen=True)
class FirmwareConfig:
    model: str
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class LimitConfig:
    """Joint limits for trajectories (joint side: rad or m; per second, squared, cubed)."""

    lower: float
    upper: float
    velocity: float
    acceleration: float
    jerk: float


@dataclass(frozen=True)
class AxisConfig:
    axis: int  # 1-based joint number: card n-1's window, plant joint n
    drive_node: int  # CANopen node id of the axis's servo drive
    firmware: FirmwareConfig | None
    limits: LimitConfig
    drive: dict[str, float] = field(default_factory=dict)  # hil drive --param KEY=VALUE
    card_node: int | None = None  # the card's own CANopen node id (boot-up, heartbeat); None: silent
    uniq: UniqCardConfig | None = None  # layout "uniq": an amplifier and a UNIQ card instead of a drive and a card

    @property
    def card(self) -> int:
        """The card window index (0-based) in the global memory."""
        return self.axis - 1

    def drive_params(self) -> list[str]:
        return [f"{key}={number_text(value)}" for key, value in self.drive.items()]


@dataclass(frozen=True)
class System:
    name: str
    description: str
    time_mode: TimeMode
    sample_period: float
    layout: str
    heartbeat: float  # s: the cards' CANopen heartbeat period
    bus: BusConfig
    plant: PlantConfig | None
    supervise: SuperviseConfig
    axes: tuple[AxisConfig, ...]
    source: str = "<memory>"
    vme: VmeConfig | None = None  # a uniq system's VME cage (None: no support modules run)

    @property
    def memory(self) -> str:
        """The global memory's name."""
        return self.name

    @property
    def lockstep(self) -> bool:
        return self.time_mode is TimeMode.LOCKSTEP

    @property
    def is_uniq(self) -> bool:
        """Seed 002's system: per axis a PWM amplifier (hil amp) and a UNIQ card (hil uniq)."""
        return self.layout == "uniq"

    def axis(self, number: int) -> AxisConfig:
        for ax in self.axes:
            if ax.axis == number:
                return ax
        known = ", ".join(str(a.axis) for a in self.axes)
        raise ConfigError(f"system {self.name!r} has no axis {number} (axes: {known})")

    def renamed(self, name: str) -> System:
        """The same system under another name (bus and memory), e.g. for parallel test runs."""
        _check_name(name, self.source, "system.name")
        bus = self.bus
        if bus.emulated:
            bus = replace(bus, spec=BusSpec(bus.spec.interface, name, dict(bus.spec.options)))
        return replace(self, name=name, bus=bus)


# ----------------------------------------------------------------------------------------------- parsing


class _Reader:
    """Reads one table, remembering which keys were used so unknown ones can be reported."""

    def __init__(self, source: str, path: str, table: Any) -> None:
        self.source = source
        self.path = path
        if not isinstance(table, dict):
            raise self.error(path, table, "must be a table")
        self.table = table
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, key: str, value: Any, why: str) -> SystemFileError:
        return SystemFileError(f"system file {self.source}: {key} = {_shown(value)}: {why}")

    def get(self, name: str, kind: type | tuple[type, ...], default: Any = ..., why: str = "") -> Any:
        self.used.add(name)
        if name not in self.table:
            if default is ...:
                raise SystemFileError(f"system file {self.source}: missing key {self.key(name)}")
            return default
        value = self.table[name]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            names = " or ".join(k.__name__ for k in kinds)
            raise self.error(self.key(name), value, why or f"must be {names}")
        return value

    def number(self, name: str, default: Any = ..., lo: float = -math.inf, hi: float = math.inf,
               open_lo: bool = False) -> Any:
        value = self.get(name, float, default)
        if value is None or (value is default and default is not ...):
            return value
        if not math.isfinite(value) or value < lo or value > hi or (open_lo and value <= lo):
            if open_lo:
                rng = f"> {lo:g}" + ("" if hi == math.inf else f" and <= {hi:g}")
            else:
                rng = f">= {lo:g}" if hi == math.inf else f"{lo:g}..{hi:g}"
            raise self.error(self.key(name), value, f"must be a finite number {rng}")
        return value

    def integer(self, name: str, default: Any = ..., lo: int = -(2**63), hi: int = 2**63) -> Any:
        value = self.get(name, int, default)
        if value is default and default is not ...:
            return value
        if not lo <= value <= hi:
            raise self.error(self.key(name), value, f"must be an integer {lo}..{hi}")
        return value

    def choice(self, name: str, enum: type[Enum], default: Any = ...) -> Any:
        value = self.get(name, str, default)
        if value is None or isinstance(value, enum):
            return value
        try:
            return enum(value)
        except ValueError:
            raise self.error(self.key(name), value, f"must be one of {', '.join(str(m.value) for m in enum)}") from None

    def sub(self, name: str, default: Any = ...) -> _Reader | None:
        self.used.add(name)
        if name not in self.table:
            if default is ...:
                raise SystemFileError(f"system file {self.source}: missing table [{self.key(name)}]")
            return None
        return _Reader(self.source, self.key(name), self.table[name])

    def done(self) -> None:
        for name in self.table:
            if name not in self.used:
                known = ", ".join(sorted(self.used))
                raise self.error(self.key(name), self.table[name], f"unknown key (known: {known})")


def _shown(value: Any) -> str:
    return _SHOWN.repr(value)


def _check_name(name: str, source: str, key: str) -> None:
    if not NAME_RE.match(name):
        raise SystemFileError(f"system file {source}: {key} = {name!r}: must be 1-32 letters, digits, '-' or '_'")


def parse_system(data: dict[str, Any], source: str = "<memory>") -> System:
    """Validate a parsed TOML document and build the :class:`System`."""
    top = _Reader(source, "", data)

    sysr = top.sub("system")
    assert sysr is not None
    name = sysr.get("name", str)
    _check_name(name, source, "system.name")
    description = sysr.get("description", str, "")
    time_mode = sysr.choice("time_mode", TimeMode, TimeMode.LOCKSTEP)
    period = sysr.number("sample_period", 0.001, 1e-4, 1e-2)
    layout = sysr.get("layout", str, "scara")
    heartbeat = sysr.number("heartbeat", 0.1, 0.001, 10.0)
    from hil.memory import CardLayout

    if layout.upper() not in CardLayout.__members__:
        known = ", ".join(m.lower() for m in CardLayout.__members__)
        raise sysr.error("system.layout", layout, f"must be one of {known}")
    sysr.done()

    busr = top.sub("bus")
    assert busr is not None
    can_text = busr.get("can", str)
    try:
        spec = parse_bus_spec(can_text)
    except ConfigError as exc:
        raise busr.error("bus.can", can_text, str(exc)) from None
    if spec.interface == "hil" and ("/" in spec.channel or not NAME_RE.match(spec.channel)):
        raise busr.error("bus.can", can_text, "the emulated bus needs a plain name: hil:NAME")
    if spec.interface != "hil" and time_mode is TimeMode.LOCKSTEP:
        raise busr.error("bus.can", can_text, "a real CAN interface needs system.time_mode = \"paced\"")
    transport = busr.choice("transport", Transport, None)
    bus = BusConfig(spec, busr.number("quantum", 10e-6, 1e-7, 1e-4),
                    busr.number("bitrate", None, 1e4, 8e6), None if transport is None else transport.value)
    busr.done()

    plant: PlantConfig | None = None
    model_axes: list[Any] = []
    plantr = top.sub("plant", None)
    if plantr is not None:
        from hil.plant import registry as plant_registry

        pmodel = plantr.get("model", str)
        if pmodel not in plant_registry.names():
            known = ", ".join(plant_registry.names())
            raise plantr.error("plant.model", pmodel, f"unknown plant model; known: {known}")
        payload = plantr.number("payload", None, 0.0, 1000.0)
        initial = plantr.get("initial", list, None)
        if initial is not None:
            if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in initial):
                raise plantr.error("plant.initial", initial, "must be a list of numbers")
            initial = tuple(float(v) for v in initial)
        rotor = plantr.get("rotor_inertia", list, None)
        if rotor is not None:
            if not all(isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < 1 for v in rotor):
                raise plantr.error("plant.rotor_inertia", rotor, "must be a list of numbers 0 <= J < 1 kg*m^2")
            rotor = tuple(float(v) for v in rotor)
        plant = PlantConfig(pmodel, payload, initial, plantr.get("friction", bool, True), rotor)
        plantr.done()
        model_axes = list(plant_registry.create(pmodel, payload=payload).axes)
        if rotor is not None and len(rotor) != len(model_axes):
            raise plantr.error("plant.rotor_inertia", list(rotor), f"needs {len(model_axes)} values for plant {pmodel}")
        if initial is not None and len(initial) != len(model_axes):
            raise plantr.error("plant.initial", list(initial), f"needs {len(model_axes)} positions for plant {pmodel}")
        if initial is not None:
            for ax, q in zip(model_axes, initial, strict=True):
                if not ax.lower <= q <= ax.upper:
                    raise plantr.error("plant.initial", list(initial),
                                       f"{ax.name} = {q} is outside its stops {ax.lower}..{ax.upper}")
    elif bus.emulated:
        raise SystemFileError(f"system file {source}: missing table [plant] (an emulated bus needs a plant)")

    supr = top.sub("supervise", None)
    if supr is None:
        supervise = SuperviseConfig()
    else:
        supervise = SuperviseConfig(
            supr.choice("restart", RestartPolicy, RestartPolicy.ON_FAILURE),
            supr.integer("max_restarts", 3, 0, 100),
            supr.number("ready_timeout", 30.0, 0.1, 600.0),
            supr.number("stop_timeout", 5.0, 0.1, 60.0),
            supr.get("redownload", bool, True),
            supr.choice("cpus", CpuPlacement, CpuPlacement.AUTO),
            supr.choice("cpu_idle", CpuIdle, CpuIdle.POLL),
        )
        supr.done()

    top.used.add("axis")
    raw_axes = data.get("axis")
    if not isinstance(raw_axes, list) or not raw_axes:
        raise top.error("axis", raw_axes, "needs one or more [[axis]] tables")
    if len(raw_axes) > MAX_AXES:
        raise top.error("axis", f"{len(raw_axes)} tables", f"at most {MAX_AXES} axes")
    axes = [_parse_axis(source, i, raw, period, model_axes, layout.lower() == "uniq") for i, raw in enumerate(raw_axes)]
    numbers = [a.axis for a in axes]
    if sorted(numbers) != list(range(1, len(axes) + 1)):
        raise top.error("axis[*].axis", numbers, f"axes must be numbered 1..{len(axes)}, each once")
    nodes = [a.drive_node for a in axes]
    if len(set(nodes)) != len(nodes):
        raise top.error("axis[*].drive_node", nodes, "node ids must be distinct")
    if model_axes and len(axes) > len(model_axes):
        raise top.error("axis", f"{len(axes)} tables",
                        f"plant {plant.model if plant else ''} has {len(model_axes)} joints")
    vme = parse_vme(top, layout.lower() == "uniq", len(axes))
    top.done()
    return System(name, description, time_mode, period, layout.lower(), heartbeat, bus, plant, supervise,
                  tuple(sorted(axes, key=lambda a: a.axis)), source, vme)


def _parse_axis(source: str, index: int, raw: Any, period: float, model_axes: list[Any],
                is_uniq: bool = False) -> AxisConfig:
    r = _Reader(source, f"[[axis]] #{index + 1}", raw)  # the file's n-th [[axis]] table, counted from 1
    uniq = parse_uniq(r, is_uniq, period)
    number = r.integer("axis", lo=1, hi=MAX_AXES)
    node = r.integer("drive_node", number, 1, 127)
    card_node = r.integer("card_node", 0x20 + number, 0, 127)
    if card_node == node:
        raise r.error(r.key("card_node"), card_node, "must differ from drive_node")
    joint = model_axes[number - 1] if number <= len(model_axes) else None

    drive: dict[str, float] = {}
    driver = r.sub("drive", None)
    if driver is not None:
        from hil.servo_drive.params import parse_params

        for key, value in driver.table.items():
            driver.used.add(key)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise driver.error(driver.key(key), value, "must be a number")
            try:
                parse_params([f"{key}={number_text(value)}"])
            except ConfigError as exc:
                raise driver.error(driver.key(key), value, str(exc)) from None
            drive[key] = value

    firmware: FirmwareConfig | None = None
    fwr = r.sub("firmware", None)
    if fwr is not None:
        from firmware_models import FirmwareError, get_model

        model_name = fwr.get("model", str)
        try:
            cls = get_model(model_name)
        except FirmwareError as exc:
            raise fwr.error(fwr.key("model"), model_name, str(exc)) from None
        paramr = fwr.sub("params", None)
        params: dict[str, float] = {}
        if paramr is not None:
            for key, value in paramr.table.items():
                paramr.used.add(key)
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise paramr.error(paramr.key(key), value, "must be a number")
                params[key] = float(value)
        fwr.done()
        try:
            cls(params, period)
        except FirmwareError as exc:
            raise fwr.error(fwr.key("params"), params, f"firmware model {model_name}: {exc}") from None
        firmware = FirmwareConfig(model_name, params)

    limr = r.sub("limits", None)
    if limr is None and joint is None:
        raise SystemFileError(f"system file {source}: [[axis]] #{index + 1} needs a [axis.limits] table "
                              "(no plant to take them from)")
    lower_default = joint.lower if joint is not None else ...
    upper_default = joint.upper if joint is not None else ...
    if limr is None:
        limr = _Reader(source, f"[[axis]] #{index + 1}.limits", {})
    lower = limr.number("lower", lower_default)
    upper = limr.number("upper", upper_default)
    if not lower < upper:
        raise limr.error(limr.key("upper"), upper, f"must be above lower = {lower}")
    if joint is not None and (lower < joint.lower or upper > joint.upper):
        raise limr.error(limr.key("lower/upper"), [lower, upper],
                         f"outside the plant's end stops {joint.lower}..{joint.upper} of {joint.name}")
    limits = LimitConfig(lower, upper, limr.number("velocity", 1.0, 0.0, 1e4, open_lo=True),
                         limr.number("acceleration", 5.0, 0.0, 1e6, open_lo=True),
                         limr.number("jerk", 50.0, 0.0, 1e9, open_lo=True))
    limr.done()
    r.done()
    return AxisConfig(number, node, firmware, limits, drive, card_node or None, uniq)


# ----------------------------------------------------------------------------------------------- loading


def profile_names() -> list[str]:
    """The shipped system profiles (``hil/systems/*.toml``)."""
    root = resources.files(PROFILE_PACKAGE).joinpath(PROFILE_DIR)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def resolve(spec: str | Path | None) -> tuple[str, str]:
    """``(source, text)`` of a system given as a profile name, a path, or None (the default)."""
    if spec is None:
        spec = DEFAULT_PROFILE
    path = Path(spec)
    if path.suffix == ".toml" or path.exists() or "/" in str(spec):
        try:
            with open(path, "rb") as f:
                data = f.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise SystemFileError(f"system file {path}: {exc.strerror or exc}") from None
        return str(path), _text(str(path), data)
    name = str(spec)
    if name not in profile_names():
        raise SystemFileError(f"no system file {name!r}: give a path to a .toml file or one of "
                              f"the shipped profiles {', '.join(profile_names())}")
    res = resources.files(PROFILE_PACKAGE).joinpath(PROFILE_DIR, f"{name}.toml")
    return f"{name} ({res})", res.read_text(encoding="utf-8")


def _text(source: str, data: bytes) -> str:
    """The file's bytes as text: at most MAX_FILE_BYTES of UTF-8 without NUL (a binary file is refused)."""
    if len(data) > MAX_FILE_BYTES:
        raise SystemFileError(f"system file {source}: larger than {MAX_FILE_BYTES // 1024} KiB: not a system file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SystemFileError(f"system file {source}: not UTF-8 text (byte 0x{data[exc.start]:02X} at offset "
                              f"{exc.start}): not a system file") from None
    if (nul := text.find("\0")) >= 0:
        raise SystemFileError(f"system file {source}: binary data (a NUL byte at offset {nul}): not a system file")
    return text


def _nesting(value: Any, limit: int) -> int | None:
    """``limit + 1`` when tables and arrays nest deeper than ``limit`` (None when not), without recursion."""
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if depth > limit:
            return depth
        if isinstance(item, dict):
            stack.extend((v, depth + 1) for v in item.values())
        elif isinstance(item, list):
            stack.extend((v, depth + 1) for v in item)
    return None


def source_path(source: str) -> str:
    """The file a :attr:`System.source` names: a path, or ``"PROFILE (PATH)"`` for a shipped profile."""
    if source.endswith(")") and " (" in source:
        return source.split(" (", 1)[1][:-1]
    return source


def load_system(spec: str | Path | None = None, name: str | None = None) -> System:
    """Load and validate a system file (profile name, path or None for the default profile).

    ``name`` overrides ``system.name`` (the bus and memory names), e.g. for parallel test runs.
    Every file that cannot be used raises :class:`SystemFileError`, whatever is wrong with it.
    """
    source, text = resolve(spec)
    return loads_system(text, source, name)


def loads_system(text: str, source: str = "<string>", name: str | None = None) -> System:
    if len(text) > MAX_FILE_BYTES:
        raise SystemFileError(f"system file {source}: larger than {MAX_FILE_BYTES // 1024} KiB: not a system file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SystemFileError(f"system file {source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise SystemFileError(f"system file {source}: not valid TOML: arrays or tables nested too deeply "
                              f"(a system file needs {MAX_NESTING} levels at most)") from None
    if (depth := _nesting(data, MAX_NESTING)) is not None:
        raise SystemFileError(f"system file {source}: arrays or tables nested more than {depth - 1} levels deep "
                              "(a system file needs no more)")
    system = parse_system(data, source)
    return system.renamed(name) if name else system
