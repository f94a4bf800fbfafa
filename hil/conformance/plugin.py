"""The pytest plugin of the conformance suite: options, fixtures, profile selection, the report.

    pytest -p hil.conformance.plugin --pyargs hil.conformance.checks --hil-can hil:lab --hil-node 1
    hil conformance --can hil:lab --node 1            # the same, through the command

Options (all ``--hil-...``): ``--hil-can IFACE:CH`` (required), ``--hil-node ID`` (repeatable: the
drives under test), ``--hil-profile drive|card|all``, ``--hil-card-node ID`` / ``--hil-card-drive ID``
(the card's own node id and the drive it commands), ``--hil-sync-period S`` (the card's SYNC period),
``--hil-card-heartbeat S``, ``--hil-period S`` (the suite's own SYNC period when it is the master),
``--hil-pdo-deadline S``, ``--hil-eds FILE`` / ``--hil-dbc FILE`` (the device's declaration; default:
hil's CSA12-class drive, generated from its object dictionary), ``--hil-summary FILE``.

Each check carries ``@clause(Clause.X)``; the plugin adds ``clause``, ``node`` and ``family`` to the
JUnit XML properties of the test case, prefixes a failure with the clause, and prints (and writes)
the summary table: one line per node and check with PASS / FAIL / SKIP and the clause.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Generator, Iterator

import can
import canopen
import pytest

from hil.conformance.clauses import MARKER, Clause
from hil.conformance.layouts import Layouts
from hil.conformance.options import PROFILES, Config, add_pytest_options, plugin_values
from hil.conformance.probe import DriveProbe
from hil.conformance.report import Outcome, Row, summary_text
from hil.conformance.tester import Tester
from hil.servo_drive.generate import eds_text

__all__ = ["PROFILES", "Config", "Layouts"]  # Config and Layouts live in their own modules

CHECKS_PACKAGE = "hil.conformance.checks"
PROFILE_MARKER = "hil_profile"


def pytest_addoption(parser: pytest.Parser) -> None:
    add_pytest_options(parser.getgroup("hil", "hil conformance suite"))


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}(name): the conformance clause a check tests")
    config.addinivalue_line("markers", f"{PROFILE_MARKER}(name): drive or card")
    values = plugin_values(config.getoption)
    if values["can"]:
        config.stash[CONFIG_KEY] = Config.from_values(values)


CONFIG_KEY = pytest.StashKey[Config]()


def _config(config: pytest.Config) -> Config:
    try:
        return config.stash[CONFIG_KEY]
    except KeyError:
        raise pytest.UsageError("the hil conformance suite needs --hil-can IFACE:CH (and --hil-node ID)") from None


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "node_id" in metafunc.fixturenames and metafunc.module.__name__.startswith(CHECKS_PACKAGE):
        nodes = _config(metafunc.config).drive_nodes
        metafunc.parametrize("node_id", nodes, ids=[f"node{n}" for n in nodes], scope="module")


def _profile_of(item: pytest.Item) -> str:
    mark = item.get_closest_marker(PROFILE_MARKER)
    return str(mark.args[0]) if mark else "drive"


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    cfg = config.stash.get(CONFIG_KEY, None)
    if cfg is None:
        return
    keep, drop = [], []
    for item in items:
        if cfg.profile in ("all", _profile_of(item)):
            keep.append(item)
        else:
            drop.append(item)
        which = _clause_of(item)
        if which is not None:
            item.user_properties.append(("clause", which.text))
            item.user_properties.append(("family", which.info.family.value))
        item.user_properties.append(("node", _node_of(item)))
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


def _clause_of(item: pytest.Item) -> Clause | None:
    mark = item.get_closest_marker(MARKER)
    if mark is None:
        return None
    return Clause[str(mark.args[0])]


def _node_of(item: pytest.Item) -> str:
    callspec = getattr(item, "callspec", None)
    if callspec is not None and "node_id" in callspec.params:
        return str(callspec.params["node_id"])
    return "card" if _profile_of(item) == "card" else "-"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    report: pytest.TestReport = yield
    cfg = item.config.stash.get(CONFIG_KEY, None)
    which = _clause_of(item)
    if report.failed and which is not None:
        report.sections.append(("hil conformance clause", which.text))
        if isinstance(report.longrepr, str):
            report.longrepr = f"[{which.text}] {report.longrepr}"
    if cfg is not None and (report.when == "call" or (report.when == "setup" and not report.passed)):
        outcome = Outcome.PASS if report.passed else Outcome.SKIP if report.skipped else Outcome.FAIL
        reason = ""
        if report.failed:
            reason = report.longreprtext.strip().splitlines()[-1] if report.longreprtext else ""
        elif report.skipped and isinstance(report.longrepr, tuple):
            reason = str(report.longrepr[2])
        title = (item.obj.__doc__ or item.name).strip().splitlines()[0] if hasattr(item, "obj") else item.name
        callspec = getattr(item, "callspec", None)
        variant = "-".join(p for p in (callspec.id if callspec else "").split("-") if not p.startswith("node"))
        if variant:
            title = f"{variant}: {title}"
        cfg.rows.append(Row(_node_of(item), outcome, which.text if which else "-", title, item.nodeid, reason))
    return report


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter, exitstatus: int, config: pytest.Config) -> None:
    cfg = config.stash.get(CONFIG_KEY, None)
    if cfg is None:
        return
    text = summary_text(cfg.can, cfg.rows)
    terminalreporter.write_sep("=", "hil conformance summary")
    terminalreporter.write(text)
    if cfg.summary is not None:
        cfg.summary.write_text(text)


# --- fixtures ------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def hil_config(request: pytest.FixtureRequest) -> Config:
    return _config(request.config)


@pytest.fixture(scope="session")
def tester(hil_config: Config) -> Iterator[Tester]:
    t = Tester(hil_config.can)
    try:
        yield t
    finally:
        t.close()


@pytest.fixture(scope="session")
def eds(hil_config: Config) -> canopen.ObjectDictionary:
    """The device's declaration (an EDS), as the canopen library reads it."""
    if hil_config.eds is not None:
        return canopen.import_od(str(hil_config.eds))
    text = io.StringIO(eds_text())
    text.name = "servo_drive.eds"  # canopen picks the format by the name
    return canopen.import_od(text)


@pytest.fixture(scope="session")
def layouts(hil_config: Config) -> Layouts:
    return Layouts(hil_config.dbc)


@pytest.fixture(scope="module")
def drive(node_id: int, tester: Tester, layouts: Layouts, hil_config: Config) -> Iterator[DriveProbe]:
    """The drive ``node_id``, reset (NMT reset node) before the module's checks and after them."""
    probe = DriveProbe(tester, node_id, layouts, hil_config.period)
    probe.reset()
    try:
        yield probe
    finally:
        probe.master.stop()
        with contextlib.suppress(AssertionError, can.CanError):
            probe.reset()
