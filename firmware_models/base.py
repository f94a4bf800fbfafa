"""The firmware-model seam: one base class, declared parameters, a per-sample template method.

A firmware model is the code a joint card runs each sample. It is installed with the package (or
by a third party through the ``hil.firmware_models`` entry point group); a download image carries
only its name, version, sample period and parameter values in the card's fixed point.

A subclass declares, as class attributes:

* ``name`` (at most 15 ASCII characters, the image's key), ``version`` (0..65535);
* ``parameters``: a tuple of :class:`ParamSpec` (name, fixed-point format, range, units, description,
  optional default);
* ``cycles``: its cost in C50 instruction cycles per sample (or override :meth:`cycle_cost`);
* ``supports_bumpless``: whether it can take over from a running model without a bump;
* ``sample_period_range``: the periods it accepts;

and implements the private hooks ``_setup`` (derive constants from ``self.p``), ``_reset``,
``_step`` (one sample) and, where it makes sense, ``_bumpless``, ``_stability`` and ``_state``.
The public methods (:meth:`step`, :meth:`transfer`, :meth:`reset`) check and account; the hooks
compute. Parameters reach the hooks already quantised to their declared format, so the model sees
exactly the numbers the C50 would have in its data memory.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

from firmware_models.errors import (
    ImageErrorCode,
    ParameterError,
    SampleRateError,
    TransferError,
    UnstableDesignError,
)
from firmware_models.fixedpoint import FixedFormat

C50_INSTRUCTIONS_PER_SECOND = 20_000_000  # 20 MIPS at a 40 MHz clock (seed 000 §4.5)
DEFAULT_SAMPLE_PERIOD = 1e-3
MAX_NAME_LENGTH = 15  # names are stored NUL-padded in 16 bytes
_V = TypeVar("_V", int, float)


def cycle_budget(sample_period: float) -> int:
    """C50 instruction cycles available in one sample: 20,000 at 1 ms."""
    return round(sample_period * C50_INSTRUCTIONS_PER_SECOND)


def _check_name(kind: str, name: str) -> None:
    if not name or len(name) > MAX_NAME_LENGTH or not name.isascii() or not name.isprintable():
        raise TypeError(f"{kind} name {name!r} must be 1..{MAX_NAME_LENGTH} printable ASCII characters")


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One declared parameter: where it lives in the card's fixed point and what it may be."""

    name: str
    fmt: FixedFormat
    minimum: float
    maximum: float
    units: str = ""
    description: str = ""
    default: float | None = None

    def __post_init__(self) -> None:
        _check_name("parameter", self.name)
        if not self.minimum <= self.maximum:
            raise TypeError(f"parameter {self.name}: minimum {self.minimum} > maximum {self.maximum}")
        for bound in (self.minimum, self.maximum):
            try:
                self.fmt.to_raw(bound)
            except ValueError as exc:
                raise TypeError(f"parameter {self.name}: range bound {bound} does not fit {self.fmt.name}") from exc
        if self.default is not None and not self.minimum <= self.fmt.quantise(self.default) <= self.maximum:
            raise TypeError(f"parameter {self.name}: default {self.default} outside its range")

    def encode(self, value: float, *, check_range: bool = True) -> int:
        """Physical value -> raw word in its format, checked against the declared range unless
        ``check_range`` is false (ParameterError otherwise)."""
        try:
            raw = self.fmt.to_raw(float(value))
        except (ValueError, TypeError, OverflowError) as exc:
            raise ParameterError(f"parameter {self.name}={value!r}: {exc}", ImageErrorCode.OUT_OF_RANGE) from exc
        if check_range:
            self.check_raw(raw)
        return raw

    def check_raw(self, raw: int) -> float:
        """Raw word -> physical value, checked against the format and the declared range."""
        if not self.fmt.fits(raw):
            raise ParameterError(f"parameter {self.name}: raw {raw} does not fit {self.fmt.name}")
        phys = self.fmt.to_phys(raw)
        if not self.minimum <= phys <= self.maximum:
            raise ParameterError(
                f"parameter {self.name}={phys:g} {self.units} outside {self.minimum:g}..{self.maximum:g}",
                ImageErrorCode.OUT_OF_RANGE,
            )
        return phys


@dataclass(frozen=True, slots=True)
class ParamValue:
    """Raw, physical and named views of one parameter value."""

    spec: ParamSpec
    raw: int

    @property
    def phys(self) -> float:
        return self.spec.fmt.to_phys(self.raw)

    @property
    def desc(self) -> str:
        units = f" {self.spec.units}" if self.spec.units else ""
        return f"{self.spec.name} = {self.phys:g}{units} ({self.spec.fmt.name} raw {self.raw})"


class ParameterSet(Mapping[str, ParamValue]):
    """A model's parameters, keyed by name, in declaration order."""

    def __init__(self, values: dict[str, ParamValue]) -> None:
        self._values = values

    def __getitem__(self, name: str) -> ParamValue:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def raw(self) -> dict[str, int]:
        return {k: v.raw for k, v in self._values.items()}

    def phys(self) -> dict[str, float]:
        return {k: v.phys for k, v in self._values.items()}


