"""Generated files: committed = generated; canopen imports the EDS; cantools decodes a recorded log."""

from __future__ import annotations

import struct
from pathlib import Path

import can
import canopen
import cantools
import pytest
from canopen.profiles.p402 import BaseNode402
from drive_support import EDS, ROOT, patient
from support import wait_for

from hil.canopen.protocol import EMCY_BASE, FunctionCode
from hil.joint_card.converters import LSB
from hil.servo_drive import generate
from hil.servo_drive.objects import DRIVE_OD

DBC = ROOT / "docs" / "generated" / "hil.dbc"


@pytest.mark.slow
def test_committed_files_match_the_generator() -> None:
    assert generate.stale() == [], "run: python -m hil.servo_drive.generate --write"
    assert generate.main(["--check"]) == 0


@pytest.mark.slow
def test_check_fails_on_a_changed_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(generate, "ROOT", tmp_path)
    monkeypatch.setattr(generate, "OUT_DIR", tmp_path / "generated")
    assert generate.main(["--check"]) == 1  # missing
    assert generate.main(["--write"]) == 0
    assert generate.main(["--check"]) == 0
    dbc = tmp_path / "generated" / generate.DBC_NAME
    dbc.write_text(dbc.read_text().replace("Drive1_TPDO1", "Drive1_TPDOX"))
    assert generate.main(["--check"]) == 1


def test_eds_imports_with_every_declared_entry() -> None:
    od = canopen.import_od(str(EDS), 5)
    for obj in DRIVE_OD:
        assert obj.index in od, hex(obj.index)
        for entry in obj.entries:
            var = od[obj.index] if len(obj.entries) == 1 and obj.kind.name == "VAR" else od[obj.index][entry.subindex]
            assert var.data_type == entry.dtype
            assert var.access_type == entry.access.value
            assert bool(var.pdo_mappable) == entry.pdo_mappable
            if not isinstance(entry.default, (bytes,)):
                assert var.default == entry.default_for(5), (hex(obj.index), entry.subindex)
    assert od[0x1800][1].default == 0x185
    assert od[0x1014].default == 0x85


def test_dbc_matches_the_pdo_layouts() -> None:
    db = cantools.database.load_file(str(DBC))
    tpdo1 = db.get_message_by_frame_id(0x182)
    assert [s.name for s in tpdo1.signals] == ["Encoder_Counter", "Speed_Monitor_Voltage"]
    assert tpdo1.length == 4
    rpdo1 = db.get_message_by_frame_id(0x203)
    assert rpdo1.decode(struct.pack("<h", -2048), scaling=False) == {"Analog_Command_Code": -2048}
    rpdo2 = db.get_message_by_frame_id(0x303)
    assert rpdo2.decode(struct.pack("<H", 0x0F)) == {"Controlword": 0x0F}
    assert db.get_message_by_name("SYNC").length == 0


def test_dbc_gives_the_da_command_in_volts() -> None:
    """One LSB of the card's converters (hil.joint_card.converters), not a second figure."""
    from hil.joint_card.converters import CODE_MAX, CODE_MIN, volts_to_code

    def code_to_volts(code: int) -> float:
        return code * LSB  # the D/A transfer V(c) = c * LSB (converters.py)

    db = cantools.database.load_file(str(DBC))
    signal = db.get_message_by_name("Drive1_RPDO1").get_signal_by_name("Analog_Command_Code")
    assert signal.unit == "V" and signal.scale == LSB
    assert (signal.minimum, signal.maximum) == (code_to_volts(CODE_MIN), code_to_volts(CODE_MAX))
    for code in (CODE_MIN, -1, 0, 1, 300, CODE_MAX):
        decoded = db.decode_message(0x201, struct.pack("<h", code))["Analog_Command_Code"]
        assert decoded == pytest.approx(code_to_volts(code), abs=1e-12)
        assert db.encode_message(0x201, {"Analog_Command_Code": code_to_volts(code)}) == struct.pack("<h", code)
        assert volts_to_code(decoded) == (code, False)


@pytest.mark.parametrize(("frame_id", "data", "name", "values"), [
    (0x000, b"\x81\x21", "NMT", {"NMT_Command": "RESET_NODE", "NMT_Node_ID": 0x21}),
    (0x000, b"\x01\x00", "NMT", {"NMT_Command": "START", "NMT_Node_ID": "ALL_NODES"}),
    (0x721, b"\x05", "Node33_Heartbeat", {"NMT_State": "OPERATIONAL"}),  # a card's own node 0x21
    (0x702, b"\x00", "Drive2_Heartbeat", {"NMT_State": "INITIALISING"}),  # boot-up
    (0x603, bytes.fromhex("4041600000000000"), "Drive3_SDO_Request",
     {"Command_Specifier": "INITIATE_UPLOAD", "Command_Flags": 0, "Index": 0x6041, "Subindex": 0, "Data": 0}),
    (0x583, bytes.fromhex("4B41600037020000"), "Drive3_SDO_Response",
     {"Command_Specifier": "INITIATE_UPLOAD", "Command_Flags": 0x0B, "Index": 0x6041, "Subindex": 0,
      "Data": 0x237}),
    (0x5A1, bytes.fromhex("8000100000000206"), "Node33_SDO_Response",
     {"Command_Specifier": "ABORT", "Command_Flags": 0, "Index": 0x1000, "Subindex": 0, "Data": 0x06020000}),
    (0x0A1, bytes(8), "Node33_EMCY",
     {"Error_Code": 0, "Error_Register": 0, "Manufacturer_Alarm": 0, "Manufacturer_Detail": 0}),
    (0x080, b"", "SYNC", {}),
])
def test_dbc_names_the_predefined_connection_set(frame_id: int, data: bytes, name: str,
                                                 values: dict[str, object]) -> None:
    db = cantools.database.load_file(str(DBC))
    message = db.get_message_by_frame_id(frame_id)
    assert message.name == name
    assert {k: str(v) if not isinstance(v, int) else v for k, v in message.decode(data).items()} == values


