"""EDS (CiA 306) text from an :class:`~hil.canopen.od.ObjectDictionary`: generated, never hand-written.

Node-relative defaults (the PDO, EMCY and SDO COB-IDs) are written as ``$NODEID+0x...`` so one EDS
serves every node id. ``Unit`` and ``Description`` are the python ``canopen`` library's extension
keys; other tools ignore them.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.canopen.od import DataType, Entry, ObjectDictionary, ObjectKind

BAUD_RATES = (10, 20, 50, 125, 250, 500, 800, 1000)
MANDATORY = (0x1000, 0x1001, 0x1018)


@dataclass(frozen=True)
class DeviceInfo:
    vendor_name: str
    vendor_number: int
    product_name: str
    product_number: int
    revision_number: int
    order_code: str
    file_name: str
    description: str
    created_by: str
    baud_rates: tuple[int, ...] = (125, 250, 500, 1000)
    nr_rx_pdo: int = 4
    nr_tx_pdo: int = 4


def _value(entry: Entry, value: object) -> str:
    if entry.dtype is DataType.VISIBLE_STRING:
        return str(value)
    if entry.dtype in (DataType.OCTET_STRING, DataType.DOMAIN):
        assert isinstance(value, bytes)
        return value.hex()
    if entry.dtype.is_float:
        assert isinstance(value, (int, float))
        return repr(float(value))
    assert isinstance(value, int)
    if entry.dtype.is_signed:
        return str(value)
    return f"0x{value:X}"


def _entry_lines(section: str, entry: Entry) -> list[str]:
    lines = [
        f"[{section}]",
        f"ParameterName={entry.name}",
        "ObjectType=0x7",
        f"DataType=0x{int(entry.dtype):04X}",
        f"AccessType={entry.access.value}",
    ]
    if entry.node_relative:
        assert isinstance(entry.default, int)
        lines.append(f"DefaultValue=$NODEID+0x{entry.default:X}")
    else:
        lines.append(f"DefaultValue={_value(entry, entry.default)}")
    if entry.low is not None:
        lines.append(f"LowLimit={_value(entry, entry.low)}")
    if entry.high is not None:
        lines.append(f"HighLimit={_value(entry, entry.high)}")
    lines.append(f"PDOMapping={int(entry.pdo_mappable)}")
    if entry.unit:
        lines.append(f"Unit={entry.unit}")
    if entry.description:
        lines.append(f"Description={entry.description}")
    return lines


def _object_list(name: str, indices: list[int]) -> list[str]:
    lines = [f"[{name}]", f"SupportedObjects={len(indices)}"]
    lines += [f"{n}=0x{index:04X}" for n, index in enumerate(indices, start=1)]
    return lines


def generate_eds(od: ObjectDictionary, info: DeviceInfo, comments: tuple[str, ...] = ()) -> str:
    """The EDS text of ``od`` (deterministic: the same declaration gives the same bytes)."""
    out: list[str] = [
        "[FileInfo]",
        f"FileName={info.file_name}",
        "FileVersion=1",
        "FileRevision=0",
        "EDSVersion=4.0",
        f"Description={info.description}",
        f"CreatedBy={info.created_by}",
        "",
        "[DeviceInfo]",
        f"VendorName={info.vendor_name}",
        f"VendorNumber=0x{info.vendor_number:08X}",
        f"ProductName={info.product_name}",
        f"ProductNumber=0x{info.product_number:08X}",
        f"RevisionNumber=0x{info.revision_number:08X}",
        f"OrderCode={info.order_code}",
    ]
    out += [f"BaudRate_{rate}={int(rate in info.baud_rates)}" for rate in BAUD_RATES]
    out += [
        "SimpleBootUpMaster=0",
        "SimpleBootUpSlave=1",
        "Granularity=8",
        "DynamicChannelsSupported=0",
        "GroupMessaging=0",
        f"NrOfRXPDO={info.nr_rx_pdo}",
        f"NrOfTXPDO={info.nr_tx_pdo}",
        "LSS_Supported=0",
        "",
        "[DummyUsage]",
    ]
    out += [f"Dummy{i:04d}=0" for i in range(1, 8)]
    out += ["", "[Comments]", f"Lines={len(comments)}"]
    out += [f"Line{n}={line}" for n, line in enumerate(comments, start=1)]
    indices = [obj.index for obj in od]
    mandatory = [i for i in indices if i in MANDATORY]
    manufacturer = [i for i in indices if 0x2000 <= i < 0x6000]
    optional = [i for i in indices if i not in mandatory and i not in manufacturer]
    for name, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional),
                        ("ManufacturerObjects", manufacturer)):
        out += ["", *_object_list(name, group)]
    for obj in od:
        section = f"{obj.index:04X}"
        out.append("")
        if obj.kind is ObjectKind.VAR:
            out += _entry_lines(section, obj.entries[0])
            continue
        out += [f"[{section}]", f"ParameterName={obj.name}", f"ObjectType=0x{int(obj.kind):X}",
                f"SubNumber={len(obj.entries)}"]
        if obj.description:
            out.append(f"Description={obj.description}")
        for entry in obj.entries:
            out += ["", *_entry_lines(f"{section}sub{entry.subindex:X}", entry)]
    return "\n".join(out) + "\n"
