"""The model registry: names, duplicate rejection, and third-party models through entry points."""

from __future__ import annotations

import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

import pytest

import firmware_models
from firmware_models import FirmwareModel, ImageErrorCode, Registry, SampleInputs, SampleOutputs, get_model
from firmware_models.errors import DuplicateModelError, UnknownModelError
from firmware_models.pid import PidModel
from hil.joint_card.image import build_image, validate_image

BUILT_INS = {"pid", "pd_sched", "state_space", "adaptive_ct", "current_pi"}


class _Echo(FirmwareModel):
    name = "echo"
    cycles = 10

    def _reset(self) -> None:
        pass

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        return SampleOutputs(inputs.setpoint_position, inputs.setpoint_position)


class _OtherPid(_Echo):
    name = "pid"


def test_installed_entry_points_name_the_built_ins() -> None:
    eps = {ep.name: ep for ep in entry_points(group="hil.firmware_models")}
    assert set(eps) >= BUILT_INS
    for name in BUILT_INS:
        cls = eps[name].load()
        assert cls.name == name
        assert get_model(name) is cls


def test_fresh_registry_finds_the_built_ins_through_entry_points() -> None:
    reg = Registry()
    assert set(reg.names()) >= BUILT_INS
    assert reg.get("pid") is PidModel


def test_duplicate_names_are_refused() -> None:
    reg = Registry(group=None)
    reg.register(_Echo)
    reg.register(_Echo)  # the same class twice is not a duplicate
    reg.register(PidModel)
    with pytest.raises(DuplicateModelError) as info:
        reg.register(_OtherPid)
    assert info.value.code == ImageErrorCode.DUPLICATE_MODEL
    assert reg.get("pid") is PidModel
    with pytest.raises(TypeError):
        reg.register(int)  # type: ignore[type-var]


def test_unknown_name() -> None:
    with pytest.raises(UnknownModelError) as info:
        Registry(group=None).get("nope")
    assert info.value.code == ImageErrorCode.UNKNOWN_MODEL


def test_bad_declarations_fail_at_class_creation() -> None:
    with pytest.raises(TypeError):

        class _Long(_Echo):
            name = "a_name_that_is_too_long"

    with pytest.raises(TypeError):

        class _Twice(_Echo):
            name = "twice"
            parameters = (PidModel.parameters[0], PidModel.parameters[0])


def test_an_abstract_intermediate_base_needs_no_name() -> None:
    class _Base(FirmwareModel):  # a third party's own base: no name, hooks still abstract
        cycles = 5

    class _Concrete(_Base):
        name = "concrete"

        def _reset(self) -> None:
            pass

        def _step(self, inputs: SampleInputs) -> SampleOutputs:
            return SampleOutputs()

    assert _Concrete({}).step(SampleInputs(0, 1e-3)).command_volts == 0.0
    with pytest.raises(TypeError):

        class _Nameless(_Base):
            def _reset(self) -> None:
                pass

            def _step(self, inputs: SampleInputs) -> SampleOutputs:
                return SampleOutputs()


def _install_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, ep_name: str, model_name: str) -> None:
    """A real third-party distribution on sys.path: a module and its dist-info with an entry point."""
    module = f"hil_thirdparty_{ep_name}"
    (tmp_path / f"{module}.py").write_text(
        textwrap.dedent(
            f"""
            from firmware_models import FirmwareModel, ParamSpec, SampleOutputs, FixedFormat

            class Gain(FirmwareModel):
                name = {model_name!r}
                version = 3
                parameters = (ParamSpec("k", FixedFormat.Q8_8, 0.0, 10.0, "V/rad", "gain"),)
                cycles = 20

                def _reset(self):
                    pass

                def _step(self, inputs):
                    u = self.p["k"] * (inputs.setpoint_position - inputs.position)
                    return SampleOutputs(u, u)
            """
        )
    )
    dist = tmp_path / f"{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[hil.firmware_models]\n{ep_name} = {module}:Gain\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, module, raising=False)


def test_third_party_model_registers_through_the_entry_point(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _install_plugin(tmp_path, monkeypatch, "ext_gain", "ext_gain")
    reg = Registry()
    assert "ext_gain" in reg.names()
    assert set(reg.names()) >= BUILT_INS
    cls = reg.get("ext_gain")
    model = cls({"k": 2.5})
    assert model.step(SampleInputs(0, 1e-3, setpoint_position=1.0)).command_volts == 2.5
    # the default registry meets it too, and images can name it
    monkeypatch.setattr(firmware_models.registry.REGISTRY, "_loaded", False)
    try:
        result = validate_image(build_image("ext_gain", {"k": 4.0}))
        assert not isinstance(result, Exception), str(result)
        assert result.model_version == 3
    finally:
        firmware_models.registry.REGISTRY._models.pop("ext_gain", None)


def test_third_party_duplicate_of_a_built_in_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _install_plugin(tmp_path, monkeypatch, "pid", "pid")
    with pytest.raises(DuplicateModelError):
        Registry().names()


def test_entry_point_whose_name_differs_from_the_model_is_skipped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _install_plugin(tmp_path, monkeypatch, "alias", "real_name")
    with pytest.warns(UserWarning, match="alias"):
        names = Registry().names()
    assert "alias" not in names and "real_name" not in names
