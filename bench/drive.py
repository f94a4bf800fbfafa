"""Servo-drive bench: the drive's cost per sample (µs) for 1 and 4 axes.

    .venv/bin/python bench/drive.py [--samples N] [--repeat R]

One sample of one axis = the card's RPDO1 (controlword + D/A code) and the SYNC handled by the
drive node: the synchronous RPDO applied on SYNC, shaft state read, encoder/speed monitor,
alarms, speed/current loop, torque frame to the link, TPDO1 and TPDO2 packed and sent. Two
figures per axis count:

* node: frames go to a null sink and the mechanics is the built-in inertia load, so the figure is
  the drive's own Python cost;
* virtual bus: each drive on its own python-can ``virtual`` bus object of one channel, a master
  object sending the RPDOs and SYNC and draining the TPDOs; includes python-can's deepcopy and
  queue per frame and every drive receiving every frame, as separate processes on one bus would.

Best of ``--repeat`` runs (the least disturbed by other processes on the machine).
"""

from __future__ import annotations

import argparse
import time

import can

from hil.canopen.protocol import Command, FunctionCode, NmtCommand, State, state_of
from hil.servo_drive import objects as o
from hil.servo_drive.link import InertiaLoad
from hil.servo_drive.node import DriveNode
from hil.servo_drive.objects import Mode

#: DriveNode._on_sync before it was split into phases (the parent of the commit that split it), by
#: bench_sync interleaved with the new one in one process, load average 3 on this 2-core machine
SYNC_BASELINE_US = 14
#: no command timeout: the bench sends a command every sample anyway
PARAMS = {(o.PARAM_BY_KEY["command_timeout"].index, 0): 0}
SERVO_ON = [c.controlword for c in (Command.SHUTDOWN, Command.SWITCH_ON, Command.ENABLE_OPERATION)]
ENABLED = Command.ENABLE_OPERATION.controlword
SYNC = can.Message(arbitration_id=FunctionCode.SYNC, data=b"", is_extended_id=False)


def rpdo_frame(drive: DriveNode, values: dict[tuple[int, int], int]) -> can.Message:
    """The frame of the drive's RPDO that maps exactly ``values``' objects, from its live mapping
    (the bench follows whatever PDO set the drive declares)."""
    for ch in drive.rpdos:
        if ch.valid and {e.key for e in ch.entries} == set(values):
            data = ch.layout.pack(*[values[e.key] for e in ch.entries])
            return can.Message(arbitration_id=ch.cob_id, data=data, is_extended_id=False)
    raise LookupError(f"node {drive.node_id}: no RPDO maps exactly {sorted(values)}")


def command_frames(drive: DriveNode, controlword: int, dac: int) -> list[can.Message]:
    """The card's per-sample command: controlword and D/A code, in one RPDO or in two."""
    cw, dac_key = (o.CONTROLWORD, 0), (o.ANALOG_COMMAND, 0)
    try:
        return [rpdo_frame(drive, {cw: controlword, dac_key: dac})]
    except LookupError:
        return [rpdo_frame(drive, {cw: controlword}), rpdo_frame(drive, {dac_key: dac})]


def enabled_drives(axes: int, send, first: int = 1) -> list[DriveNode]:  # type: ignore[no-untyped-def]
    drives = []
    for axis in range(first, first + axes):
        drive = DriveNode(axis, send, link=InertiaLoad(axis, 3e-4, 1e-4), params=PARAMS)
        drive.start(0.0)
        start = can.Message(arbitration_id=FunctionCode.NMT, data=[NmtCommand.START, axis], is_extended_id=False)
        drive.handle(start, 0.0)
        drive.store[(o.MODES_OF_OPERATION, 0)] = int(Mode.ANALOG_CURRENT)
        for cw in SERVO_ON:
            for msg in command_frames(drive, cw, 0):
                drive.handle(msg, 0.0)
            drive.handle(SYNC, 0.0)
        assert state_of(drive.statusword) is State.OPERATION_ENABLED, hex(drive.statusword)
        drives.append(drive)
    return drives


def frames(drives: list[DriveNode], samples: int) -> list[list[can.Message]]:
    """Per sample: each axis's command (a D/A triangle), then SYNC."""
    out = []
    for k in range(samples):
        code = (k % 400) - 200
        batch = [m for d in drives for m in command_frames(d, ENABLED, code)]
        batch.append(SYNC)
        out.append(batch)
    return out


def bench_sync(samples: int) -> float:
    """``DriveNode._on_sync`` alone (the drive physics), µs per call: best batch mean of 5."""
    sink: list[can.Message] = []
    drive = enabled_drives(1, sink.append)[0]
    on_sync = drive._on_sync
    best = float("inf")
    n = max(1, samples // 5)
    for _ in range(5):
        t0 = time.perf_counter()
        for k in range(n):
            on_sync(k * 1e-3)
        best = min(best, (time.perf_counter() - t0) / n)
        sink.clear()
    return best * 1e6


def bench_node(axes: int, samples: int) -> float:
    sink: list[can.Message] = []
    drives = enabled_drives(axes, sink.append)
    work = frames(drives, samples)
    t0 = time.perf_counter()
    for k, batch in enumerate(work):
        now = k * 1e-3
        for msg in batch:
            for drive in drives:
                drive.handle(msg, now)
        if len(sink) > 10000:
            sink.clear()
    elapsed = time.perf_counter() - t0
    for drive in drives:
        assert drive.counters.internal_errors == 0
        assert state_of(drive.statusword) is State.OPERATION_ENABLED, "a drive left OPERATION ENABLED during the bench"
    return elapsed / samples * 1e6


def bench_virtual(axes: int, samples: int) -> float:
    channel = f"bench-drive-{axes}-{time.monotonic_ns()}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(axes)]
    master = can.Bus(interface="virtual", channel=channel)
    try:
        drives = [enabled_drives(1, bus.send, first=axis)[0] for axis, bus in enumerate(buses, start=1)]
        work = frames(drives, samples)
        t0 = time.perf_counter()
        for k, batch in enumerate(work):
            now = k * 1e-3
            for msg in batch:
                master.send(msg)
            for drive, bus in zip(drives, buses, strict=True):
                while (got := bus.recv(timeout=0)) is not None:
                    drive.handle(got, now)
            while master.recv(timeout=0) is not None:
                pass
        elapsed = time.perf_counter() - t0
        for drive in drives:
            assert drive.counters.internal_errors == 0
            assert state_of(drive.statusword) is State.OPERATION_ENABLED
    finally:
        for bus in buses:
            bus.shutdown()
        master.shutdown()
    return elapsed / samples * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(f"servo drive cost per 1 ms sample, best of {args.repeat} x {args.samples} samples")
    print(f"{'axes':>4}  {'node µs/sample':>15}  {'per axis':>9}  {'virtual bus µs/sample':>22}  {'per axis':>9}")
    for axes in (1, 4):
        node = min(bench_node(axes, args.samples) for _ in range(args.repeat))
        virtual = min(bench_virtual(axes, args.samples) for _ in range(args.repeat))
        print(f"{axes:>4}  {node:>15.1f}  {node / axes:>9.1f}  {virtual:>22.1f}  {virtual / axes:>9.1f}")
    sync = bench_sync(args.samples * 4)
    print(f"drive physics (DriveNode._on_sync) alone: {sync:.1f} µs per SYNC "
          f"(before the phase split: {SYNC_BASELINE_US} µs at load 3)")


if __name__ == "__main__":
    main()
