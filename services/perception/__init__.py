"""Perception: the map and the vehicle state every other service plans and controls on.

Consumes: the world file (its built-in map, claim 1 step s1); the simulated ultrasonic ranges
and camera detections (``sim/ultrasonic``, ``sim/vision``) for the live grid; with ``source =
"fused"`` the simulated IMU, GPS, magnetometer and barometer, the VCU bridge's ground state
and the FCS bridge's flight state; with ``source = "simulation_truth"`` the simulator's
ground truth. Produces: ``perception/map`` (what grid is in use: size, resolution, occupied
and drivable cell counts, the live grid's version) at 1 Hz, the live grid
(``perception/grid_update``: versioned updates of the changed region of the sensed layer;
``perception/grid``: the full grid on request; docs/perception.md, "The live grid") and
``perception/state`` (the vehicle state, marked with its source; the fused one with its
covariance, health and sensors in use, docs/perception.md).

Outside simulation there are no sensor drivers yet: the service publishes no state, and the
live grid is the built-in map alone.
"""
