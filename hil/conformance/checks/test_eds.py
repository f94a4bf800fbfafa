"""EDS consistency (CCT group EDS): every object of the device's EDS uploaded over SDO and compared
with its declaration, one case per object: each subindex exists; its size is its data type's; its
access holds (a readable one uploads, a write-only one aborts 0x06010001, a read-only or const one
refuses a download with 0x06010002, a read-write one takes its own value back); a const or
read-write one holds its declared default after NMT reset node; no subindex past the declared ones.

Read-only values are live (counters, actual values): their default is only the initial value, so it
is not compared. Every download sends the value just read, so even a device that wrongly takes it
keeps its value.
"""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from hil.canopen.errors import AbortCode
from hil.canopen.protocol import SDO_EXPEDITED_MAX
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import PDO_PARAMETERS_END, Object, readable, size_of, variables, writable
from hil.conformance.probe import DriveProbe
from hil.conformance.tester import SdoAborted, Tester

pytestmark = pytest.mark.hil_profile("drive")

# PDO parameters (0x1400-0x1BFF) change only by the CiA 301 procedure: the PDO group writes them
PDO_PARAMETERS = range(int(Object.RPDO_COMM), PDO_PARAMETERS_END)


def name_of(var: ODVariable) -> str:
    return f"0x{var.index:04X}:{var.subindex:02X} {var.name}"


def refuses_write(tester: Tester, node: int, var: ODVariable, raw: bytes) -> str | None:
    """None when a download of ``var``'s own value ``raw`` is aborted with 0x06010002 (at the initiate or
    at any segment: CiA 301 lets the server abort at any point), else what happened."""
    try:
        if len(raw) <= SDO_EXPEDITED_MAX:
            tester.download(node, var.index, var.subindex, raw)
        else:
            tester.download_segmented(node, var.index, var.subindex, raw)
    except SdoAborted as exc:
        if exc.code != AbortCode.READ_ONLY:
            return f"download into the {var.access_type} {name_of(var)}: abort 0x{exc.code:08X}, expected 0x06010002"
        return None
    return f"download of its own value into the {var.access_type} {name_of(var)} taken"


def check_variable(tester: Tester, node: int, var: ODVariable) -> list[str]:
    problems: list[str] = []
    size = size_of(var)
    if not readable(var):  # write-only
        try:
            raw = tester.upload(node, var.index, var.subindex)
            problems.append(f"upload of the write-only {name_of(var)} answered {raw.hex(' ')}, expected 0x06010001")
        except SdoAborted as exc:
            if exc.code != AbortCode.WRITE_ONLY:
                problems.append(f"upload of the write-only {name_of(var)}: abort 0x{exc.code:08X}, expected 0x06010001")
        return problems
    try:
        raw = tester.upload(node, var.index, var.subindex)
    except SdoAborted as exc:
        return [f"upload of {name_of(var)} ({var.access_type}) aborted 0x{exc.code:08X}"]
    if size is not None and len(raw) != size:
        problems.append(f"{name_of(var)}: {len(raw)} bytes, its data type 0x{var.data_type:04X} has {size}")
        return problems
    if var.default is not None and (var.access_type == "const" or writable(var)):
        expected = var.encode_raw(var.default)
        if raw != expected:
            problems.append(f"{name_of(var)} = {raw.hex(' ')} ({var.decode_raw(raw)!r}), the EDS default is "
                            f"{expected.hex(' ')} ({var.default!r})")
    if not writable(var):
        if (refused := refuses_write(tester, node, var, raw)) is not None:
            problems.append(refused)
    elif var.index not in PDO_PARAMETERS:
        try:  # its own value back: a read-write object takes it
            if len(raw) <= SDO_EXPEDITED_MAX:
                tester.download(node, var.index, var.subindex, raw)
            else:
                tester.download_segmented(node, var.index, var.subindex, raw)
        except SdoAborted as exc:
            problems.append(f"download of its own value into the rw {name_of(var)} aborted 0x{exc.code:08X}")
    return problems


@clause(Clause.EDS_OBJECT)
def test_eds_object(drive: DriveProbe, node_eds: canopen.ObjectDictionary, eds_index: int) -> None:
    """the object as the EDS declares it: each subindex exists with its data type's size and its access;
    const and read-write ones hold the declared default after reset node; no subindex past the declared"""
    tester = drive.tester
    declared = variables(node_eds, eds_index)
    problems = [p for var in declared for p in check_variable(tester, drive.node, var)]
    if len(declared) > 1 or declared[0].subindex:  # a record or array: nothing past its last subindex
        past = max(v.subindex for v in declared) + 1
        if past <= 0xFF:
            try:
                raw = tester.upload(drive.node, eds_index, past)
                problems.append(f"0x{eds_index:04X}:{past:02X}, past the EDS's last subindex, answered {raw.hex(' ')}")
            except SdoAborted as exc:
                if exc.code not in (AbortCode.NO_SUBINDEX, AbortCode.NO_OBJECT):
                    problems.append(f"0x{eds_index:04X}:{past:02X} (not in the EDS): abort 0x{exc.code:08X}, "
                                    "expected 0x06090011")
    assert not problems, "; ".join(problems)
