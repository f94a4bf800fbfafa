"""An independent CANopen stack as a process: python canopen's ``LocalNode`` serving hil's drive EDS.

    python local_node.py --can hil:NAME --node 5 [--eds FILE]

canopen's documented way to run a slave: ``LocalNode(id, od)``, ``network.add_node``, then the NMT
slave's boot-up (``nmt.send_command(0x81)``, which sends 0x700+id 00) and PRE-OPERATIONAL (which
starts the heartbeat of 0x1017 with python-can's ``send_periodic``). Nothing here answers for it:
what the suite sees is canopen's behaviour (tests/conformance/test_conformance_localnode.py lists
its known limits and where each is documented).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

import canopen

from hil.canopen.protocol import NmtCommand
from hil.conformance.declaration import load_eds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--can", required=True, help="IFACE:CHANNEL, e.g. hil:lab")
    parser.add_argument("--node", type=int, default=5)
    parser.add_argument("--eds", type=Path, help="the EDS to serve (default: hil's drive's)")
    args = parser.parse_args()
    interface, channel = args.can.split(":", 1)
    network = canopen.Network()
    network.connect(interface=interface, channel=channel)
    node = canopen.LocalNode(args.node, load_eds(args.eds, args.node))
    network.add_node(node)
    node.nmt.send_command(int(NmtCommand.RESET_NODE))  # INITIALISING: canopen sends the boot-up
    node.nmt.send_command(int(NmtCommand.ENTER_PRE_OPERATIONAL))  # starts the heartbeat
    stop = threading.Event()

    def on_term(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_term)
    print(f"canopen LocalNode {args.node} on {args.can}", flush=True)
    try:
        stop.wait()
    finally:
        node.nmt.stop_heartbeat()
        # canopen's disconnect joins its notifier; with the bus server already gone it may wait long
        closer = threading.Thread(target=network.disconnect, daemon=True)
        closer.start()
        closer.join(timeout=2.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
