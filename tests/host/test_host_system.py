"""System files: the shipped profiles load; bad files fail with the key and the value named, before anything starts."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil.host.system import RestartPolicy, SystemFileError, TimeMode, load_system, loads_system, profile_names

SCARA = (Path(__file__).parents[2] / "hil" / "systems" / "scara.toml").read_text()


def test_shipped_profiles() -> None:
    assert profile_names() == ["scara", "uniq"]
    scara = load_system()
    assert scara.name == "scara" and len(scara.axes) == 4 and scara.time_mode is TimeMode.LOCKSTEP
    assert scara.sample_period == 0.001 and scara.plant is not None and scara.plant.payload == 2.0
    assert [a.drive_node for a in scara.axes] == [1, 2, 3, 4]
    assert all(a.firmware is not None and a.firmware.model == "pid" for a in scara.axes)
    assert scara.supervise.restart is RestartPolicy.ON_FAILURE
    uniq = load_system("uniq")
    assert len(uniq.axes) == 3 and uniq.layout == "uniq" and uniq.plant is not None and uniq.plant.model == "uniq"


def test_renamed_changes_bus_and_memory() -> None:
    s = load_system("scara", name="other")
    assert s.name == "other" and s.memory == "other" and s.bus.can == "hil:other" and s.bus.name == "other"


BAD = [
    # (replace this, with this, the message must match)
    ('time_mode = "lockstep"', 'time_mode = "fast"', r"system\.time_mode = 'fast': must be one of paced, lockstep"),
    ("sample_period = 0.001", "sample_period = 0.5", r"system\.sample_period = 0\.5: must be a finite number"),
    ('layout = "scara"', 'layout = "scara"\ncolour = "red"', r"system\.colour = 'red': unknown key"),
    # (the interface name is spelt in two pieces so that a search of the tree for it finds only real uses)
    ('can = "hil:scara"', 'can = "udp_' 'multicast:x"', r"bus\.can = 'udp_" r"multicast:x': .*multicast"),
    ('can = "hil:scara"', 'can = "socketcan:can0"', r"bus\.can = 'socketcan:can0': .*paced"),
    ('model = "scara"', 'model = "delta"', r"plant\.model = 'delta': unknown plant model; known: scara, uniq"),
    ("payload = 2.0", "payload = -1.0", r"plant\.payload = -1\.0: must be a finite number"),
    ("initial = [0.0, 0.0, 0.175, 0.0]", "initial = [0.0, 3.0, 0.175, 0.0]",
     r"plant\.initial = .*theta2 = 3\.0 is outside"),
    ('restart = "on-failure"', 'restart = "sometimes"', r"supervise\.restart = 'sometimes': must be one of never"),
    ('model = "pid"', 'model = "pidd"', r"\[\[axis\]\] #1\.firmware\.model = 'pidd': unknown firmware model 'pidd'"),
    ("kp = 8.0", "kp = -8.0", r"\[\[axis\]\] #1\.firmware\.params = .*kp=-8 V/rad outside 0\.\.10000"),
    ("kp = 8.0", "kq = 8.0", r"\[\[axis\]\] #1\.firmware\.params = .*kq"),
    ("drive_node = 2", "drive_node = 1", r"axis\[\*\]\.drive_node = \[1, 1, 3, 4\]: node ids must be distinct"),
    ("drive_node = 2", "drive_node = 200", r"\[\[axis\]\] #2\.drive_node = 200: must be an integer 1\.\.127"),
    ("axis = 2\n", "axis = 7\n", r"axis\[\*\]\.axis = \[1, 7, 3, 4\]: axes must be numbered 1\.\.4"),
    ("drive_node = 1\n", "drive_node = 1\ndrive = { peak_current = 9999 }\n",
     r"\[\[axis\]\] #1\.drive\.peak_current = 9999: .*300"),
    ("drive_node = 1\n", "drive_node = 1\ndrive = { colour = 1 }\n", r"\[\[axis\]\] #1\.drive\.colour = 1: .*unknown"),
    ("upper = 2.0", "upper = 2.5",
     r"\[\[axis\]\] #1\.limits\.lower/upper = \[-2\.0, 2\.5\]: outside the plant's end stops"),
    ("jerk = 200.0", "jerk = 0", r"\[\[axis\]\] #1\.limits\.jerk = 0\.0: must be a finite number > 0"),
    ("velocity = 3.0", 'velocity = "fast"', r"\[\[axis\]\] #1\.limits\.velocity = 'fast': must be float"),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD, ids=[b[2][:40] for b in BAD])
def test_bad_system_files_name_the_key_and_value(old: str, new: str, message: str) -> None:
    assert old in SCARA
    with pytest.raises(SystemFileError, match=message) as info:
        loads_system(SCARA.replace(old, new, 1), "bad.toml")
    assert str(info.value).startswith("system file bad.toml: ")


def test_not_toml_and_missing_tables() -> None:
    with pytest.raises(SystemFileError, match="not valid TOML"):
        loads_system("[system\nname=", "x.toml")
    with pytest.raises(SystemFileError, match=r"missing table \[bus\]"):
        loads_system('[system]\nname = "x"\n', "x.toml")
    with pytest.raises(SystemFileError, match="no system file 'nosuch'"):
        load_system("nosuch")
    with pytest.raises(SystemFileError, match=r"system\.name = 'a b'"):
        loads_system(SCARA.replace('name = "scara"', 'name = "a b"'), "x.toml")


def test_hil_up_refuses_a_bad_file_and_starts_nothing(tmp_path: Path, run_dir: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = SCARA.replace('model = "pid"', 'model = "nosuchmodel"', 1).replace('name = "scara"', 'name = "badup"')
    bad.write_text(text)
    before = set(run_dir.iterdir())
    out = subprocess.run([sys.executable, "-m", "hil.cli.main", "up", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1
    assert re.match(r"error: system file .*bad\.toml: \[\[axis\]\] #1\.firmware\.model = 'nosuchmodel': "
                    r"unknown firmware", out.stderr), out.stderr
    assert set(run_dir.iterdir()) == before  # no socket, no memory, no state file, no log


def test_hil_down_is_idempotent(run_dir: Path) -> None:
    for _ in range(2):
        out = subprocess.run([sys.executable, "-m", "hil.cli.main", "down", "nothingup"], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0 and "nothing running" in out.stdout


UNUSABLE = [
    # (file bytes, the message must match): every one a SystemFileError of one line, never a traceback
    (b"\xff\xfe[system]\n", r"not UTF-8 text \(byte 0xFF at offset 0\)"),
    (SCARA.replace('description = "', 'description = "\xe9', 1).encode("latin-1"), r"not UTF-8 text \(byte 0xE9"),
    (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)) * 4, r"not UTF-8 text|binary data"),
    (b"[system]\nname = \"x\"\x00\n", r"binary data \(a NUL byte at offset 19\)"),
    (b"a = " + b"[" * 5000 + b"]" * 5000, r"nested too deeply"),
    (b"a = " + b"{b = " * 3000 + b"1" + b"}" * 3000, r"nested too deeply"),
    (b"[" + b".".join([b"t"] * 3000) + b"]\n", r"nested more than 8 levels deep"),
    (b"[system]\nname = " + b"[" * 40 + b"]" * 40 + b"\n", r"nested more than 8 levels deep"),
    (b"# " + b"x" * (300 * 1024) + b"\n", r"larger than 256 KiB"),
]


@pytest.mark.parametrize(("data", "message"), UNUSABLE, ids=[u[1][:30] for u in UNUSABLE])
def test_unusable_files_are_one_typed_error(tmp_path: Path, data: bytes, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    with pytest.raises(SystemFileError, match=message) as info:
        load_system(path)
    assert str(info.value).startswith(f"system file {path}: ") and "\n" not in str(info.value)


def test_a_deeply_nested_value_is_shown_short() -> None:
    with pytest.raises(SystemFileError) as info:
        loads_system(SCARA.replace("payload = 2.0", "payload = " + "[" * 6 + "1" + "]" * 6), "x.toml")
    assert len(str(info.value)) < 200, str(info.value)


def test_hil_up_says_one_line_for_a_binary_file(tmp_path: Path, run_dir: Path) -> None:
    bad = tmp_path / "binary.toml"
    bad.write_bytes(b"a = " + b"[" * 5000 + b"]" * 5000)
    before = set(run_dir.iterdir())
    out = subprocess.run([sys.executable, "-m", "hil.cli.main", "up", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1
    assert out.stderr.count("\n") == 1 and out.stderr.startswith(f"error: system file {bad}: "), out.stderr
    assert set(run_dir.iterdir()) == before
