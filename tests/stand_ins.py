"""The test in another service's role, over the real bus (for process-level tests)."""

from __future__ import annotations

import threading
import time

from runtime.bus import Bus, RequestError
from schemas import topics
from schemas.planning import CommitQuery, CommittedTrajectory, Trajectory
from schemas.vehicle import TransmitterControl
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep, channels_for


class DecisionStandIn:
    """The test in decision's role: commits trajectories as leg 0 of ``mission_id`` and
    confirms its latest commit when control asks (``decision/committed``)."""

    def __init__(self, bus: Bus, mission_id: str = "river_test") -> None:
        self.mission_id = mission_id
        self.committed: CommittedTrajectory | None = None
        self.publisher = bus.publisher(topics.DECISION_TRAJECTORY)
        bus.serve(topics.DECISION_COMMITTED, self.confirm)

    def confirm(self, query: CommitQuery) -> CommittedTrajectory:
        """Decision's answer to control's check: the test's commit, or ``not_committed``."""
        committed = self.committed
        if committed is None or (committed.mission_id, committed.leg_index) != (
            query.mission_id,
            query.leg_index,
        ):
            raise RequestError("not_committed", "not the test's commit")
        return committed

    def commit(self, trajectory: Trajectory, stamp_s: float) -> Trajectory:
        """Commit ``trajectory`` as leg 0 at ``stamp_s`` (s, the test's clock); return it."""
        self.committed = CommittedTrajectory(
            mission_id=self.mission_id, leg_index=0, trajectory=trajectory, stamp_s=stamp_s
        )
        self.publisher.put(self.committed)
        return trajectory


class Remote:
    """The test in the pilot's role: moves the simulator's remote by publishing
    ``TransmitterControl`` (the pulses of ``mapping``, the gateway's); re-sent every 0.1 s,
    so that a late subscriber still gets the positions (they hold anyway). ``close`` ends
    the re-sending (before the bus closes)."""

    def __init__(self, bus: Bus, mapping: ChannelMapping) -> None:
        self.publisher = bus.publisher(topics.SIM_TRANSMITTER)
        self.mapping = mapping
        self.step = StickStep(at_s=0.0)
        self.is_powered = True
        self.moved_s = 0.0
        """When the sticks last moved (``time.monotonic``, s)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._resend, daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop re-sending and wait for the last send to finish."""
        self._stop.set()
        self._thread.join(2.0)

    def move(self, step: StickStep, is_powered: bool = True) -> None:
        """Set the sticks and switches (and the power) now."""
        self.step, self.is_powered = step, is_powered
        self.moved_s = time.monotonic()
        self._send()

    def _send(self) -> None:
        self.publisher.put(
            TransmitterControl(
                stamp_s=time.monotonic(),
                channels_us=channels_for(self.step, self.mapping),
                is_powered=self.is_powered,
            )
        )

    def _resend(self) -> None:
        while not self._stop.wait(0.1):
            self._send()
