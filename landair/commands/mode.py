"""``landair mode autonomous|manual|hold``: ask control's mode gate for a mode.

Publishes an ``OperatorModeCommand`` on ``control/mode_request`` until control's
``control/mode`` shows the request decided (a status whose ``answered_operator`` is this
``--operator`` and whose ``answered_request_s`` is at or after the first request's stamp: a
status decided before the request arrived is no answer to it): granted (the mode is the
requested one) or refused (the gate's reason, e.g. "autonomous refused: no trajectory").
Exit 0 granted, 1 refused or no answer, 2 no router.
"""

from __future__ import annotations

import argparse
import threading
import time

from landair.arguments import add_bus_arguments, open_command_bus
from schemas import topics
from schemas.vehicle import ModeStatus, OperatorModeCommand

RESEND_PERIOD_S = 0.2


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mode``."""
    parser = subparsers.add_parser("mode", help="request autonomous, manual or hold from control")
    parser.add_argument("requested_mode", choices=["autonomous", "manual", "hold"])
    add_bus_arguments(parser)
    parser.add_argument("--operator", default="cli", help="who asks (a name)")
    parser.add_argument("--reason", default="", help="why, for the log")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for control")
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Send the request until control answers; print its decision."""
    bus = open_command_bus(arguments, "mode")
    if bus is None:
        return 2
    statuses: list[ModeStatus] = []
    arrived = threading.Event()

    def on_status(status: ModeStatus) -> None:
        statuses.append(status)
        arrived.set()

    with bus:
        bus.subscribe(topics.CONTROL_MODE, on_status)
        publisher = bus.publisher(topics.CONTROL_MODE_REQUEST)
        deadline = time.monotonic() + arguments.timeout
        first_request_s = time.monotonic()
        while time.monotonic() < deadline:
            publisher.put(
                OperatorModeCommand(
                    stamp_s=time.monotonic(),
                    requested_mode=arguments.requested_mode,
                    operator=arguments.operator,
                    reason=arguments.reason,
                )
            )
            arrived.clear()
            arrived.wait(RESEND_PERIOD_S)
            # The answers to this request: granted, or refused with the gate's reason.
            answers = [
                status
                for status in statuses
                if status.answered_operator == arguments.operator
                and status.answered_request_s >= first_request_s
            ]
            for status in answers:
                if status.mode == arguments.requested_mode:
                    print(f"mode: {status.mode} ({status.reason})")
                    return 0
                if "refused" in status.reason:
                    print(f"mode: refused, still {status.mode}: {status.reason}")
                    return 1
        if statuses:
            last = statuses[-1]
            print(
                f"mode: not granted within {arguments.timeout} s, still {last.mode}: {last.reason}"
            )
        else:
            print(f"mode: no answer from control within {arguments.timeout} s")
        return 1
