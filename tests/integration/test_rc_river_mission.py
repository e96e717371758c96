"""The pilot on the river mission over the whole simulated stack (``tests/rc_river.py``): the
switch to manual on the ground and over the river reaches the VCU's CAN wire and the
autopilot's MAVLink from the sticks within one control cycle and decision drops its task;
the sticks drive the car; the switch back resumes the mission from where the car stands;
RC loss in manual in the air hovers, lands and stays latched; after the pilot's recovery the
mission resumes to its end.

``RC_RIVER_RUNS`` (default 1) runs, on one stack, each across the river and the next back;
``bench/rc_latency.py`` runs 10 for the worst-of-10 numbers in docs/rc_gateway.md.
"""

from __future__ import annotations

import os
from pathlib import Path

from tests.rc_river import RiverStack, RunNumbers, river_run, summary
from tests.rc_wire import MOST_FRAMES_LATE, WIRE_BOUND_S

RUNS = int(os.environ.get("RC_RIVER_RUNS", "1"))


def test_the_pilot_on_the_river_mission(router_endpoint: str, tmp_path: Path) -> None:
    stack = RiverStack(router_endpoint, tmp_path)
    runs: list[RunNumbers] = []
    try:
        stack.start()
        for _ in range(RUNS):
            runs.append(river_run(stack))
    finally:
        codes = stack.stop()
    assert all(code == 0 for code in codes), stack.logs()
    print(summary(runs))
    for run in runs:
        # The sticks on both wires within control's cycle plus the transport (``river_run``
        # asserts the rest: at most one cycle of control, ``MOST_FRAMES_LATE`` CAN frames and
        # one setpoint of the autonomous drive or flight after the carrier, the sticks' exact
        # values).
        assert run.ground_rc_to_frame_s <= WIRE_BOUND_S, run
        assert run.ground_frames_late <= MOST_FRAMES_LATE, run
        assert run.air_rc_to_override_s <= WIRE_BOUND_S, run
