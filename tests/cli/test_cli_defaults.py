"""Issue 14's CLI surprises that need no running system: one default system name everywhere (the
python-can interface, the bus option, hil plant), help that names every default, one line for a
system file that is not TOML and for a kernel without SocketCAN."""

from __future__ import annotations

import argparse
import errno
import inspect
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from hil.bus.client import HilBus
from hil.bus.spec import DEFAULT_BUS, DEFAULT_SYSTEM
from hil.cli.main import build_parser
from hil.host.system import DEFAULT_PROFILE, load_system


def hil(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(run: subprocess.CompletedProcess[str]) -> str:
    """The error line of a command that failed the way every bad input should: exit 1, one line, no traceback."""
    assert run.returncode == 1, run.stdout + run.stderr
    assert run.stderr.startswith("error: ") and run.stderr.count("\n") == 1, run.stderr
    return run.stderr.strip()


# ----------------------------------------------------------------------------------------------- names

def test_one_default_system_name() -> None:
    # before: hil up used scara, can.Bus(interface="hil") and hil.bus.DEFAULT_BUS "default"
    assert DEFAULT_SYSTEM == DEFAULT_PROFILE == load_system(None).name == "scara"
    assert DEFAULT_BUS == f"hil:{DEFAULT_SYSTEM}" == load_system(None).bus.can
    assert inspect.signature(HilBus).parameters["channel"].default == DEFAULT_SYSTEM


def test_can_bus_without_a_channel_looks_for_the_default_system(run_dir: Path) -> None:
    if (run_dir / f"{DEFAULT_SYSTEM}.bus").exists():
        pytest.skip("a bus of the default system runs in this run directory")
    with pytest.raises(can.CanInitializationError, match=f"no hil bus named '{DEFAULT_SYSTEM}'"):
        can.Bus(interface="hil")


def test_every_node_command_defaults_to_the_default_systems_bus() -> None:
    # before: hil plant --can defaulted to hil:default/mech
    for sub, default in (("plant", f"{DEFAULT_BUS}/mech"), ("drive", DEFAULT_BUS), ("sync", DEFAULT_BUS),
                         ("card", DEFAULT_BUS), ("conformance", DEFAULT_BUS)):
        parser = build_parser(sub)
        args = parser.parse_args([sub, "--axis", "1"] if sub == "card" else [sub])
        assert args.can == default, sub
        assert sub != "card" or args.memory == DEFAULT_SYSTEM  # before: hil card needed --memory
        helped = dict(_parsers(parser))[f"hil {sub}"].format_help()
        assert f"(default {default})" in " ".join(helped.split()), sub


# ----------------------------------------------------------------------------------------------- help

def _parsers(parser: argparse.ArgumentParser, path: str = "hil") -> Iterator[tuple[str, argparse.ArgumentParser]]:
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


def test_every_option_with_a_default_names_it_in_its_help() -> None:
    # before: hil status --probe, hil card --heartbeat, hil mem create --axes ... said nothing of their defaults
    missing = []
    parsers = list(_parsers(build_parser()))
    assert len(parsers) > 30
    for path, parser in parsers:
        text = " ".join(parser.format_help().split())
        for action in parser._actions:
            if (not action.option_strings or action.default is None or action.default is False
                    or action.default == argparse.SUPPRESS or action.default == []
                    or isinstance(action, argparse._HelpAction | argparse._VersionAction | argparse._CountAction)):
                continue
            if "default" not in (action.help or "") % {"default": action.default, "prog": parser.prog}:
                missing.append(f"{path} {action.option_strings[0]}")
        assert "%(default)s" not in text, path
    assert missing == []


def test_status_probe_help_shows_its_value() -> None:
    text = " ".join(hil("status", "--help").stdout.split())
    assert "wall seconds between the two readings (default 0.05)" in text


# ----------------------------------------------------------------------------------------------- bad files

@pytest.mark.parametrize(("content", "message"), [
    ('name = "x"\n[[axis]\n', "not valid TOML: Expected ']]'"),
    ("[system]\nname = \n", "not valid TOML"),
    ("\xff\xfe[system]", "not UTF-8 text"),
])
@pytest.mark.parametrize("command", [["up"], ["up", "--dry-run"], ["status", "--system"], ["host", "servo", "on",
                                                                                           "--system"]])
def test_a_system_file_that_is_not_toml_is_one_line(tmp_path: Path, content: str, message: str,
                                                    command: list[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content.encode("latin-1"))
    line = one_line_error(hil(*command, str(path)))
    assert f"system file {path}: {message}" in line, line


# ----------------------------------------------------------------------------------------------- socketcan

def _kernel_has_af_can() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return False
        raise
    return True


@pytest.mark.parametrize("command", [["drive", "--axis", "1"], ["sync", "--duration", "1"],
                                     ["plant", "--duration", "1"], ["conformance", "--node", "1"]])
def test_socketcan_on_a_kernel_without_it_is_one_clear_line(command: list[str]) -> None:
    # before: "error: [Errno 97] Address family not supported by protocol"
    if _kernel_has_af_can():
        pytest.skip("this kernel has SocketCAN: the socketcan lane (tests/socketcan) covers it")
    line = one_line_error(hil(*command, "--can", "socketcan:can0"))
    assert line == ("error: --can socketcan:can0: this kernel has no SocketCAN (address family AF_CAN not supported); "
                    "load its modules (modprobe can-raw; vcan for a virtual one) or use --can hil:NAME; "
                    "make test-socketcan runs the socketcan lane in a guest kernel that has them"), line
    assert "Errno" not in line and os.strerror(errno.EAFNOSUPPORT) not in line
