"""Perception: the map and the vehicle state every other service plans and controls on.

Consumes: the world file (its built-in map, claim 1 step s1) and, in the simulation profile,
the simulator's ground truth ``sim/truth``.
Produces: ``perception/map`` (what grid is in use: size, resolution, occupied and drivable
cell counts) at 1 Hz and ``perception/state`` (the vehicle state, marked with its source).

Sensor fusion of GPS/IMU/magnetometer/barometer is not built yet: in the sim profile the
state is the simulator's ground truth, labelled ``source = "simulation_truth"`` so that no
consumer mistakes it for an estimate; outside simulation the service publishes no state.
"""
