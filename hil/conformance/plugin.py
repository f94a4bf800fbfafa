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
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
import cantools
import pytest
from cantools.database.can import Database

from hil.canopen.pdo import PDO_COUNT, TPDO_BASES
from hil.conformance.clauses import MARKER, Clause
from hil.conformance.probe import DriveProbe
from hil.conformance.report import Outcome, Row, summary_text
from hil.conformance.tester import Tester

PROFILES = ("drive", "card", "all")
CHECKS_PACKAGE = "hil.conformance.checks"
PROFILE_MARKER = "hil_profile"


def _int(text: str) -> int:
    return int(text, 0)


@dataclass
class Config:
    can: str
    nodes: list[int]
    profile: str = "drive"
    card_node: int | None = None
    card_drive: int | None = None
    card_drive_given: bool = False  # --hil-card-drive named it (else it is the first --hil-node)
    sync_period: float = 0.001
    card_heartbeat: float = 0.1
    period: float = 0.01
    pdo_deadline: float = 0.015
    eds: Path | None = None
    dbc: Path | None = None
    summary: Path | None = None
    rows: list[Row] = field(default_factory=list)

    @property
    def drive_nodes(self) -> list[int]:
        """The drives the drive profile checks (the card's drive is the card's, in profile all)."""
        if self.profile == "card":
            return []
        if self.profile == "all" and self.card_drive is not None and self.card_drive_given:
            return [n for n in self.nodes if n != self.card_drive]
        return list(self.nodes)


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil", "hil conformance suite")
    group.addoption("--hil-can", metavar="IFACE:CH", help="the bus the nodes are on (hil:NAME, socketcan:can0, ...)")
    group.addoption("--hil-node", action="append", type=_int, default=[], metavar="ID",
                    help="node id of a drive under test (repeatable)")
    group.addoption("--hil-profile", choices=PROFILES, default="drive", help="which checks (default drive)")
    group.addoption("--hil-card-node", type=_int, metavar="ID", help="the joint card's own node id (heartbeat)")
    group.addoption("--hil-card-drive", type=_int, metavar="ID",
                    help="the drive the card commands (default: the first --hil-node)")
    group.addoption("--hil-sync-period", type=float, default=0.001, metavar="S",
                    help="the SYNC period the card produces (default 0.001)")
    group.addoption("--hil-card-heartbeat", type=float, default=0.1, metavar="S",
                    help="the card's heartbeat period (default 0.1)")
    group.addoption("--hil-period", type=float, default=0.01, metavar="S",
                    help="the suite's own SYNC period as master (default 0.01; scaled by HIL_TIME_SCALE)")
    group.addoption("--hil-pdo-deadline", type=float, default=0.015, metavar="S",
                    help="latest TPDO after its SYNC (default 0.015; scaled by HIL_TIME_SCALE)")
    group.addoption("--hil-eds", type=Path, metavar="FILE", help="the device's EDS (default: hil's drive)")
    group.addoption("--hil-dbc", type=Path, metavar="FILE", help="the frame layouts (default: hil's drive DBC)")
    group.addoption("--hil-summary", type=Path, metavar="FILE", help="also write the summary table to FILE")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}(name): the conformance clause a check tests")
    config.addinivalue_line("markers", f"{PROFILE_MARKER}(name): drive or card")
    can_spec = config.getoption("--hil-can", None)
    if not can_spec:
        return
    nodes: list[int] = list(config.getoption("--hil-node") or [])
    card_drive = config.getoption("--hil-card-drive")
    given = card_drive is not None
    if card_drive is None and nodes:
        card_drive = nodes[0]
    config.stash[CONFIG_KEY] = Config(
        can=can_spec, nodes=nodes, profile=config.getoption("--hil-profile"),
        card_node=config.getoption("--hil-card-node"), card_drive=card_drive, card_drive_given=given,
        sync_period=config.getoption("--hil-sync-period"), card_heartbeat=config.getoption("--hil-card-heartbeat"),
        period=config.getoption("--hil-period"), pdo_deadline=config.getoption("--hil-pdo-deadline"),
        eds=config.getoption("--hil-eds"), dbc=config.getoption("--hil-dbc"), summary=config.getoption("--hil-summary"),
    )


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
    from hil.servo_drive.generate import eds_text

    text = io.StringIO(eds_text())
    text.name = "servo_drive.eds"  # canopen picks the format by the name
    return canopen.import_od(text)


class Layouts:
    """The frame layouts of a node: the DBC given, or the one generated from hil's drive declaration."""

    def __init__(self, dbc: Path | None) -> None:
        self._file: Database | None = None
        if dbc is None:
            from hil.servo_drive.generate import DBC_NAME, OUT_DIR

            committed = OUT_DIR / DBC_NAME  # docs/generated/hil.dbc in a source tree
            dbc = committed if committed.is_file() else None
        self.source = str(dbc) if dbc is not None else "generated from hil.servo_drive.objects"
        if dbc is not None:
            loaded = cantools.database.load_file(str(dbc))
            assert isinstance(loaded, Database)
            self._file = loaded
        self._generated: dict[int, Database] = {}

    def database(self, node: int) -> Database:
        if self._file is not None and any(m.frame_id == TPDO_BASES[0] + node for m in self._file.messages):
            return self._file
        if node not in self._generated:
            from hil.canopen.dbc import cyclic_database
            from hil.servo_drive.alarms import ErrorCode
            from hil.servo_drive.objects import DRIVE_OD, MODES_DISPLAY, Mode

            self._generated[node] = cyclic_database(
                DRIVE_OD, [node], device="Drive", choices={(MODES_DISPLAY, 0): {int(m): m.name for m in Mode}},
                emcy_codes={int(c): c.name for c in ErrorCode})
        return self._generated[node]

    def message(self, node: int, kind: str) -> cantools.database.can.Message:
        """``kind``: RPDO1, TPDO1, Heartbeat, EMCY, ... of ``node``."""
        return self.database(node).get_message_by_name(f"Drive{node}_{kind}")

    def kind(self, node: int, signal: str, direction: str) -> str:
        """The PDO (``TPDO2``, ...) of ``node`` whose layout carries ``signal``: the lowest-numbered one.
        ``direction``: "TPDO" or "RPDO". KeyError when none does."""
        db = self.database(node)
        for number in range(1, PDO_COUNT + 1):
            try:
                message = db.get_message_by_name(f"Drive{node}_{direction}{number}")
            except KeyError:
                continue
            if any(s.name == signal for s in message.signals):
                return f"{direction}{number}"
        raise KeyError(f"no {direction} of node {node} carries {signal} ({self.source})")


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
