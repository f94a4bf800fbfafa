"""The layers, checked from the source (issue 11): no import cycle among the modules of ``hil`` and
``firmware_models``, and no CANopen function-code base or converter scale restated as a literal.

Both checks read the code with :mod:`ast`, never import it, so they run in milliseconds and a broken
module cannot hide a cycle. Docstrings and comments are not code and are never flagged.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "firmware_models")


def source_files() -> dict[str, Path]:
    """Module name -> file, for every module of the scanned packages."""
    modules: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


# --- (a) the import graph ---------------------------------------------------------------------------------


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def module_level_imports(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    """The imports a module runs when it is imported: top level, and inside top-level ``if``/``try``/``with``
    blocks, but not under ``if TYPE_CHECKING:`` and not inside functions or classes."""
    pending: list[ast.stmt] = list(tree.body)
    while pending:
        node = pending.pop(0)
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.If):
            if not _is_type_checking(node.test):
                pending[:0] = node.body
            pending[:0] = node.orelse
        elif isinstance(node, ast.Try):
            pending[:0] = [*node.body, *(s for h in node.handlers for s in h.body), *node.orelse, *node.finalbody]
        elif isinstance(node, ast.With):
            pending[:0] = node.body


def _resolve_base(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    parts = module.split(".") if is_package else module.split(".")[:-1]
    parts = parts[: len(parts) - (node.level - 1)]
    return ".".join([*parts, node.module] if node.module else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports at module level. ``from pkg import name`` is an edge to
    ``pkg.name`` when that is a module, else to ``pkg``; ``import a.b`` an edge to ``a.b``."""
    files = source_files()
    graph: dict[str, set[str]] = {name: set() for name in files}
    for module, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        is_package = path.name == "__init__.py"
        for node in module_level_imports(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = _resolve_base(module, is_package, node)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in files else base)
            graph[module].update(t for t in targets if t in files)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a path that returns to its start) per strongly connected component (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph[v]:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_one_cycle(graph, set(c)) for c in components]


