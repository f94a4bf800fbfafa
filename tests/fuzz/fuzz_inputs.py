"""Fuzz targets of the parsers that read hil's own inputs, in process: system files, the memory API,
firmware images and CLI arguments (the bus, client, wire and SDO targets are in :mod:`fuzz_targets`,
with the :class:`~fuzz_targets.Report` both fill). Seeded like them.
"""

from __future__ import annotations

import contextlib
import io
import math
import random
import time
import zlib
from pathlib import Path
from typing import Any

from fuzz_targets import ROOT, Report, call_typed

# --- system files, in process -----------------------------------------------------------------------------

SYSTEM_VALUES = ('"x"', "0", "-1", "1e999", "nan", "inf", "-inf", "9" * 60, "true", "[]", "[[[[1]]]]", "{}",
                 "{a = 1}", '"\\u0000"', '""', "0.0", "1.5", "[1, \"a\"]", "2026-01-01", '"' + "a" * 300 + '"')


def system_case(rng: random.Random, base: list[str]) -> str:
    lines = list(base)
    for _ in range(rng.randint(1, 3)):
        roll = rng.random()
        i = rng.randrange(len(lines)) if lines else 0
        if roll < 0.4 and lines and "=" in lines[i]:
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {rng.choice(SYSTEM_VALUES)}"
        elif roll < 0.55 and lines:
            del lines[i]
        elif roll < 0.65 and lines:
            lines.insert(i, lines[rng.randrange(len(lines))])
        elif roll < 0.75:
            n = rng.choice([10, 100, 1000, 5000])
            lines.insert(i, "deep = " + "[" * n + "]" * n)
        elif roll < 0.85:
            lines.insert(i, rng.randbytes(rng.randint(1, 20)).decode("latin-1"))
        elif roll < 0.92:
            lines.insert(i, f"[{rng.choice(['axis', 'system', 'bus', 'plant', 'x', '[axis]'])}]")
        else:
            lines = lines[: rng.randint(0, len(lines))]
    return "\n".join(lines)


def fuzz_system(cases: int, seed: int, tmp: Path) -> Report:
    """Mutated system files through ``loads_system`` (text) and ``load_system`` (a file of random bytes)."""
    from hil.host.system import load_system, loads_system

    rng = random.Random(seed)
    report = Report("system")
    base = (ROOT / "hil" / "systems" / "scara.toml").read_text().splitlines()
    path = tmp / "fuzz.toml"
    t0 = time.perf_counter()
    for i in range(cases):
        text = system_case(rng, base)
        call_typed(report, f"loads_system(case {i} of seed {seed})", loads_system, text, "<fuzz>")
        if i % 20 == 0:
            raw = text.encode(errors="surrogatepass")
            if rng.random() < 0.5:
                at = rng.randrange(len(raw) + 1)
                raw = raw[:at] + rng.randbytes(rng.randint(1, 8)) + raw[at:]
            path.write_bytes(raw)
            call_typed(report, f"load_system(<file of case {i} of seed {seed}>)", load_system, path)
        report.cases += 1
    path.unlink(missing_ok=True)
    report.seconds = time.perf_counter() - t0
    return report


# --- the memory API, in process ----------------------------------------------------------------------------

MEMORY_ARGS: tuple[Any, ...] = (0, 1, -1, 0x7FFF, 0x8000, 1 << 40, 1.5, math.nan, math.inf, "0", "x", "", None,
                                [], [1], {}, b"\x00", True, (1, 2), object())
FIELD_PATHS = ("header.magic", "header.sample_period_us", "card1.status.state", "card1.command.servo",
               "card9.status.state", "nosuch", "", "card1.", "card1.status", "card1.status.x", ".",
               "card0.status.state")


def fuzz_memory(name: str, cases: int, seed: int) -> Report:
    """Random arguments to the public calls of a host-side global memory (a private file of its own)."""
    from hil.memory import GlobalMemory

    rng = random.Random(seed)
    report = Report("memory")

    def arg() -> Any:
        roll = rng.random()
        if roll < 0.4:
            return rng.choice(MEMORY_ARGS)
        if roll < 0.7:
            return rng.randint(-10, 0x8010)
        return rng.choice(FIELD_PATHS)

    mem = GlobalMemory.create(name, axes=2)
    calls: list[tuple[str, int]] = [("get", 1), ("get_phys", 1), ("set", 2), ("set_phys", 2), ("read_word", 1),
                                    ("write_word", 2), ("read_byte", 2), ("write_byte", 3), ("read_words", 2),
                                    ("describe_address", 1), ("view", 1), ("card", 1), ("exchange", 1), ("field", 1)]
    t0 = time.perf_counter()
    try:
        for _ in range(cases):
            method, arity = rng.choice(calls)
            args = [arg() for _ in range(arity)]
            if method == "read_words" and isinstance(args[1], int) and not isinstance(args[1], bool):
                args[1] = min(args[1], 0x9000)
            call_typed(report, f"{method}({', '.join(map(repr, args))})", getattr(mem, method), *args)
            report.cases += 1
    finally:
        mem.close()
        mem.remove()
    report.seconds = time.perf_counter() - t0
    return report


