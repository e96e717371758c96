"""``landair mission --goal X,Y,Z [--goal ...] [--wait S]``: send a mission to decision.

Decision plans the first leg from where the vehicle is, has trajectory generate it, commits
it and answers; the command then waits (up to ``--follow-timeout``) until control reports
that it follows the commit, so a ``landair mode autonomous`` right after it finds the
trajectory there (control confirms each commit with decision first). With
``--wait`` the command follows decision's status until the mission is done, failed or
terminated; ``landair mission --wait S`` without a goal follows the running mission.
Exit 0 accepted and followed by control (and, with ``--wait``, done), 1 refused, not
followed or not done, 2 no router.
"""

from __future__ import annotations

import argparse
import json
import threading
import time

from landair.arguments import add_bus_arguments, open_command_bus, point_m
from runtime.bus import QueryFailed
from schemas import topics
from schemas.planning import Mission, MissionReply
from schemas.status import ServiceStatus


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mission``."""
    parser = subparsers.add_parser("mission", help="send a mission (waypoints) to decision")
    parser.add_argument(
        "--goal",
        dest="goals",
        action="append",
        type=point_m,
        metavar="X,Y,Z",
        help="a waypoint (m, world frame); repeat for several, in order; none with --wait "
        "follows the running mission",
    )
    parser.add_argument("--id", default="mission", help="mission id (letters, digits, _.-)")
    add_bus_arguments(parser)
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the plan")
    parser.add_argument("--wait", type=float, metavar="S", help="then follow it for up to S s")
    parser.add_argument(
        "--follow-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for control to follow the committed leg",
    )
    parser.set_defaults(handler=run)


def run(arguments: argparse.Namespace) -> int:
    """Send the mission, print decision's answer, optionally follow it to the end."""
    if not arguments.goals and arguments.wait is None:
        print("mission: give at least one --goal, or --wait to follow the running mission")
        return 1
    bus = open_command_bus(arguments, "mission")
    if bus is None:
        return 2
    with bus:
        statuses: list[ServiceStatus] = []
        changed = threading.Event()

        def on_status(status: ServiceStatus) -> None:
            statuses.append(status)
            changed.set()

        bus.subscribe(topics.status_topic("decision"), on_status)
        control: list[ServiceStatus] = []
        bus.subscribe(topics.status_topic("control"), control.append)
        if arguments.goals:
            try:
                mission = Mission(mission_id=arguments.id, waypoints_m=arguments.goals)
                reply: MissionReply = bus.request(
                    topics.DECISION_MISSION, mission, arguments.timeout
                )
            except QueryFailed as failure:
                print(json.dumps({"error": failure.code, "detail": failure.detail}))
                return 1
            except ValueError as error:  # msgspec validation of the waypoints
                print(json.dumps({"error": "bad_request", "detail": str(error)}))
                return 1
            print(f"mission {reply.mission_id}: accepted; {reply.detail}")
            following = f"following mission {reply.mission_id} leg "
            deadline = time.monotonic() + arguments.follow_timeout
            while not (control and following in control[-1].detail):
                if time.monotonic() > deadline:
                    seen = control[-1].detail if control else "no status from control"
                    print(f"mission {reply.mission_id}: control does not follow it yet ({seen})")
                    return 1
                time.sleep(0.05)
            print(f"mission {reply.mission_id}: control follows it")
        if arguments.wait is None:
            return 0
        deadline = time.monotonic() + arguments.wait
        last_detail = ""
        while time.monotonic() < deadline:
            changed.wait(0.5)
            changed.clear()
            detail = statuses[-1].detail if statuses else ""
            if detail != last_detail:
                print(f"  {detail}")
                last_detail = detail
            for ending, code in (
                ("mission done", 0),
                ("mission failed", 1),
                ("mission terminated", 1),
            ):
                if detail.startswith(ending):
                    return code
        print(f"mission: not done within {arguments.wait} s")
        return 1
