"""Every clause is shown able to fail: against a deliberately broken drive (broken_drive.py, a real
process) the suite exits non-zero and its report names exactly the failing clauses. (The clauses no
broken drive breaks are listed in docs/conformance.md with what fails them instead.)"""

from __future__ import annotations

from typing import Any

import pytest

from hil.conformance.clauses import Clause

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

C = Clause
# (bug of broken_drive.py, the cases to run (-k), the clauses that must fail: exactly these)
BROKEN: list[tuple[str, str, set[Clause]]] = [
    ("heartbeat-period", "test_heartbeat_period", {C.HEARTBEAT_PERIOD}),
    ("sdo-in-stopped", "test_stopped_node_answers_no_sdo", {C.NMT_STOPPED}),
    ("wrong-abort", "test_abort_code", {C.SDO_ABORT_CODES}),
    ("pdo-skip", "test_tpdos_after_every_sync", {C.PDO_SYNC}),
    ("stale-mapping", "test_mapping_change_takes_effect", {C.PDO_MAPPING}),
    ("level-reset", "test_fault_reset_needs_the_rising_edge", {C.DS402_FAULT_RESET_EDGE}),
    ("command-kept", "test_command_before_servo_on_is_ignored", {C.SEED_COMMAND_IGNORED}),
    ("emcy-repeat", "test_one_emcy_per_event", {C.EMCY_ONCE}),
    ("eds-default", "test_eds_object and 0x2005", {C.EDS_OBJECT}),
    ("ro-writable", "test_eds_object and 0x1001 or test_abort_code and 0x1001", {C.EDS_OBJECT, C.SDO_ABORT_CODES}),
    ("no-error-register", "test_mandatory_object", {C.OD_MANDATORY}),
    ("specifier-code", "test_bad_command_specifier", {C.SDO_COMMAND_SPECIFIER}),
    ("range-code", "test_value_outside_the_limits", {C.SDO_VALUE_RANGE}),
    ("answer-client-abort", "test_client_abort", {C.SDO_PROTOCOL}),
    ("stop-ignored", "test_nmt_transition and pre-operational-stop", {C.NMT_TRANSITION}),
    ("reset-comm-all", "test_reset_scope", {C.NMT_RESET_SCOPE}),
    ("unknown-nmt-resets", "test_unknown_command_ignored", {C.NMT_UNKNOWN_COMMAND}),
    ("pdo-rules-off", "test_mapping_rule or test_transmission_type and type- or test_cob_id_change",
     {C.PDO_MAPPING_RULES, C.PDO_TRANSMISSION_TYPES, C.PDO_COB_ID_VALID}),
    ("rpdo-length-silent", "test_rpdo_length_error or test_emcy_cob_id", {C.PDO_RPDO_LENGTH, C.EMCY_COB_ID}),
    ("sync-fixed", "test_sync_follows", {C.SYNC_COB_ID}),
    ("mode-display-stuck", "test_mode_of_operation or test_mode_display_follows", {C.DS402_MODES, C.DS402_MODE_SWITCH}),
    ("halt-disables", "test_halt_keeps_state", {C.DS402_HALT}),
    ("wo-readable", "test_read_write_only or test_eds_object and 0x2110", {C.SDO_ACCESS, C.EDS_OBJECT}),
    ("timeout-code", "test_server_times_out_open_transfer or test_block_transfer_times_out",
     {C.SDO_PROTOCOL, C.SDO_BLOCK_TIMEOUT}),
    ("block-crc-init", "test_block_upload or test_block_download", {C.SDO_BLOCK}),
    ("block-crc-ignored", "test_block_download_wrong_crc", {C.SDO_BLOCK_CRC}),
    ("block-crc-forced", "test_block_download and no-crc", {C.SDO_BLOCK}),
    ("block-seq-ignored", "test_block_download_segment_out_of_order", {C.SDO_BLOCK_SEQUENCE}),
    ("block-size-any", "test_block_upload_invalid_block_size", {C.SDO_BLOCK_SIZE}),
    ("block-length-code", "test_block_download_size_indication", {C.SDO_SIZE}),
    ("block-last-n", "test_block_upload", {C.SDO_BLOCK}),
    ("pp-never-reached", "test_profile_position", {C.DS402_PROFILE_POSITION}),
    ("homing-never-attained", "test_homing_attains", {C.DS402_HOMING}),
    ("pv-half-speed", "test_profile_velocity", {C.DS402_PROFILE_VELOCITY}),
    ("halt-ignored-pv", "test_halt_stops", {C.DS402_HALT_STOPS}),
]


@pytest.mark.parametrize(("bug", "checks", "clauses"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_drive_fails_naming_the_clause(lab: Any, bug: str, checks: str, clauses: set[Clause]) -> None:
    lab.broken_drive(1, bug)
    result = lab.conformance("--node", "1", "-k", checks)
    assert result.returncode == 1, result.explain()
    failed = [c for c in result.cases() if c["outcome"] == "failed"]
    assert failed, result.explain()
    assert {c["clause"] for c in failed} == {c.text for c in clauses}, result.explain()
    lines = result.summary.splitlines()
    for which in clauses:  # the case's line says FAIL and its clause (wrapped: the reference may follow)
        assert any(line.startswith("    FAIL") and which.info.reference in " ".join(" ".join(lines[i:i + 3]).split())
                   for i, line in enumerate(lines)), result.summary
        assert which.info.reference in result.stdout  # the readable summary on stdout names it too
    print(result.summary)
