"""Fuzz every parser reachable from outside (issue 12): seeded and bounded, a few seconds each.
bench/fuzz.py runs the same targets (tests/fuzz/fuzz_targets.py) at 10^5 cases each."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from fuzz_inputs import fuzz_cli, fuzz_image, fuzz_memory, fuzz_system
from fuzz_targets import (
    Report,
    drive_on_bus,
    fuzz_bus,
    fuzz_client,
    fuzz_sdo,
    fuzz_wire,
)
from support import bus_still_serves, start_bus_process, stop_process

SEED = int(os.environ.get("HIL_FUZZ_SEED", "12"))


def assert_clean(report: Report, cases: int) -> None:
    assert report.clean, f"{report.line()}\nreproducers: {report.examples}"
    assert report.cases == cases, report.line()


@pytest.mark.parametrize("transport", ["ring", "relay"])
def test_bus_server_survives_hostile_clients(run_dir: Path, transport: str) -> None:
    name = f"fz{os.getpid()}{transport}"
    server = start_bus_process(name, "--transport", transport, run_dir=run_dir)
    try:
        report = fuzz_bus(name, server, run_dir, cases=600, seed=SEED, batch=150)
        bus_still_serves(name)
        assert server.poll() is None
    finally:
        stop_process(server)
    assert_clean(report, 600)


@pytest.fixture(params=["ring", "relay"])
def client_fuzz(request: pytest.FixtureRequest, run_dir: Path) -> Report:
    """200 python-can clients opened with random arguments on a bus of the transport; the report."""
    name = f"fzc{os.getpid()}{request.param}"
    server = start_bus_process(name, "--transport", request.param, run_dir=run_dir)
    try:
        report = fuzz_client(name, server, run_dir, cases=200, seed=SEED, batch=50)
        bus_still_serves(name)
    finally:
        stop_process(server)
    return report


@pytest.mark.slow
def test_bus_server_survives_clients_opened_with_random_arguments(client_fuzz: Report) -> None:
    assert not (client_fuzz.crashes or client_fuzz.dead or client_fuzz.tracebacks), client_fuzz.examples
    assert client_fuzz.cases == 200


@pytest.mark.slow
def test_client_arguments_are_refused_with_typed_errors(client_fuzz: Report) -> None:
    assert client_fuzz.untyped == 0, client_fuzz.examples


def test_wire_decoder_raises_only_typed_errors() -> None:
    assert_clean(fuzz_wire(1000, SEED), 1000)


@pytest.mark.slow
def test_drive_answers_random_sdo_requests(run_dir: Path) -> None:
    with drive_on_bus(run_dir, f"fzsdo{os.getpid()}") as (name, drive, log):
        report = fuzz_sdo(name, drive, log, cases=400, seed=SEED, batch=100)
    assert_clean(report, 400)
    assert report.no_reply == 0, report.examples


def test_system_files_fail_with_one_typed_error(tmp_path: Path) -> None:
    assert_clean(fuzz_system(300, SEED, tmp_path), 300)


def test_memory_api_raises_only_typed_errors() -> None:
    assert_clean(fuzz_memory(f"fzmem{os.getpid()}", 3000, SEED), 3000)


def test_firmware_images_are_refused_with_an_error_code_never_raised() -> None:
    assert_clean(fuzz_image(2000, SEED), 2000)


def test_cli_arguments_end_in_a_usage_error_or_a_return_code() -> None:
    assert_clean(fuzz_cli(400, SEED), 400)
