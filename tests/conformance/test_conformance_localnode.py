"""The suite against a stack no one here wrote: python canopen's ``LocalNode`` serving hil's drive EDS
(local_node.py, a real process on a fresh ``hil bus serve``), profile 301 (LocalNode has no CiA 402
application). Its verdicts must be exactly the documented limits of that stack, case by case: each
expected failure below names where the limit comes from (canopen 2.4's source, the module and the
function; the one canopen issue that documents one). Every other case must pass or skip."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Any

import pytest
from canopen.objectdictionary import ODArray

from hil.conformance.declaration import load_eds
from hil.servo_drive.generate import eds_text

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]
NODE = 5
HERE = Path(__file__).resolve().parent

NMT_RESET = ("canopen/nmt.py NmtSlave.on_command -> NmtBase.on_command: an NMT reset sets the state to "
             "INITIALISING (0) and leaves it there; no boot-up is sent (send_command does that, on_command "
             "does not), the heartbeat goes on with state 00, and no object is restored")
NO_PDO = ("canopen/node/local.py LocalNode: the tpdo/rpdo objects hold configuration only; nothing sends a "
          "TPDO on SYNC or on an event timer, nothing consumes an RPDO, so no PDO or SYNC behaviour")
NO_RULES = ("canopen/node/local.py LocalNode.set_data: stores any value of the right size after the "
            "writable check; no limits (LowLimit/HighLimit), no CiA 301 PDO rules, no transmission type check")
NO_EMCY = "canopen/emcy.py EmcyProducer: sends only when the application calls it; LocalNode never does"
SDO_SERVER = "canopen/sdo/server.py SdoServer.on_request: "
OD_ARRAY = ("canopen/objectdictionary/__init__.py ODArray.__getitem__: any subindex 1..255 of an ARRAY is made "
            "from its first, so LocalNode answers a subindex past the EDS's last")
NO_CONSUMER = "canopen/node/local.py: no heartbeat consumer (0x1016 is only stored)"
ARRAYS = sorted(i for i, obj in load_eds(None).items() if isinstance(i, int) and isinstance(obj, ODArray))
BLOCK_UPLOAD = (SDO_SERVER + "block_upload ('We currently don't support BLOCK UPLOAD') answers a block upload "
                "initiate as a segmented upload (0x41) whatever the protocol switch threshold (0 here: no switch "
                "allowed) and the block size, and the start (0xA3) the same way")

EXPECTED_FAILURES: dict[str, str] = {
    "test_boot_up_after_reset[reset-node]": NMT_RESET,
    "test_boot_up_after_reset[reset-comm]": NMT_RESET,
    **{f"test_nmt_transition[{s}-{r}]": NMT_RESET for s in ("pre-operational", "operational", "stopped")
       for r in ("reset-node", "reset-comm")},
    "test_reset_scope": NMT_RESET,
    "test_stopped_node_answers_no_sdo": ("canopen/node/local.py: the SdoServer is subscribed to 0x600+id in every "
                                         "NMT state (STOPPED included)"),
    "test_tpdos_after_every_sync": NO_PDO,
    "test_transmission_type_n": NO_PDO,
    "test_mapping_change_takes_effect": NO_PDO,
    "test_event_timer": NO_PDO,
    "test_rpdo_length_error[shorter]": NO_PDO,
    "test_rpdo_length_error[longer]": NO_PDO,
    "test_sync_follows_0x1005": NO_PDO,
    "test_tpdo_and_heartbeat_layouts": NO_PDO,
    "test_rpdo_encoded_with_the_dbc": NO_PDO,
    "test_emcy_cob_id": NO_EMCY,
    "test_cob_id_change_only_while_invalid": NO_RULES,
    **{f"test_mapping_rule[{c}]": NO_RULES for c in ("while-valid", "count-not-zero", "no-object", "not-mappable",
                                                     "over-64-bits")},
    "test_transmission_type[type-241]": NO_RULES,
    "test_transmission_type[type-251]": NO_RULES,
    "test_value_outside_the_limits[below]": NO_RULES,
    "test_value_outside_the_limits[above]": NO_RULES,
    "test_abort_code[segmented-write-of-4-bytes-into-0x1017]": (
        SDO_SERVER + "init_download takes a segmented download's announced size without comparing it to the "
        "object's"),
    "test_bad_command_specifier[upload-segment-alone]": (
        SDO_SERVER + "segmented_upload answers an upload segment outside a transfer (an empty last segment)"),
    "test_bad_command_specifier[download-segment-alone]": (
        SDO_SERVER + "segmented_download checks the toggle bit first: 0x05030000, not 0x05040001"),
    "test_download_to_missing_object": (
        "canopen/node/local.py LocalNode.set_data -> ODVariable: a VAR ignores the subindex; the length check "
        "answers 0x06070010 for 0x1017:01"),
    "test_client_abort_gets_no_answer": SDO_SERVER + "request_aborted only logs: the open upload goes on",
    **{f"test_block_upload[{c}]": BLOCK_UPLOAD for c in ("crc", "no-crc", "sub-blocks-of-2")},
    **{f"test_block_upload_invalid_block_size[{n}]": BLOCK_UPLOAD for n in (0, 128)},
    "test_block_transfer_times_out[upload]": BLOCK_UPLOAD,
    **{f"test_eds_object[0x{index:04X}]": OD_ARRAY for index in ARRAYS},
    "test_heartbeat_consumer": NO_CONSUMER,
}
# (the block download cases skip: SdoServer.block_download aborts every block download initiate with
# 0x05040001, "Block download is not supported", which is how CiA 301 lets a server decline it)


def normalized(name: str) -> str:
    """``test_x[node5-a-b]`` -> ``test_x[a-b]``, ``test_x[node5]`` -> ``test_x``."""
    return re.sub(r"\[node\d+\]$", "", re.sub(r"\[node\d+-", "[", name))


def start_local_node(lab: Any, *options: str) -> None:
    with open(lab.run_dir / f"{lab.name}.localnode.log", "wb") as log:
        proc = lab.processes.python(str(HERE / "local_node.py"), "--can", lab.can, "--node", str(NODE), *options,
                                    stdout=log, stderr=subprocess.STDOUT)
    lab.wait_heartbeat(NODE, proc)


def test_localnode_verdicts_are_its_documented_limits(lab: Any) -> None:
    start_local_node(lab)
    result = lab.conformance("--node", str(NODE), "--profile", "301", timeout=360)
    assert result.returncode == 1, result.explain()  # it fails: canopen's LocalNode is no complete slave
    cases = result.cases()
    failed = {normalized(c["name"]) for c in cases if c["outcome"] == "failed"}
    unexpected = failed - set(EXPECTED_FAILURES)
    missing = set(EXPECTED_FAILURES) - failed
    assert not unexpected and not missing, (
        f"failed but not a documented limit: {sorted(unexpected)}; documented but passed: {sorted(missing)}\n"
        + result.summary)
    groups = {c["group"] for c in cases}
    assert {"EDS", "OD", "SDO", "PDO", "SYNC", "EMCY", "error control", "NMT"} <= groups, groups
    assert "CiA 402" not in groups  # profile 301
    assert sum(c["outcome"] == "passed" for c in cases) >= 100, result.summary
    print(result.summary)


# The cases of the optional objects hil's drive lacks (they skip there): run against LocalNode serving hil's
# EDS plus those objects (optional_objects.eds). LocalNode stores whatever is written and produces nothing.
OPTIONAL_FAILURES = {
    "test_error_history": NO_RULES + " (0x1003:00 = 1 taken)",
    "test_store_restore_signature[store-0x1010]": NO_RULES + " (a wrong signature taken)",
    "test_store_restore_signature[restore-0x1011]": NO_RULES + " (a wrong signature taken)",
    "test_optional_sync_object[counter-0x1019]": NO_RULES + " (the reserved value 1 taken)",
    "test_heartbeat_consumer": NO_CONSUMER,
    "test_node_guarding": "canopen/nmt.py NmtSlave: no answer to a node guarding RTR (heartbeat only)",
    "test_emcy_inhibit_time": NO_EMCY,
}
OPTIONAL_PASSES = {"test_optional_sync_object[window-0x1007]", "test_fault_reaction_option"}
OPTIONAL_CASES = ("test_error_history or test_store_restore or test_optional_sync_object or test_heartbeat_consumer"
                  " or test_node_guarding or test_emcy_inhibit_time or test_fault_reaction_option")


def missing_sections(eds: str, extra: str) -> str:
    """The sections of ``extra`` whose object ``eds`` does not declare (hil's drive gains objects: a
    section twice is an error to canopen's EDS reader)."""
    have = {m.group(1).upper() for m in re.finditer(r"^\[([0-9A-Fa-f]{4})", eds, re.MULTILINE)}
    kept = [part for part in re.split(r"(?m)^(?=\[)", extra)
            if not (m := re.match(r"\[([0-9A-Fa-f]{4})", part)) or m.group(1).upper() not in have]
    return "".join(kept)


def test_optional_object_cases_run_where_declared(lab: Any) -> None:
    eds = lab.tmp / "with_optional_objects.eds"
    eds.write_text(eds_text() + "\n" + missing_sections(eds_text(), (HERE / "optional_objects.eds").read_text()))
    start_local_node(lab, "--eds", str(eds))
    result = lab.conformance("--node", str(NODE), "--eds", str(eds), "-k", OPTIONAL_CASES, timeout=240)
    outcomes = {normalized(c["name"]): c["outcome"] for c in result.cases()}
    assert {n for n, o in outcomes.items() if o == "failed"} == set(OPTIONAL_FAILURES), result.summary
    assert {n for n, o in outcomes.items() if o == "passed"} == OPTIONAL_PASSES, result.summary
    assert "skipped" not in outcomes.values(), result.summary  # declared now: none skips
    print(result.summary)