@dataclass(slots=True)
class SampleInputs:
    """What the card hands its model each sample, in physical units.

    Joint quantities are on the joint (output) side of the gear. ``axis`` is this card's axis number
    (1-based, as everywhere in hil); the ``joint_*`` tuples are the inter-card exchange, indexed by
    ``axis - 1`` and including this card's own joint; they are empty when the card runs alone.
    """

    index: int  # the card's sample counter
    period: float  # s
    setpoint_position: float = 0.0  # rad
    setpoint_velocity: float = 0.0  # rad/s
    setpoint_acceleration: float = 0.0  # rad/s^2
    position: float = 0.0  # rad, from the encoder counts
    velocity: float = 0.0  # rad/s, from the speed monitor through the A/D
    axis: int = 1
    joint_positions: tuple[float, ...] = ()  # rad
    joint_velocities: tuple[float, ...] = ()  # rad/s
    joint_setpoint_positions: tuple[float, ...] = ()  # rad
    joint_setpoint_velocities: tuple[float, ...] = ()  # rad/s
    joint_setpoint_accelerations: tuple[float, ...] = ()  # rad/s^2
    setpoint_current: float = 0.0  # A (current-loop models: the commanded motor current / torque)
    current: float = 0.0  # A, measured motor current (current-loop models)


@dataclass(slots=True)
class SampleOutputs:
    """What a model returns each sample.

    ``command_volts`` is the value for the card's D/A (the drive's current command, -10..+10 V);
    ``command`` is the same command in the model's physical units (``model.command_units``, e.g. N*m
    for the computed-torque model), for logs. Models that drive a PWM amplifier instead of the D/A
    (``uses_dac = False``) leave ``command_volts`` at 0 and fill ``pwm`` (0..255 counts) and
    ``pwm_reverse``. ``overrun`` is set by the base class when the declared cycle cost exceeds the
    budget of the sample period.
    """

    command_volts: float = 0.0
    command: float = 0.0
    saturated: bool = False
    overrun: bool = False
    pwm: int | None = None
    pwm_reverse: bool = False
    diagnostics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class StabilityReport:
    stable: bool
    margin: float  # > 0 is stable; the meaning is the model's (e.g. 1 - spectral radius)
    detail: str


