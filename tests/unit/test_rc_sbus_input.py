"""The SBUS transport on a pseudo-terminal: a port its last user left at SBUS's custom
100 000 baud opens again (a restarted gateway), and every open failure is retried."""

from __future__ import annotations

import os
import threading

from landlib.sbus import sbus_frame_for
from services.rc_gateway.config import SbusInputConfig
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.inputs import SbusSerialInput
from tests.conftest import wait_until


def test_a_port_left_at_the_sbus_rate_opens_again() -> None:
    leader, follower = os.openpty()
    path = os.ttyname(follower)
    frames: list[RcFrame] = []
    lock = threading.Lock()

    def sink(frame: RcFrame) -> None:
        with lock:
            frames.append(frame)

    try:
        for user in range(3):  # the gateway, then two restarts
            transport = SbusSerialInput(SbusInputConfig(port=path), sink)
            transport.start()
            try:

                def heard(user: int = user) -> bool:
                    os.write(leader, sbus_frame_for([1500] * 18, False))
                    with lock:
                        return len(frames) > user

                wait_until(heard, 5.0, f"a frame through open number {user + 1}")
                assert transport.fault == ""
                assert transport.counters()["sbus_open_failures"] == 0
            finally:
                transport.close()
    finally:
        os.close(leader)
        os.close(follower)
