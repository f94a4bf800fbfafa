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
from collections.abc import Generator, Iterator

import can
import canopen
import pytest

from hil.conformance.clauses import MARKER, Clause, Group
from hil.conformance.declaration import load_eds
from hil.conformance.layouts import Layouts
from hil.conformance.options import PROFILES, Config, add_pytest_options, plugin_values
from hil.conformance.probe import DriveProbe
from hil.conformance.report import TRACE_LINES, Outcome, Row, markdown_text, summary_text
from hil.conformance.tester import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_ID,
    RPDO_BASES,
    SDO_TX_BASE,
    TPDO_BASES,
    Tester,
    frame_text,
)

NODE_MASK = 0x7F  # the node id bits of a COB-ID of the pre-defined connection set
PDO_LINES = 4  # of the TRACE_LINES frames shown with a failure, at most this many PDOs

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
    if not metafunc.module.__name__.startswith(CHECKS_PACKAGE):
        return
    if "node_id" in metafunc.fixturenames:
        nodes = _config(metafunc.config).drive_nodes
        metafunc.parametrize("node_id", nodes, ids=[f"node{n}" for n in nodes], scope="module")
    if "eds_index" in metafunc.fixturenames:  # one case per object of the device's EDS
        indices = sorted(load_eds(_config(metafunc.config).eds))
        metafunc.parametrize("eds_index", indices, ids=[f"0x{i:04X}" for i in indices])


def _profile_of(item: pytest.Item) -> str:
    mark = item.get_closest_marker(PROFILE_MARKER)
    return str(mark.args[0]) if mark else "drive"


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    cfg = config.stash.get(CONFIG_KEY, None)
    if cfg is None:
        return
    keep, drop = [], []
    for item in items:
        profile = _profile_of(item)
        which = _clause_of(item)
        if cfg.profile == "301":
            wanted = profile == "drive" and (which is None or which.info.group is not Group.CIA402)
        else:
            wanted = cfg.profile in ("all", profile)
        if wanted:
            keep.append(item)
        else:
            drop.append(item)
        if which is not None:
            item.user_properties.append(("clause", which.text))
            item.user_properties.append(("group", which.info.group.value))
            item.user_properties.append(("family", which.info.group.value))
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


TRACE_KEY = pytest.StashKey[int]()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Generator[None, None, None]:
    tester = getattr(item, "funcargs", {}).get("tester")
    if isinstance(tester, Tester):
        item.stash[TRACE_KEY] = tester.mark()  # the frames from here on are the case's
    return (yield)


def title_of(item: pytest.Item) -> str:
    """The case's title: its docstring's first paragraph on one line (never cut), after its variant."""
    doc = getattr(getattr(item, "obj", None), "__doc__", None) or item.name
    title = " ".join(doc.strip().split("\n\n")[0].split())
    callspec = getattr(item, "callspec", None)
    node = f"node{callspec.params['node_id']}" if callspec and "node_id" in callspec.params else None
    variant = "-".join(p for p in (callspec.id if callspec else "").split("-") if p != node)
    return f"{variant}: {title}" if variant else title


def trace_of(item: pytest.Item) -> tuple[str, ...]:
    """The frames of the node under test (and NMT) while the case ran: TX sent by the suite, RX by the node.
    The last SDO, NMT and EMCY frames (the exchange that failed, usually) and the last few PDOs."""
    tester = getattr(item, "funcargs", {}).get("tester")
    if not isinstance(tester, Tester) or TRACE_KEY not in item.stash:
        return ()
    node = getattr(getattr(item, "callspec", None), "params", {}).get("node_id")
    frames = [m for m in tester.frames(item.stash[TRACE_KEY]) if m.arbitration_id == NMT_ID or (
        node is not None and m.arbitration_id & NODE_MASK == node and m.arbitration_id < HEARTBEAT_BASE)]
    pdo = {base + node for base in (*TPDO_BASES, *RPDO_BASES)} if node is not None else set()
    services = [i for i, m in enumerate(frames) if m.arbitration_id not in pdo][-(TRACE_LINES - PDO_LINES):]
    pdos = [i for i, m in enumerate(frames) if m.arbitration_id in pdo][-PDO_LINES:]
    return tuple(f"{direction_of(frames[i].arbitration_id, node)} {frame_text(frames[i])}"
                 for i in sorted(services + pdos))


def direction_of(cob: int, node: int | None) -> str:
    """RX for what a node sends (SDO answers, TPDOs, EMCY, heartbeats), TX for the suite's requests."""
    sent_by_node = (SDO_TX_BASE, EMCY_BASE, HEARTBEAT_BASE, *TPDO_BASES)
    return "RX" if node is not None and any(cob == base + node for base in sent_by_node) else "TX"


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
        trace: tuple[str, ...] = ()
        if report.failed:
            reason = failure_message(report)
            trace = trace_of(item)
            if trace:
                report.sections.append(("hil conformance frames", "\n".join(trace)))
        elif report.skipped and isinstance(report.longrepr, tuple):
            reason = str(report.longrepr[2]).removeprefix("Skipped: ")
        cfg.rows.append(Row(_node_of(item), outcome, which.text if which else "-", title_of(item), item.nodeid,
                            reason, which.info.group.value if which else "", which.info.reference if which else "",
                            trace))
    return report


def failure_message(report: pytest.TestReport) -> str:
    """The assertion's own message (its first line), not pytest's ``assert False`` after it."""
    crash = getattr(report.longrepr, "reprcrash", None)
    if crash is not None and crash.message:
        return str(crash.message).strip().splitlines()[0]
    return report.longreprtext.strip().splitlines()[-1] if report.longreprtext else ""


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter, exitstatus: int, config: pytest.Config) -> None:
    cfg = config.stash.get(CONFIG_KEY, None)
    if cfg is None:
        return
    text = summary_text(cfg.can, cfg.rows)
    terminalreporter.write_sep("=", "hil conformance summary")
    terminalreporter.write(text)
    if cfg.summary is not None:
        cfg.summary.write_text(text)
    if cfg.markdown is not None:
        cfg.markdown.write_text(markdown_text(cfg.can, cfg.rows))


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
    """The device's declaration (an EDS), as the canopen library reads it ($NODEID unresolved)."""
    return load_eds(hil_config.eds)


@pytest.fixture(scope="module")
def node_eds(hil_config: Config, node_id: int) -> canopen.ObjectDictionary:
    """The EDS with $NODEID resolved for the node under test."""
    return load_eds(hil_config.eds, node_id)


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
