"""Trajectory service: the trajectory generation and evaluation nodes of claim 1 (design §7).

Consumes ``MotionIndices`` (decision's segments, modes, speed limits, take-off and landing
points) on the ``trajectory/generate`` query and perception's live grid
(``perception/grid``, ``perception/grid_update``), the map the candidates are checked
against; produces a ``TrajectoryResult`` (the best time-parametrised trajectory of several
kinodynamic candidates, or verdict "none" with every candidate's reason). It publishes
nothing: decision authorises the winner and commits it for control on
``decision/trajectory`` ([0057]).

Modules: ``config`` (limits, weights, budgets), ``ompl_adapter`` (geometric path planning),
``casadi_adapter`` (time parametrisation), ``fcl_adapter`` (collision), ``occupancy``
(grid masks the planners and checkers share), ``candidates`` (one candidate from one
variant), ``evaluate`` (collision, limits, cost), ``generate`` (the generate-evaluate round),
``service`` (the bus shell).
"""