def test_dbc_and_the_codec_agree_on_every_default_pdo() -> None:
    """The card's codec (derived from the declaration) and the generated DBC encode the same bytes."""
    from hil.canopen.dbc import identifier
    from hil.servo_drive.objects import DRIVE_PDOS

    db = cantools.database.load_file(str(DBC))
    for pdo in DRIVE_PDOS.pdos:
        message = db.get_message_by_frame_id(pdo.cob_id(3))
        assert message.name == f"Drive3_{pdo.name}"
        assert message.length == pdo.size
        values = [(-1) ** i * (i + 1) if e.dtype.is_signed else i + 1 for i, e in enumerate(pdo.entries)]
        decoded = message.decode(pdo.pack(*values), decode_choices=False, scaling=False)
        assert decoded == {identifier(e.name): v for e, v in zip(pdo.entries, values, strict=True)}
        assert pdo.unpack(message.encode(decoded, scaling=False)) == tuple(values)


@pytest.mark.slow
def test_cantools_decodes_a_recorded_log(drive_and_network, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    log_path = tmp_path / "drive.asc"
    _drive, network = drive_and_network(node_id=2, params={(0x1006, 0): 10000})
    recorder_bus = can.Bus(interface="virtual", channel=network.bus.channel_id)
    writer = can.Logger(str(log_path))
    recorded: list[can.Message] = []
    notifier = can.Notifier(recorder_bus, [writer, recorded.append], timeout=0.05)
    try:
        node = BaseNode402(2, str(EDS))
        network.add_node(node)
        patient(node)
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine()
        network.sync.start(0.01)
        node.nmt.state = "OPERATIONAL"
        node.rpdo[1].start(0.01)
        node.state = "OPERATION ENABLED"
        node.rpdo[1]["Analog command code"].raw = 300
        # the inertia speeds up (it reaches the over-speed alarm ~0.3 s after): 11 TPDO1s, 0.5 V on the monitor
        wait_for(lambda: sum(m.arbitration_id == FunctionCode.TPDO1 + 2 for m in recorded) > 10
                 and node.tpdo[1]["Speed monitor voltage"].raw > 500, 10.0, "TPDO1s and the speed monitor")
        node.sdo[0x2110][1].raw = 4  # encoder fault -> EMCY
        wait_for(lambda: any(m.arbitration_id == EMCY_BASE + 2 for m in recorded), 10.0, "the EMCY in the log")
        assert node.sdo[0x6041].raw & 0x08  # an SDO upload: request and response in the log
        network.sync.stop()
        node.rpdo[1].stop()
    finally:
        notifier.stop()
        writer.stop()
        recorder_bus.shutdown()
    db = cantools.database.load_file(str(DBC))
    decoded: dict[str, list[dict[str, object]]] = {}
    unknown = []
    for msg in can.LogReader(str(log_path)):
        try:
            message = db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            unknown.append(msg)
            continue
        decoded.setdefault(message.name, []).append(message.decode(msg.data, decode_choices=True))
    assert unknown == []  # every frame of the pre-defined connection set has a name
    assert {str(d["NMT_Command"]) for d in decoded["NMT"]} >= {"ENTER_PRE_OPERATIONAL", "START"}
    assert decoded["Drive2_SDO_Request"] and decoded["Drive2_SDO_Response"]
    assert len(decoded["SYNC"]) > 10
    assert len(decoded["Drive2_TPDO1"]) > 10 and len(decoded["Drive2_TPDO2"]) >= 3
    assert any(d["Statusword"] & 0x6F == 0x27 for d in decoded["Drive2_TPDO2"])  # type: ignore[operator]
    assert max(d["Speed_Monitor_Voltage"] for d in decoded["Drive2_TPDO1"]) > 500  # type: ignore[type-var]
    assert decoded["Drive2_TPDO3"]  # absolute position, 10 Hz
    assert any(d["Analog_Command_Code"] == pytest.approx(300 * LSB) for d in decoded["Drive2_RPDO1"])  # volts
    assert [str(d["Error_Code"]) for d in decoded["Drive2_EMCY"]] == ["INCREMENTAL_SENSOR_1"]
    assert "OPERATIONAL" in {str(d["NMT_State"]) for d in decoded["Drive2_Heartbeat"]}


def test_mech_dbc_decodes_the_link_frames() -> None:
    from hil.plant.link import ShaftState, shaft_frame, torque_frame

    db = cantools.database.load_file(str(ROOT / "docs" / "generated" / "mech.dbc"))
    shaft = shaft_frame(ShaftState(4, -12.5, 314.159))
    assert db.decode_message(shaft.arbitration_id, shaft.data) == {"Motor_Angle": -12.5, "Motor_Velocity": 314.159}
    torque = torque_frame(1, -0.75)
    assert db.get_message_by_frame_id(torque.arbitration_id).name == "Drive1_Torque"
    assert db.decode_message(torque.arbitration_id, torque.data) == {"Motor_Torque": -0.75}
