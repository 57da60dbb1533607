"""The bare pymavlink readers that :mod:`benchmarks.budget` measures the service against: the
floor of any pymavlink logger, in a process that imports nothing of Companion.

    python -m benchmarks.bare_reader batch PTY 115200 '{"VFR_HUD": 4.0}' 60

``batch``: sleep 20 ms, read what arrived, ``MAVLink.parse_buffer``; ``recv_match``:
``mavutil``'s ``recv_match(blocking=True)``. Both ask for the streams of the plan (message name
-> Hz) with SET_MESSAGE_INTERVAL once the vehicle's heartbeat is seen, as the service does.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any

from benchmarks.reference_design import MAV_CMD_SET_MESSAGE_INTERVAL, PtyConnection

BATCH_SLEEP = 0.02


def main(kind: str, connection: str, baud: int, plan: dict[str, float], duration: float
         ) -> None:
    conn = PtyConnection(connection, baud)
    parser = conn.mav
    parser.robust_parsing = True
    mavlink = sys.modules[type(parser).__module__]
    ids = {cls.msgname: msg_id for msg_id, cls in mavlink.mavlink_map.items()}
    end = time.monotonic() + duration
    requested = False

    def seen(msg: Any) -> None:
        nonlocal requested
        if not requested and msg.get_type() == "HEARTBEAT":
            requested = True
            for name, rate in plan.items():
                conn.mav.command_long_send(msg.get_srcSystem(), 1, MAV_CMD_SET_MESSAGE_INTERVAL,
                                           0, ids[name], 1e6 / rate, 0, 0, 0, 0, 0)

    if kind == "recv_match":
        while time.monotonic() < end:
            msg = conn.recv_match(blocking=True, timeout=1.0)
            if msg is not None:
                seen(msg)
        return
    while time.monotonic() < end:
        time.sleep(BATCH_SLEEP)
        try:
            data = os.read(conn.fd, 65536)
        except BlockingIOError:
            continue
        for msg in parser.parse_buffer(data) or ():
            if not requested:
                seen(msg)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4]),
         float(sys.argv[5]))
