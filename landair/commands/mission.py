"""``landair mission [send] --goal X,Y,Z [--goal ...] [--via decision|gcs] [--wait S]``,
``landair mission status`` and ``landair mission abort``.

``send`` (the default: ``landair mission --goal ...`` is the same) sends a mission to
decision, directly (``--via decision``, the default: the vehicle profile has no ground
station) or through the ground station's ``gcs/mission`` (``--via gcs``), which forwards it to
decision and logs it on its page. Decision plans the first leg from where the vehicle is, has
trajectory generate it, commits it and answers; the command then waits (up to
``--follow-timeout``) until control reports that it follows the commit, so a ``landair mode
autonomous`` right after it finds the trajectory there (control confirms each commit with
decision first). With ``--wait`` the command follows decision's status until the mission is
done, failed or terminated, with a progress line (``landair.progress``: a bar along the current
trajectory, the leg, control's mode and phase, the distance to go and the ETA; in place on a
terminal, a line per tenth of the bar in a log); ``landair mission --wait S`` without a goal
follows the running mission. Exit 0 accepted and followed by control (and, with ``--wait``,
done), 1 refused, not followed or not done, 2 no router.

``status`` prints decision's mission status and control's mode once (exit 0, or 1 when
neither is heard within ``--timeout``). ``abort`` asks control's mode gate for hold (as
``landair mode hold``): the vehicle stops on the ground or holds position in the air, and
nothing moves until the operator engages autonomy again or sends another mission.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from landair.arguments import add_bus_arguments, open_command_bus, point_m
from landair.commands import mode as mode_command
from landair.progress import MissionProgress, ProgressPrinter
from runtime.bus import QueryFailed
from schemas import topics
from schemas.planning import Mission, MissionReply, MissionStatus
from schemas.status import ServiceStatus
from schemas.vehicle import ModeStatus


def add_send_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``send`` (also taken by ``mission`` itself, the old form)."""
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
    parser.add_argument(
        "--via",
        choices=["decision", "gcs"],
        default="decision",
        help="decision/mission directly, or the ground station's gcs/mission",
    )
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


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mission`` with ``send`` (the default), ``status`` and ``abort``."""
    parser = subparsers.add_parser("mission", help="send, show or abort a mission")
    add_send_arguments(parser)
    parser.set_defaults(handler=run)
    actions = parser.add_subparsers(dest="action", metavar="send|status|abort")
    # SUPPRESS: an option the subcommand is not given keeps the value parsed before it.
    send = actions.add_parser(
        "send", help="send a mission (the default)", argument_default=argparse.SUPPRESS
    )
    add_send_arguments(send)
    status = actions.add_parser("status", help="decision's mission status and control's mode")
    add_bus_arguments(status)
    status.add_argument("--timeout", type=float, default=3.0, help="seconds to listen")
    status.set_defaults(handler=show_status)
    abort = actions.add_parser("abort", help="hold: the vehicle stops (control's mode gate)")
    add_bus_arguments(abort)
    abort.add_argument("--operator", default="cli", help="who asks (a name)")
    abort.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for control")
    abort.set_defaults(handler=abort_mission)


def show_status(arguments: argparse.Namespace) -> int:
    """Print decision's latest mission status and control's mode."""
    bus = open_command_bus(arguments, "mission status")
    if bus is None:
        return 2
    missions: list[MissionStatus] = []
    modes: list[ModeStatus] = []
    with bus:
        bus.subscribe(topics.DECISION_MISSION_STATUS, missions.append)
        bus.subscribe(topics.CONTROL_MODE, modes.append)
        deadline = time.monotonic() + arguments.timeout
        while not (missions and modes) and time.monotonic() < deadline:
            time.sleep(0.05)
    if missions:
        status = missions[-1]
        leg = f" leg {status.leg_index + 1}/{status.leg_count}" if status.leg_count else ""
        detail = f": {status.detail}" if status.detail else ""
        print(f"mission {status.mission_id or '-'}: {status.state}{leg}{detail}")
    else:
        print(f"mission: no status from decision within {arguments.timeout} s")
    if modes:
        print(f"mode: {modes[-1].mode} ({modes[-1].phase}): {modes[-1].reason}")
    else:
        print(f"mode: no answer from control within {arguments.timeout} s")
    return 0 if missions or modes else 1


def abort_mission(arguments: argparse.Namespace) -> int:
    """Ask the mode gate for hold, as ``landair mode hold`` does."""
    arguments.requested_mode = "hold"
    arguments.reason = "mission abort"
    return mode_command.run(arguments)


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
                query = topics.GCS_MISSION if arguments.via == "gcs" else topics.DECISION_MISSION
                reply: MissionReply = bus.request(query, mission, arguments.timeout)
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
        progress = MissionProgress()
        bus.subscribe(topics.DECISION_MISSION_STATUS, progress.on_status)
        bus.subscribe(topics.CONTROL_MODE, progress.on_mode)
        bus.subscribe(topics.CONTROL_PROGRESS, progress.on_progress)
        printer = ProgressPrinter(sys.stdout, sys.stdout.isatty())
        deadline = time.monotonic() + arguments.wait
        last_detail = ""
        while time.monotonic() < deadline:
            changed.wait(0.5)
            changed.clear()
            detail = statuses[-1].detail if statuses else ""
            if detail != last_detail:
                printer.end_line()
                print(f"  {detail}")
                last_detail = detail
            for ending, code in (
                ("mission done", 0),
                ("mission failed", 1),
                ("mission terminated", 1),
            ):
                if detail.startswith(ending):
                    return code
            printer.show(progress)
        printer.end_line()
        print(f"mission: not done within {arguments.wait} s")
        return 1