def _one_cycle(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """The shortest cycle through the component's first module (breadth first inside the component)."""
    start = min(component)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt: list[str] = []
        for v in frontier:
            for w in sorted(graph[v] & component):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [start, *reversed(path[:-1]), start] if v != start else [start, start]
                if w not in parents:
                    parents[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in {component}")  # pragma: no cover - a component has one


def test_the_cycle_finder_finds_a_cycle_and_passes_a_chain() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    assert cycles({"a": {"a"}}) == [["a", "a"]]


def test_the_import_reader_skips_type_checking_and_functions_and_resolves_relative_imports() -> None:
    tree = ast.parse("import x.y\nfrom . import z\nif TYPE_CHECKING:\n    import t\nelse:\n    import e\n"
                     "try:\n    import r\nexcept ImportError:\n    import s\ndef f():\n    import g\n")
    names = [ast.unparse(n) for n in module_level_imports(tree)]
    assert names == ["import x.y", "from . import z", "import e", "import r", "import s"]
    node = ast.parse("from ..b import c").body[0]
    assert isinstance(node, ast.ImportFrom)
    assert _resolve_base("hil.a.m", False, node) == "hil.b"
    assert _resolve_base("hil.a", True, node) == "hil.b"


def test_the_graph_sees_the_project() -> None:
    graph = import_graph()
    assert "hil.bus.wire" in graph["hil.bus.client"]
    assert len(graph) > 50 and sum(map(len, graph.values())) > 100, "the graph misses most of the project"


def test_no_import_cycle_among_modules() -> None:
    found = cycles(import_graph())
    assert not found, "import cycles (module-level imports):\n" + "\n".join(" -> ".join(c) for c in found)


# --- (a') the layers of docs/architecture.md -------------------------------------------------------------

ARCHITECTURE = ROOT / "docs" / "architecture.md"


def layer_table() -> dict[str, int]:
    """The ```layers block of docs/architecture.md: package or module -> its layer number."""
    block = re.search(r"```layers\n(.*?)```", ARCHITECTURE.read_text(), re.S)
    assert block, "docs/architecture.md has no ```layers block"
    layers: dict[str, int] = {}
    for line in block.group(1).splitlines():
        number, _, names = line.partition(" ")
        for name in names.split():
            assert name not in layers, f"{name} is in two layers"
            layers[name] = int(number)
    return layers


def unit_of(module: str, layers: dict[str, int]) -> str | None:
    """The table entry a module belongs to: its longest listed prefix."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in layers:
            return ".".join(parts[:n])
    return None


def test_every_module_has_a_layer_in_the_architecture_doc() -> None:
    layers = layer_table()
    missing = sorted(m for m in source_files() if m not in PACKAGES and unit_of(m, layers) is None)
    assert not missing, f"not in docs/architecture.md's layer table: {missing}"


def test_imports_go_only_to_lower_layers_as_the_architecture_doc_draws_them() -> None:
    layers = layer_table()
    wrong = []
    for module, targets in sorted(import_graph().items()):
        here = unit_of(module, layers)
        for target in sorted(targets):
            there = unit_of(target, layers)
            if here is None or there is None or there == here:
                continue
            if layers[there] >= layers[here]:
                wrong.append(f"{module} (layer {layers[here]}) imports {target} (layer {layers[there]})")
    assert not wrong, "imports against docs/architecture.md's layers:\n" + "\n".join(wrong)


# --- (b) literals restated outside their declaring module -------------------------------------------------

#: CANopen function codes (CiA 301): SYNC/EMCY, TIME, the four TPDO/RPDO pairs, SDO, heartbeat (NMT is 0).
FUNCTION_CODE_BASES = frozenset({0x080, 0x100, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500,
                                 0x580, 0x600, 0x700})
#: Where function codes may be written as numbers: the protocol module, and (until issue 11's refactor
#: lands) the two modules that declare them today. The plant link's IDs are its own vocabulary (not CANopen)
#: declared once in hil/plant/link.py.
CANOPEN_DECLARING = frozenset({"hil/canopen/protocol.py", "hil/canopen/node.py", "hil/canopen/pdo.py",
                               "hil/plant/link.py"})
CONVERTERS_DECLARING = frozenset({"hil/joint_card/converters.py"})

#: Names that hold a COB-ID or a base of one (``EMCY_BASE``, ``SYNC_ID``, ``TPDO_BASES``, ``cob``).
COB_NAME = re.compile(r"cob|(^|_)id(_|s?$)|base|sync|emcy|heartbeat|[rt]?pdo|sdo|arbitration", re.IGNORECASE)
#: Expressions that are a COB-ID: a frame's identifier, a variable named for one.
COB_EXPR = re.compile(r"arbitration_id|\bcob|can_id|_cob\b|cob_id", re.IGNORECASE)
COB_KEYWORDS = frozenset({"arbitration_id", "can_id", "cob", "cob_id"})
#: Names that hold a converter's full scale or LSB in volts.
VOLT_NAME = re.compile(r"full_scale|volt|(^|_)v$|lsb", re.IGNORECASE)


@dataclass(frozen=True)
class Offender:
    path: str
    line: int
    text: str
    why: str

    @property
    def kind(self) -> str:
        return "converter" if self.why.startswith("converter") else "canopen"

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.why}: {self.text}"


def _int(node: ast.AST) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant) \
            and type(node.operand.value) is int:
        return -node.operand.value
    return None


def _ints(node: ast.AST) -> list[int]:
    """The integer literals of a literal or a tuple/list/set of literals."""
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [v for e in node.elts if (v := _int(e)) is not None]
    value = _int(node)
    return [] if value is None else [value]


def _is_cob_literal(value: int) -> bool:
    """A COB-ID: a function-code base, or a base plus a node id 1..127."""
    return 0 <= value <= 0x7FF and (value & 0x780) in FUNCTION_CODE_BASES


class LiteralScan(ast.NodeVisitor):
    def __init__(self, path: str, source: str, canopen: bool, converters: bool) -> None:
        self.path, self.source = path, source
        self.canopen, self.converters = canopen, converters
        self.found: list[Offender] = []
        self.lines = source.splitlines()

    def flag(self, node: ast.AST, why: str) -> None:
        line = getattr(node, "lineno", 0)
        self.found.append(Offender(self.path, line, self.lines[line - 1].strip() if line else "", why))

    def _written(self, node: ast.AST) -> str:
        """The node's source text (``ast.get_source_segment`` splits the whole file on every call)."""
        first, last = getattr(node, "lineno", 0), getattr(node, "end_lineno", 0)
        if not first or not last:
            return ""
        if first == last:
            return self.lines[first - 1][node.col_offset:node.end_col_offset]  # type: ignore[attr-defined]
        return "\n".join(self.lines[first - 1:last])

    # CANopen: a COB-ID is built (base + node), named (EMCY_BASE = 0x80), sent (arbitration_id=0x181)
    # or compared (msg.arbitration_id == 0x080); object indexes (0x2000+), masks (& 0x400) and sizes are not.
    def visit_BinOp(self, node: ast.BinOp) -> None:
        if self.canopen and isinstance(node.op, ast.Add | ast.Sub | ast.BitOr):
            for literal, other in ((node.left, node.right), (node.right, node.left)):
                value = _int(literal)
                if value in FUNCTION_CODE_BASES and _int(other) is None and not isinstance(other, ast.Constant) \
                        and not (isinstance(node.op, ast.Sub) and literal is node.left):
                    self.flag(node, f"function code {value:#05x} combined with a node id")
        if self.converters and isinstance(node.op, ast.Div) and _int(node.right) in (2048, 4096):
            self.flag(node, "converter scale (division by the code count)")
        self.generic_visit(node)

    def _assigned(self, targets: list[ast.expr], value: ast.AST, node: ast.AST) -> None:
        names = [n.id if isinstance(n, ast.Name) else n.attr for t in targets
                 for n in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(n, ast.Name | ast.Attribute)]
        if self.canopen and any(COB_NAME.search(n) for n in names) \
                and any(v in FUNCTION_CODE_BASES for v in _ints(value)):
            self.flag(node, "function code declared again")
        if self.converters and any(VOLT_NAME.search(n) for n in names) and isinstance(value, ast.Constant) \
                and value.value in (10, 10.0, 20, 20.0, 0.0048828125):
            self.flag(node, "converter full scale declared again")

    def visit_Assign(self, node: ast.Assign) -> None:
        self._assigned(node.targets, node.value, node)
        self.generic_visit(node)

    def visit_AnnAssign(self, node: ast.AnnAssign) -> None:
        if node.value is not None:
            self._assigned([node.target], node.value, node)
        self.generic_visit(node)

    def visit_keyword(self, node: ast.keyword) -> None:
        if self.canopen and node.arg in COB_KEYWORDS and any(_is_cob_literal(v) for v in _ints(node.value)):
            self.flag(node.value, f"COB-ID literal as {node.arg}=")
        self.generic_visit(node)

    def visit_Compare(self, node: ast.Compare) -> None:
        operands = [node.left, *node.comparators]
        if self.canopen and any(COB_EXPR.search(self._written(o)) for o in operands):
            for operand in operands:
                if any(_is_cob_literal(v) for v in _ints(operand)):
                    self.flag(node, "COB-ID literal compared with a frame's identifier")
                    break
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        # an object-dictionary entry that holds a COB-ID (0x1200's "COB-ID client to server", ...)
        strings = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
        if self.canopen and any("COB-ID" in s for s in strings) \
                and any(_int(a) in FUNCTION_CODE_BASES for a in node.args):
            self.flag(node, "function code as an object's COB-ID value")
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        # the code range of a 12-bit converter, written in decimal (0x7FF is the standard-ID mask)
        if self.converters and type(node.value) is int and node.value == 2047 and self._written(node) == "2047":
            self.flag(node, "converter code range (+2047)")
        if self.converters and node.value == 0.0048828125:
            self.flag(node, "converter LSB")

    def visit_UnaryOp(self, node: ast.UnaryOp) -> None:
        if self.converters and _int(node) == -2048:
            self.flag(node, "converter code range (-2048)")
            return
        self.generic_visit(node)


def restated_literals() -> list[Offender]:
    found: list[Offender] = []
    for path in source_files().values():
        rel = path.relative_to(ROOT).as_posix()
        source = path.read_text()
        scan = LiteralScan(rel, source, canopen=rel not in CANOPEN_DECLARING,
                           converters=rel not in CONVERTERS_DECLARING)
        scan.visit(ast.parse(source, rel))
        found.extend(scan.found)
    return sorted(set(found), key=lambda o: (o.path, o.line))


def _scan(source: str) -> list[str]:
    scan = LiteralScan("x.py", source, canopen=True, converters=True)
    scan.visit(ast.parse(source))
    return [o.why for o in scan.found]


@pytest.mark.parametrize("source", [
    "EMCY_BASE = 0x080", "TPDO_BASES = (0x180, 0x280, 0x380, 0x480)", "cob = 0x600 + node",
    "cob = node_id + 0x580", "bus.send(can.Message(arbitration_id=0x181, data=b''))",
    "ok = msg.arbitration_id == 0x080", "ok = m.arbitration_id in (0x181, 0x182)",
    "f(arbitration_id=0x700 + n)", "node = msg.arbitration_id - 0x580",
    "Sub('COB-ID client to server', D.UNSIGNED32, RO, 0x600, node_relative=True)",
    "LSB = 20 / 4096", "v = code * 10.0 / 2048", "DAC_FULL_SCALE_V = 10.0", "code = max(-2048, min(2047, c))",
    "num('x', 'i16', unit='V', scale=20 / 4096, lo=-2048, hi=2047)",
])
def test_the_literal_scan_flags(source: str) -> None:
    assert _scan(source), source


@pytest.mark.parametrize("source", [
    "INDEX = 0x2000 + n", "ok = status & 0x400", "WINDOW_WORDS = 0x100", "x = status < 0x100",
    "read(node, 0x1800 + n, 1)", "mask = 0x7FF", "f(can_mask=0x7FF)", "DEFAULT_CHUNK = 4096",
    "COUNTS = 2048 * 4", "u_max = 10.0", "'''0x600+id requests'''", "# 0x180 + node",
    "ok = cob & 0x7FF", "region = RegionDecl('download', Region.DOWNLOAD, 0x600, 'Download', True)",
])
def test_the_literal_scan_passes(source: str) -> None:
    assert not _scan(source), source


def test_no_canopen_function_code_restated_as_a_literal() -> None:
    found = [o for o in restated_literals() if o.kind == "canopen"]
    assert not found, "CANopen function codes written outside hil/canopen/protocol.py:\n" + "\n".join(map(str, found))


def test_no_converter_scale_restated_as_a_literal() -> None:
    found = [o for o in restated_literals() if o.kind == "converter"]
    assert not found, "converter scales written outside hil/joint_card/converters.py:\n" + "\n".join(map(str, found))
