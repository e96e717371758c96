"""Moving objects over a real router: the simulator's detector and perception's tracker as
processes; a walker crossing ahead of the car is tracked, crossing, predicted near the truth;
malformed and stale scans are dropped and counted, and tracking goes on."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import zenoh

from runtime.bus import Bus, open_session
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.objects import ObjectDetection, ObjectDetections, TrackedObjects
from schemas.status import ServiceStatus
from tests.conftest import start_simulated_service, stop_process, wait_until

WALKER_START_M = (15.0, 0.0, 0.0)
WALKER_VELOCITY_M_S = (0.0, 1.2, 0.0)


def walker_at(stamp_s: float) -> tuple[float, float, float]:
    return tuple(  # type: ignore[return-value]
        p + v * stamp_s for p, v in zip(WALKER_START_M, WALKER_VELOCITY_M_S, strict=True)
    )


def test_a_crossing_walker_is_tracked_over_the_bus(router_endpoint: str, tmp_path: Path) -> None:
    world = tmp_path / "street.json"
    world.write_text(
        json.dumps(
            {
                "name": "street",
                "size_m": [60.0, 40.0, 20.0],
                "resolution_m": 1.0,
                "moving_objects": [
                    {
                        "id": "walker",
                        "kind": "pedestrian",
                        "start_m": list(WALKER_START_M),
                        "velocity_m_s": list(WALKER_VELOCITY_M_S),
                        "radius_m": 0.4,
                    }
                ],
            }
        )
    )
    processes = [
        start_simulated_service(
            "services.sim", router_endpoint, tmp_path, "--set", f"simulator.world_path='{world}'"
        ),
        start_simulated_service(
            "services.perception",
            router_endpoint,
            tmp_path,
            "--set",
            "source=simulation_truth",
            "--set",
            f"world_file='{world}'",
        ),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            published: list[TrackedObjects] = []
            statuses: list[ServiceStatus] = []
            bus.subscribe(topics.PERCEPTION_OBJECTS, published.append)
            bus.subscribe(topics.status_topic("perception"), statuses.append)

            def walker_tracks() -> list:
                if not published:
                    return []
                latest = published[-1]
                return [
                    track
                    for track in latest.tracks
                    if math.dist(track.position_m, walker_at(latest.stamp_s)) < 1.0
                ]

            wait_until(lambda: len(walker_tracks()) == 1, 30.0, "the walker's track")
            wait_until(
                lambda: walker_tracks() and walker_tracks()[0].age_s > 3.0, 30.0, "3 s of it"
            )
            (track,) = walker_tracks()
            assert track.kind == "pedestrian" and track.intent == "crossing"  # car faces east
            two_s = min(
                track.predictions, key=lambda item: abs(item.stamp_s - published[-1].stamp_s - 2)
            )
            error = math.dist(two_s.position_m, walker_at(two_s.stamp_s))
            print(f"walker's 2 s prediction {error:.2f} m off over the bus")
            assert error < 1.0

            # Malformed scans (not JSON, a value past the schema's bounds, an unknown field)
            # and a stale one: dropped and counted; the walker is still tracked.
            session = open_session(BusConfig(connect=(router_endpoint,)))
            try:
                publisher = session.declare_publisher(
                    topics.SIM_OBJECTS.key("car1"),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                # A replay a little older than the newest scan (far older restarts the tracks).
                stale = ObjectDetections(
                    stamp_s=max(0.0, published[-1].stamp_s - 0.05),
                    position_sigma_m=0.15,
                    range_m=40.0,
                    detections=[
                        ObjectDetection(position_m=(1.0, 1.0, 0.0), kind="other", radius_m=0.5)
                    ],
                )
                for payload in (
                    b'{"stamp_s": "soon"',
                    b'{"stamp_s": 1.0, "position_sigma_m": 0.1, "range_m": 40.0, "detections":'
                    b' [{"position_m": [1e300, 0.0, 0.0], "kind": "pedestrian", "radius_m": 1}]}',
                    b'{"stamp_s": 1.0, "position_sigma_m": 0.1, "range_m": 40.0,'
                    b' "detections": [], "colour": "red"}',
                    msgspec.json.encode(stale),
                ):
                    publisher.put(payload)
                publisher.undeclare()
            finally:
                session.close()

            def counters() -> dict[str, int]:
                return statuses[-1].counters if statuses else {}

            wait_until(
                lambda: counters().get("decode_errors", 0) >= 3
                and counters().get("tracking_scans_out_of_order", 0) >= 1,
                10.0,
                "the bad scans counted",
            )
            seen = len(published)
            wait_until(lambda: len(published) > seen + 10, 10.0, "tracks after the bad scans")
            assert len(walker_tracks()) == 1
            assert all(process.poll() is None for process in processes)
    finally:
        for process in processes:
            stop_process(process)
