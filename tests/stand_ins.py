"""The test in another service's role, over the real bus (for process-level tests)."""

from __future__ import annotations

from runtime.bus import Bus, RequestError
from schemas import topics
from schemas.planning import CommitQuery, CommittedTrajectory, Trajectory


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
