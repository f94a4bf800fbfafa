"""The suite's options are declared once: what ``hil conformance`` parses reaches the plugin's Config unchanged."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.cli.common import add_can_argument
from hil.conformance.options import OPTIONS, Config, add_cli_options, add_pytest_options, plugin_argv, plugin_values


class _Group:
    """pytest's option group, as far as the plugin uses it (addoption = argparse's add_argument)."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser

    def addoption(self, *flags: str, **kw: Any) -> None:
        self.parser.add_argument(*flags, **kw)


def _plugin_config(argv: list[str]) -> Config:
    parser = argparse.ArgumentParser()
    add_pytest_options(_Group(parser))
    ns = parser.parse_args(argv)
    return Config.from_values(plugin_values(lambda dest: getattr(ns, dest)))


def test_cli_values_reach_the_plugin_config() -> None:
    cli = argparse.ArgumentParser()
    add_can_argument(cli)
    add_cli_options(cli)
    args = cli.parse_args(["--can", "hil:lab", "--node", "0x3", "--node", "5", "--profile", "all", "--card-node",
                           "33", "--card-drive", "5", "--sync-period", "0.002", "--period", "0.02", "--dbc", "x.dbc"])
    config = _plugin_config(plugin_argv(args))
    assert (config.can, config.nodes, config.profile, config.card_node, config.card_drive) == (
        "hil:lab", [3, 5], "all", 33, 5)
    assert config.card_drive_given and config.drive_nodes == [3]
    assert (config.sync_period, config.period, config.dbc, config.eds) == (0.002, 0.02, Path("x.dbc"), None)


def test_defaults_are_the_declared_ones() -> None:
    config = _plugin_config(["--hil-can", "hil:lab", "--hil-node", "1"])
    declared = {o.attr: o.default for o in OPTIONS if not o.repeat and o.attr not in ("can", "card_drive")}
    assert {k: getattr(config, k) for k in declared} == declared
    assert config.card_drive == 1 and not config.card_drive_given  # the first node
    assert Config("hil:lab", [1]).sync_period == config.sync_period  # the dataclass's own defaults agree