# --- firmware images, in process (the card's validate_image) --------------------------------------------

IMAGE_MODELS = (("pid", {"kp": 40.0, "kd": 1.5, "ki": 20.0, "i_limit": 2.0, "u_max": 10.0}),
                ("pd_sched", {"kp_hi": 60.0, "kd_hi": 2.0, "kp_lo": 25.0, "kd_lo": 0.8, "v_tol": 0.2, "u_max": 10.0}))


def image_case(rng: random.Random, images: list[bytes]) -> bytes:
    """A valid image mutated (bytes flipped or set, entries cut, lengths changed), its CRC fixed most of the
    time so the mutation reaches the structure and parameter checks behind it."""
    data = bytearray(rng.choice(images))
    body = data[:-4]
    for _ in range(rng.randint(1, 4)):
        roll = rng.random()
        at = rng.randrange(len(body))
        if roll < 0.4:
            body[at] = rng.getrandbits(8)
        elif roll < 0.55 and len(body) > 36:
            entry = 36 + 20 * rng.randrange(max(1, (len(body) - 36) // 20))
            body[min(entry + 16, len(body) - 1)] = rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 99, 255])  # format code
        elif roll < 0.65:
            body[34:36] = rng.getrandbits(16).to_bytes(2, "little")  # parameter count
        elif roll < 0.75:
            del body[at:at + rng.randint(1, 22)]
        elif roll < 0.85:
            body[at:at] = rng.randbytes(rng.randint(1, 22))
        else:
            body[12:16] = rng.getrandbits(32).to_bytes(4, "little")  # sample period
    if rng.random() < 0.8:  # the declared length agrees, the CRC matches
        body[8:12] = (len(body) + 4).to_bytes(4, "little")
    data = body + zlib.crc32(bytes(body)).to_bytes(4, "little") if rng.random() < 0.9 else body + rng.randbytes(4)
    return bytes(data)


def fuzz_image(cases: int, seed: int) -> Report:
    """``validate_image`` never raises: every bad image comes back as a FirmwareError with its code."""
    from hil.joint_card.image import build_image, validate_image

    rng = random.Random(seed)
    report = Report("image")
    images = [build_image(model, params, 1e-3) for model, params in IMAGE_MODELS]
    t0 = time.perf_counter()
    for i in range(cases):
        data = image_case(rng, images)
        try:
            validate_image(data)
        except Exception as exc:  # validate_image returns errors; anything raised is a finding
            report.untyped += 1
            report.note(f"validate_image(bytes.fromhex({data.hex()!r})) (case {i}, seed {seed}) -> "
                        f"{type(exc).__name__}: {exc}"[:600])
        report.cases += 1
    report.seconds = time.perf_counter() - t0
    return report


# --- CLI arguments, in process -----------------------------------------------------------------------------

WORDS = ("bus", "serve", "send", "record", "bridge", "drive", "card", "plant", "sync", "mem", "status", "up",
         "down", "demo", "host", "conformance", "inject", "--can", "hil:x", "--axis", "--node-id", "-1", "0",
         "999999999999", "nan", "inf", "1e400", "--param", "a=b", "=", "--mode", "lockstep", "--json", "--probe",
         "--duration", "--mech", "inertia:nan", "--", "-h", "", "\x00", "é", "--tcp", "--quantum", "123#DEAD",
         "--name", "../x", "--all", "--bitrate", "--stall-timeout", "socketcan:", ":", "hil:")
#: subcommands that only read (a nonexistent system's status): run through main(), not only parsed
RUNNABLE = frozenset({"status"})


def cli_case(rng: random.Random) -> list[str]:
    argv = [rng.choice(WORDS) for _ in range(rng.randint(0, 6))]
    if rng.random() < 0.2:
        argv.append(rng.randbytes(rng.randint(0, 6)).decode("latin-1"))
    return argv


def fuzz_cli(cases: int, seed: int) -> Report:
    """Random argument lists through the parser (every subcommand; nothing is started) and, for the
    read-only ``hil status``, through ``main()``: only SystemExit and a return code may come out."""
    from hil.cli.main import build_parser, main

    rng = random.Random(seed)
    report = Report("cli")
    parser = build_parser()
    t0 = time.perf_counter()
    sink = io.StringIO()
    for _ in range(cases):
        argv = cli_case(rng)
        if rng.random() < 0.1:
            argv = ["status", f"fuzz-nosuch{rng.randint(0, 9)}", *argv[:2]]
        with contextlib.redirect_stderr(sink), contextlib.redirect_stdout(sink):
            try:
                parser.parse_args(argv)
                if argv and argv[0] in RUNNABLE:
                    main(argv)
            except SystemExit:
                pass
            except Exception as exc:
                report.untyped += 1
                report.note(f"hil {argv!r} -> {type(exc).__name__}: {exc}"[:300])
        if "Traceback" in sink.getvalue():
            report.tracebacks += 1
            report.note(f"hil {argv!r} printed a traceback")
        sink.seek(0)
        sink.truncate()
        report.cases += 1
    report.seconds = time.perf_counter() - t0
    return report
