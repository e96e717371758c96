"""``landair mission --wait``'s progress line (``landair.progress``): the bar along the
current trajectory, the leg, the mode, the distance to go; in place on a terminal, a line per
milestone in a log."""

from __future__ import annotations

import io

from landair.progress import MissionProgress, ProgressPrinter, bar
from schemas.planning import MissionStatus, Progress
from schemas.vehicle import ModeStatus


def progress(plan_id: str, to_go_m: float, eta_s: float = 10.0) -> Progress:
    return Progress(
        plan_id=plan_id, segment_index=0, distance_to_go_m=to_go_m, eta_s=eta_s, stamp_s=1.0
    )


def test_the_bar_fills_by_the_fraction_clipped() -> None:
    assert bar(0.0, 10) == "[----------]"
    assert bar(0.46, 10) == "[#####-----]"
    assert bar(1.7, 4) == "[####]"
    assert bar(-1.0, 4) == "[----]"


def test_the_line_shows_the_share_of_the_trajectory_behind_the_leg_and_the_mode() -> None:
    mission = MissionProgress()
    assert mission.line() == ""
    mission.on_status(
        MissionStatus(stamp_s=1.0, mission_id="m", state="driving", leg_index=0, leg_count=2)
    )
    mission.on_mode(ModeStatus(stamp_s=1.0, mode="autonomous", phase="ground", reason=""))
    mission.on_progress(progress("m.0", 400.0, 60.0))
    mission.on_progress(progress("m.0", 300.0, 41.0))
    assert mission.line() == (
        "[#####---------------]  25 %  leg 1/2  autonomous ground  300 m to go  ETA 41 s"
    )
    # A re-plan is a new trajectory: its first distance to go is its length.
    mission.on_progress(progress("m.1", 200.0))
    assert mission.fraction() == 0.0


def test_a_log_gets_a_line_per_tenth_a_terminal_one_line_rewritten() -> None:
    mission = MissionProgress()
    log, terminal = io.StringIO(), io.StringIO()
    to_log, to_terminal = ProgressPrinter(log, False), ProgressPrinter(terminal, True)
    for to_go_m in (100.0, 99.0, 95.0, 89.0, 88.0, 50.0):
        mission.on_progress(progress("m.0", to_go_m))
        to_log.show(mission)
        to_terminal.show(mission)
    to_terminal.end_line()
    # 0 %, 1 % and 5 % are in the first tenth; 11 % and 12 % in the second; 50 %.
    assert [line.split("]")[1].split("%")[0].strip() for line in log.getvalue().splitlines()] == [
        "0",
        "11",
        "50",
    ]
    assert terminal.getvalue().count("\r") == 6 and terminal.getvalue().endswith("\n")