class FirmwareModel(ABC):
    """Base of every firmware model. See the module docstring for what a subclass declares."""

    name: ClassVar[str]
    version: ClassVar[int] = 1
    description: ClassVar[str] = ""
    source: ClassVar[str] = ""  # where the control law comes from
    parameters: ClassVar[tuple[ParamSpec, ...]] = ()
    cycles: ClassVar[int] = 0  # declared C50 instruction cycles per sample
    supports_bumpless: ClassVar[bool] = False
    uses_dac: ClassVar[bool] = True
    command_units: ClassVar[str] = "V"
    sample_period_range: ClassVar[tuple[float, float]] = (1e-4, 1e-2)
    default_sample_period: ClassVar[float] = DEFAULT_SAMPLE_PERIOD
    _specs: ClassVar[dict[str, ParamSpec]] = {}

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        # An intermediate abstract base (hooks not implemented yet) declares nothing to check.
        # (ABCMeta sets __abstractmethods__ only after __init_subclass__ runs, so look at the hooks.)
        if any(getattr(getattr(cls, hook), "__isabstractmethod__", False) for hook in ("_step", "_reset")):
            return
        if not isinstance(getattr(cls, "name", None), str):
            raise TypeError(f"{cls.__qualname__}: a firmware model must declare name = '...'")
        _check_name("model", cls.name)
        if not 0 <= cls.version <= 0xFFFF:
            raise TypeError(f"model {cls.name}: version must be 0..65535")
        specs: dict[str, ParamSpec] = {}
        for spec in cls.parameters:
            if spec.name in specs:
                raise TypeError(f"model {cls.name}: parameter {spec.name} declared twice")
            specs[spec.name] = spec
        cls._specs = specs
        lo, hi = cls.sample_period_range
        if not 0 < lo <= cls.default_sample_period <= hi:
            raise TypeError(f"model {cls.name}: bad sample_period_range {cls.sample_period_range}")

    # --- construction ---------------------------------------------------------------------------

    def __init__(
        self, params: Mapping[str, float], sample_period: float | None = None, *, check: bool = True
    ) -> None:
        values = self._parameter_values(params, lambda spec, value: spec.encode(value), defaults=True)
        self._init_from_values(values, sample_period, check)

    @classmethod
    def from_raw(
        cls, raw: Mapping[str, int], sample_period: float | None = None, *, check: bool = True
    ) -> FirmwareModel:
        """Instantiate from raw fixed-point words (as decoded from an image). Every parameter must be given."""
        values = cls._parameter_values(raw, _checked_raw, defaults=False)
        self = cls.__new__(cls)
        self._init_from_values(values, sample_period, check)
        return self

    @classmethod
    def encode_parameters(cls, params: Mapping[str, float], *, check_range: bool = True) -> dict[str, int]:
        """Physical values -> raw words, with the same checks as the constructor (unknown and missing
        names, defaults filled in, each value quantised to its format and, unless ``check_range`` is
        false, inside its declared range) but without instantiating the model."""
        values = cls._parameter_values(params, lambda spec, value: spec.encode(value, check_range=check_range),
                                       defaults=True)
        return {name: v.raw for name, v in values.items()}

    @classmethod
    def _parameter_values(
        cls, given: Mapping[str, _V], raw_of: Callable[[ParamSpec, _V], int], *, defaults: bool
    ) -> dict[str, ParamValue]:
        """The one parameter check: no unknown name, every declared one given (or, with ``defaults``,
        defaulted), each value turned into its raw word by ``raw_of`` (which raises ParameterError)."""
        for key in given:
            if key not in cls._specs:
                raise ParameterError(f"{cls.name}: unknown parameter {key!r}", ImageErrorCode.UNKNOWN_PARAMETER)
        values: dict[str, ParamValue] = {}
        for spec in cls.parameters:
            value: Any
            if spec.name in given:
                value = given[spec.name]
            elif defaults and spec.default is not None:
                value = spec.default
            else:
                raise ParameterError(f"{cls.name}: missing parameter {spec.name!r}", ImageErrorCode.MISSING_PARAMETER)
            values[spec.name] = ParamValue(spec, raw_of(spec, value))
        return values

    def _init_from_values(self, values: dict[str, ParamValue], sample_period: float | None, check: bool) -> None:
        if sample_period is None:
            sample_period = self.default_sample_period
        lo, hi = self.sample_period_range
        if not (math.isfinite(sample_period) and lo * (1 - 1e-9) <= sample_period <= hi * (1 + 1e-9)):
            raise SampleRateError(
                f"{self.name} runs at sample periods {lo * 1e6:g}..{hi * 1e6:g} us, not {sample_period * 1e6:g} us"
            )
        self.params = ParameterSet(values)
        self.p: dict[str, float] = {k: v.phys for k, v in values.items()}
        self.sample_period = float(sample_period)
        self.samples = 0
        self.overruns = 0
        self._setup()
        self.budget = cycle_budget(self.sample_period)
        self._overrun = self.cycle_cost() > self.budget
        if check:
            report = self.stability()
            if report is not None and not report.stable:
                raise UnstableDesignError(f"{self.name}: unstable design: {report.detail}")
        self._reset()

    # --- the public template methods ------------------------------------------------------------

    def step(self, inputs: SampleInputs) -> SampleOutputs:
        """Run one sample: the hook computes, the base accounts samples and overruns."""
        out = self._step(inputs)
        self.samples += 1
        if self._overrun:
            out.overrun = True
            self.overruns += 1
        return out

    def reset(self) -> None:
        """Clear the internal state (integrators, estimates back to their downloaded values)."""
        self.samples = 0
        self.overruns = 0
        self._reset()

    def transfer(self, inputs: SampleInputs, previous_command: float) -> None:
        """Take over from a running model without a bump: the next output continues ``previous_command``.

        ``previous_command`` is in volts for D/A models (the last D/A output) and in PWM-equivalent
        volts for PWM models. Raises :class:`TransferError` for a model without bumpless transfer.
        """
        if not self.supports_bumpless:
            raise TransferError(f"{self.name} does not support bumpless transfer")
        self._bumpless(inputs, float(previous_command))

    def cycle_cost(self) -> int:
        """Declared C50 instruction cycles per sample (may depend on parameters)."""
        return self.cycles

    @property
    def overrun_expected(self) -> bool:
        """True when the declared cost exceeds the cycle budget of the sample period."""
        return self._overrun

    def stability(self) -> StabilityReport | None:
        """The model's stability check on its quantised parameters, or None where nothing is checkable."""
        return self._stability()

    def state(self) -> dict[str, float]:
        """A snapshot of the internal state, for status and logs."""
        return self._state()

    @classmethod
    def param_spec(cls, name: str) -> ParamSpec:
        return cls._specs[name]

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        """A complete, valid parameter set (used by tests, the bench and the docs)."""
        return {s.name: s.default for s in cls.parameters if s.default is not None}

    # --- hooks ----------------------------------------------------------------------------------

    def _setup(self) -> None:  # noqa: B027 - an optional hook, empty by design
        """Derive per-sample constants from ``self.p`` and ``self.sample_period``."""

    @abstractmethod
    def _reset(self) -> None:
        """Set the internal state to its initial value."""

    @abstractmethod
    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        """Compute one sample."""

    def _bumpless(self, inputs: SampleInputs, previous_command: float) -> None:
        raise TransferError(f"{self.name} does not support bumpless transfer")

    def _stability(self) -> StabilityReport | None:
        return None

    def _state(self) -> dict[str, float]:
        return {}

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} v{self.version} T={self.sample_period * 1e3:g} ms>"


def _checked_raw(spec: ParamSpec, raw: int) -> int:
    """A raw word from an image, checked against its format and range; returned unchanged."""
    spec.check_raw(raw)
    return raw
