"""docs/firmware.md names every error code with its number and every built-in model."""

from __future__ import annotations

from pathlib import Path

from firmware_models import ImageErrorCode, model_names

DOC = Path(__file__).resolve().parents[2] / "docs" / "firmware.md"


def test_every_error_code_is_documented_with_its_number() -> None:
    text = DOC.read_text()
    for code in ImageErrorCode:
        assert f"| {int(code)} | {code.name} |" in text, code.name


def test_every_built_in_model_is_documented() -> None:
    text = DOC.read_text()
    for name in ("pid", "pd_sched", "state_space", "adaptive_ct", "current_pi"):
        assert name in model_names()
        assert f"### `{name}`" in text, name
