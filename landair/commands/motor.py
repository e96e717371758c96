"""``landair motor MOTOR overheat|stuck``: fault one of the simulated flight module's motors.

Publishes a ``MotorFaultInjection`` on ``sim/motor_fault`` (the simulator's ESC model,
docs/vehicle.md) a few times over ``--repeat-s`` (a fault is idempotent: repeats make sure a
subscriber that matched late gets it), then follows ``bridges/actuators`` for up to
``--timeout`` seconds and prints the FCS bridge's verdict on the motor. Exit 0 sent, 2 no
router.
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import get_args

from landair.arguments import add_bus_arguments, open_command_bus
from schemas import topics
from schemas.vehicle import ActuatorHealth, MotorFaultInjection, MotorFaultKind

RESEND_PERIOD_S = 0.1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``motor``."""
    parser = subparsers.add_parser("motor", help="fault a simulated motor (ESC and motor)")
    parser.add_argument("motor", type=int, choices=range(1, 13), metavar="MOTOR", help="1..12")
    parser.add_argument("kind", choices=get_args(MotorFaultKind))
    add_bus_arguments(parser)
    parser.add_argument("--repeat-s", type=float, default=0.5, help="seconds to resend it")
    parser.add_argument(
        "--timeout", type=float, default=2.0, help="seconds to watch the bridge's verdict"
    )
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Send the fault, then print what the FCS bridge makes of the motor."""
    bus = open_command_bus(arguments, "motor", allow_simulation_topics=True)
    if bus is None:
        return 2
    latest: list[ActuatorHealth] = []
    changed = threading.Event()

    def on_health(health: ActuatorHealth) -> None:
        latest[:] = [health]
        changed.set()

    name = f"motor_{arguments.motor}"
    with bus:
        bus.subscribe(topics.BRIDGE_ACTUATORS, on_health)
        publisher = bus.publisher(topics.SIM_MOTOR_FAULT)
        stop_s = time.monotonic() + arguments.repeat_s
        while True:
            publisher.put(
                MotorFaultInjection(
                    stamp_s=time.monotonic(), motor=arguments.motor, kind=arguments.kind
                )
            )
            if time.monotonic() >= stop_s:
                break
            time.sleep(RESEND_PERIOD_S)
        print(f"motor: {name} {arguments.kind} sent")
        deadline = time.monotonic() + arguments.timeout
        while time.monotonic() < deadline:
            changed.clear()
            if latest and name in latest[0].faulty:
                break
            changed.wait(max(0.0, deadline - time.monotonic()))
        if not latest:
            print("motor: no bridges/actuators heard (is the FCS bridge running?)")
            return 0
        motor = next((m for m in latest[0].motors if m.name == name), None)
        if motor is None:
            print(f"motor: the bridge knows no {name} ({len(latest[0].motors)} motors)")
        else:
            print(f"motor: {name} {motor.verdict} {motor.reason}".rstrip())
        return 0

