"""Campaign files: a base system, the parameters of every run, the metrics (docs/campaigns.md).

    campaign = load_campaign("campaigns/seed000.toml")          # quick=True: the file's [quick] subset
    for run in campaign.runs: run.run_id, run.params

A file has ``[campaign]`` (name, system, metrics, per-run wall timeout), ``[fixed]`` (parameters of
every run), ``[sweep]`` (each key a list of values: every combination), ``[sample]`` (``count``
runs with each key drawn uniformly from a ``[lo, hi]`` range or from a list, by a seeded generator)
and ``[quick]`` (keys of ``campaign``, ``fixed``, ``sweep`` and ``sample`` that replace the file's when
``--quick`` is given). A run's parameters are fixed, then swept, then sampled; its id is a hash of
them and of the base system's text, so the same run has the same id in every campaign that has it,
and changing the system file or a parameter makes it a new run.

Every key and value is checked here (:mod:`hil.campaign.params` knows the parameters), before any
run starts: a bad file raises :class:`CampaignError` naming the file, the key and the value.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import random
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.campaign.metrics import check_metric
from hil.campaign.params import check_value, describe_parameters, lookup
from hil.errors import ConfigError
from hil.host.system import System, load_system, resolve

MAX_RUNS = 100_000
MAX_FILE_BYTES = 256 * 1024
DEFAULT_METRICS = ("max_error.1", "final_error.1", "rms_error.1", "settling_time.1", "overshoot.1")
DEFAULT_TIMEOUT = 900.0  # wall s one run may take before it is stopped and recorded as failed


class CampaignError(ConfigError):
    """A campaign file that cannot be used; the message names the file, the key and the value."""


@dataclass(frozen=True)
class RunSpec:
    """One run: its id, its parameters (JSON-able values) and what it needs to start."""

    run_id: str
    index: int
    params: dict[str, Any]
    system_spec: str  # profile name or path of the base system
    metrics: tuple[str, ...]
    timeout: float
    keep_logs: bool = False  # keep the run's CAN log and signals (OUT/runs/RUN_ID/); not part of the run's id

    def to_json(self) -> str:
        return json.dumps({"run_id": self.run_id, "index": self.index, "params": self.params,
                           "system_spec": self.system_spec, "metrics": list(self.metrics),
                           "timeout": self.timeout, "keep_logs": self.keep_logs}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RunSpec:
        d = json.loads(text)
        return cls(d["run_id"], d["index"], d["params"], d["system_spec"], tuple(d["metrics"]), d["timeout"],
                   bool(d.get("keep_logs", False)))


@dataclass(frozen=True)
class Campaign:
    name: str
    source: str
    system_spec: str
    system: System
    metrics: tuple[str, ...]
    swept: tuple[str, ...]  # parameters that vary across runs (swept or sampled), in file order
    runs: tuple[RunSpec, ...]
    timeout: float


def canonical(value: Any) -> str:
    """The one text of a parameter value (table column, hash input)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def run_id(system_text: str, params: dict[str, Any]) -> str:
    digest = hashlib.sha256(system_text.encode())
    digest.update(canonical(params).encode())
    return digest.hexdigest()[:16]


class _File:
    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, key: str, value: Any, why: str) -> CampaignError:
        shown = canonical(value) if not isinstance(value, str) else repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        return CampaignError(f"campaign file {self.source}: {key} = {shown}: {why}")

    def table(self, data: dict[str, Any], key: str, known: tuple[str, ...] | None = None) -> dict[str, Any]:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise self.error(key, value, "must be a table")
        if known is not None:
            for k in value:
                if k not in known:
                    raise self.error(f"{key}.{k}", value[k], f"unknown key (known: {', '.join(known)})")
        return value

    def param(self, key: str, name: str, value: Any) -> Any:
        try:
            return check_value(name, value)
        except ConfigError as exc:
            raise self.error(f"{key}.{name}", value, str(exc)) from None


CAMPAIGN_KEYS = ("name", "system", "metrics", "timeout", "description", "keep_logs")
SAMPLE_KEYS = ("count", "seed", "ranges")
TOP_KEYS = ("campaign", "fixed", "sweep", "sample", "quick")


def _merged(data: dict[str, Any], quick: bool, f: _File) -> dict[str, Any]:
    """The file's tables with ``[quick]``'s replacing theirs, key by key, when ``quick``."""
    for key in data:
        if key not in TOP_KEYS:
            raise f.error(key, data[key], f"unknown table (known: {', '.join(TOP_KEYS)})")
    out = {k: dict(data.get(k, {})) if isinstance(data.get(k, {}), dict) else data[k] for k in TOP_KEYS[:4]}
    q = f.table(data, "quick", TOP_KEYS[:4])
    if quick:
        for table, values in q.items():
            if not isinstance(values, dict):
                raise f.error(f"quick.{table}", values, "must be a table")
            if table == "sweep":  # a quick sweep is the whole sweep: a subset, not an addition
                out["sweep"] = dict(values)
            else:
                out[table] = {**out[table], **values}
    return out


