"""The conformance suite's options, declared once: ``hil conformance --X`` and pytest ``--hil-X``.

:data:`OPTIONS` is the one list. :func:`add_cli_options` adds them to the ``hil conformance`` parser
(``--node``, ...; the bus is the shared ``--can``), :func:`add_pytest_options` to the pytest plugin
(``--hil-node``, ...), :func:`plugin_argv` turns parsed CLI values into the plugin's command line, and
:class:`Config` holds them for the fixtures, with the same defaults.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.conformance.report import Row

PROFILES = ("drive", "301", "card", "all")  # 301: the drive checks without the CiA 402 group
DRIVE_PROFILES = ("drive", "301", "all")  # the profiles that check the --node drives
PLUGIN_PREFIX = "--hil-"


def node_id(text: str) -> int:
    """A node id as given: decimal or 0x-hex."""
    return int(text, 0)


@dataclass(frozen=True)
class Option:
    """One option: ``--NAME`` for ``hil conformance``, ``--hil-NAME`` for pytest, the Config field :attr:`attr`."""

    name: str
    help: str
    type: Callable[[str], Any] | None = None
    default: Any = None
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    repeat: bool = False  # may be given more than once: a list
    cli: bool = True  # False: pytest only (the CLI has its own form of it)
    dest: str = ""  # the Config field (default: the name with underscores)

    @property
    def attr(self) -> str:
        return self.dest or self.name.replace("-", "_")

    @property
    def pytest_flag(self) -> str:
        return PLUGIN_PREFIX + self.name

    def kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {"help": self.help}
        if self.type is not None:
            kw["type"] = self.type
        if self.metavar is not None:
            kw["metavar"] = self.metavar
        if self.choices is not None:
            kw["choices"] = self.choices
        if self.repeat:
            kw["action"] = "append"
            kw["default"] = []
        elif self.default is not None:
            kw["default"] = self.default
        return kw


OPTIONS: tuple[Option, ...] = (
    Option("can", "the bus the nodes are on (hil:NAME, socketcan:can0, ...)", metavar="IFACE:CH", cli=False),
    Option("node", "node id of a drive under test (repeatable)", node_id, metavar="ID", repeat=True, dest="nodes"),
    Option("profile", "which checks: drive (CiA 301 and 402), 301 (CiA 301 only), card, all (default drive)",
           default="drive", choices=PROFILES),
    Option("card-node", "the joint card's own node id (its heartbeat)", node_id, metavar="ID"),
    Option("card-drive", "the drive the card commands (default: the first node)", node_id, metavar="ID"),
    Option("sync-period", "the SYNC period the card produces (default 0.001)", float, 0.001, "S"),
    Option("card-heartbeat", "the card's heartbeat period (default 0.1)", float, 0.1, "S"),
    Option("period", "the suite's own SYNC period as master (default 0.01; scaled by HIL_TIME_SCALE)",
           float, 0.01, "S"),
    Option("pdo-deadline", "latest TPDO after its SYNC (default 0.015; scaled by HIL_TIME_SCALE)", float, 0.015, "S"),
    Option("eds", "the device's EDS (default: hil's drive)", Path, metavar="FILE"),
    Option("dbc", "the frame layouts (default: hil's drive DBC)", Path, metavar="FILE"),
    Option("summary", "also write the summary table to FILE", Path, metavar="FILE", cli=False),
    Option("markdown", "also write the one-page Markdown report to FILE", Path, metavar="FILE", cli=False),
)
_BY_FIELD = {o.attr: o for o in OPTIONS}


def _default(name: str) -> Any:
    return _BY_FIELD[name].default


@dataclass
class Config:
    """The options of one run, for the fixtures."""

    can: str
    nodes: list[int]
    profile: str = _default("profile")
    card_node: int | None = None
    card_drive: int | None = None
    card_drive_given: bool = False  # --hil-card-drive named it (else it is the first --hil-node)
    sync_period: float = _default("sync_period")
    card_heartbeat: float = _default("card_heartbeat")
    period: float = _default("period")
    pdo_deadline: float = _default("pdo_deadline")
    eds: Path | None = None
    dbc: Path | None = None
    summary: Path | None = None
    markdown: Path | None = None
    rows: list[Row] = field(default_factory=list)

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> Config:
        """From the options' values by field; the card's drive defaults to the first node."""
        kw = {o.attr: values.get(o.attr, o.default) for o in OPTIONS}
        kw["nodes"] = list(kw["nodes"] or [])
        given = kw["card_drive"] is not None
        if not given and kw["nodes"]:
            kw["card_drive"] = kw["nodes"][0]
        return cls(card_drive_given=given, **kw)

    @property
    def drive_nodes(self) -> list[int]:
        """The drives the drive profile checks (the card's drive is the card's, in profile all)."""
        if self.profile == "card":
            return []
        if self.profile == "all" and self.card_drive is not None and self.card_drive_given:
            return [n for n in self.nodes if n != self.card_drive]
        return list(self.nodes)


def add_cli_options(parser: argparse.ArgumentParser) -> None:
    """``--node``, ``--profile``, ... on the ``hil conformance`` parser (``--can``: the shared one)."""
    for option in OPTIONS:
        if option.cli:
            parser.add_argument(f"--{option.name}", dest=option.attr, **option.kwargs())


def add_pytest_options(group: Any) -> None:
    """``--hil-can``, ``--hil-node``, ... on the plugin's option group."""
    for option in OPTIONS:
        group.addoption(option.pytest_flag, dest=f"hil_{option.attr}", **option.kwargs())


def plugin_values(getoption: Callable[[str], Any]) -> dict[str, Any]:
    """The plugin's option values by Config field."""
    return {o.attr: getoption(f"hil_{o.attr}") for o in OPTIONS}


def plugin_argv(args: argparse.Namespace) -> list[str]:
    """The plugin's options for the values ``hil conformance`` parsed (``args.can`` included)."""
    argv: list[str] = []
    for option in OPTIONS:
        value = getattr(args, option.attr, None)
        values = value if option.repeat else [value]
        for v in values or []:
            if v is not None:
                argv += [option.pytest_flag, str(v)]
    return argv