def parse_campaign(data: dict[str, Any], source: str, base_dir: Path, quick: bool = False) -> Campaign:
    f = _File(source)
    tables = _merged(data, quick, f)
    head = f.table(tables, "campaign", CAMPAIGN_KEYS)
    name = head.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise f.error("campaign.name", name, "must be a non-empty string")
    system_spec = head.get("system", "scara")
    if not isinstance(system_spec, str):
        raise f.error("campaign.system", system_spec, "must be a profile name or a path")
    candidate = base_dir / system_spec
    if (system_spec.endswith(".toml") or "/" in system_spec) and not Path(system_spec).is_absolute() \
            and candidate.exists():
        system_spec = str(candidate)  # a system file beside the campaign file
    try:
        system = load_system(system_spec)
        system_text = resolve(system_spec)[1]
    except ConfigError as exc:
        raise f.error("campaign.system", system_spec, str(exc)) from None
    metrics = head.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) for m in metrics):
        raise f.error("campaign.metrics", metrics, "must be a list of metric names")
    for m in metrics:
        try:
            check_metric(m)
        except ConfigError as exc:
            raise f.error("campaign.metrics", m, str(exc)) from None
    timeout = head.get("timeout", DEFAULT_TIMEOUT)
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not 1 <= timeout <= 86400:
        raise f.error("campaign.timeout", timeout, "must be wall seconds 1..86400")

    keep_logs = head.get("keep_logs", False)
    if not isinstance(keep_logs, bool):
        raise f.error("campaign.keep_logs", keep_logs, "must be true or false")
    fixed = {k: f.param("fixed", k, v) for k, v in f.table(tables, "fixed").items()}
    sweep: dict[str, list[Any]] = {}
    for k, values in f.table(tables, "sweep").items():
        if not isinstance(values, list) or not values:
            raise f.error(f"sweep.{k}", values, "must be a non-empty list of values")
        sweep[k] = [f.param("sweep", k, v) for v in values]
    sample = f.table(tables, "sample", SAMPLE_KEYS)
    count = sample.get("count", 0)
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_RUNS:
        raise f.error("sample.count", count, f"must be an integer 0..{MAX_RUNS}")
    seed = sample.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise f.error("sample.seed", seed, "must be an integer")
    ranges = sample.get("ranges", {})
    if not isinstance(ranges, dict):
        raise f.error("sample.ranges", ranges, "must be a table of [lo, hi] ranges or lists of values")
    for k, r in ranges.items():
        if not isinstance(r, list) or not r:
            raise f.error(f"sample.ranges.{k}", r, "must be [lo, hi] or a list of values")
        f.param("sample.ranges", k, r[0])  # an unknown parameter, or a value it does not take
    overlap = (set(fixed) & set(sweep)) | (set(sweep) & set(ranges)) | (set(fixed) & set(ranges))
    if overlap:
        raise f.error("sweep", sorted(overlap), "a parameter is fixed, swept or sampled, not two of these")

    grid = [dict(zip(sweep, combo, strict=True)) for combo in itertools.product(*sweep.values())] or [{}]
    samples: list[dict[str, Any]] = [{}]
    if ranges and count:
        rng = random.Random(seed)
        samples = []
        for _ in range(count):
            draw: dict[str, Any] = {}
            for k, r in ranges.items():
                if len(r) == 2 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r) \
                        and r[0] < r[1] and lookup(k).continuous:
                    draw[k] = f.param("sample.ranges", k, round(rng.uniform(float(r[0]), float(r[1])), 6))
                else:
                    draw[k] = f.param("sample.ranges", k, rng.choice(r))
            samples.append(draw)
    if len(grid) * len(samples) > MAX_RUNS:
        raise f.error("sweep", f"{len(grid) * len(samples)} runs", f"at most {MAX_RUNS} runs a campaign")
    runs: list[RunSpec] = []
    seen: set[str] = set()
    for g, s in itertools.product(grid, samples):
        params = {**fixed, **g, **s}
        rid = run_id(system_text, params)
        if rid in seen:
            continue
        seen.add(rid)
        runs.append(RunSpec(rid, len(runs), params, system_spec, tuple(metrics), float(timeout), keep_logs))
    swept = tuple(k for k in [*sweep, *ranges] if len({canonical(r.params.get(k)) for r in runs}) > 1)
    return Campaign(name, source, system_spec, system, tuple(metrics), swept, tuple(runs), float(timeout))


def load_campaign(path: str | Path, quick: bool = False) -> Campaign:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise CampaignError(f"campaign file {path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise CampaignError(f"campaign file {path}: larger than {MAX_FILE_BYTES // 1024} KiB: not a campaign file")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        raise CampaignError(f"campaign file {path}: not valid TOML: {exc}") from None
    return parse_campaign(data, str(path), path.parent, quick)


__all__ = ["Campaign", "CampaignError", "RunSpec", "describe_parameters", "load_campaign", "parse_campaign"]
