"""Decision service: the behaviour decision and the take-off/landing graph search of claim 1.

Consumes: plan requests on the queryable ``decision/plan`` (``schemas.planning.PlanRequest``,
optionally with an inline world), trajectory verdicts and manual-takeover notices, and
perception's live grid (``perception/grid``, ``perception/grid_update``), the map it plans
on (a new obstacle on the committed path re-plans the task).
Produces: plan results (``PlanResult``: drive/fly segments with take-off and landing points,
length, energy, time, search statistics), motion indices (``MotionIndices``) for the
trajectory service, and the trajectories it authorises for control (``CommittedTrajectory``
on ``decision/trajectory``, checked through ``decision/committed``).

Pure core modules: ``search`` (compiled kernels), ``planner`` (the hybrid plan query),
``baselines``, ``energy``, ``config``, ``behaviour``; ``service`` is the only bus shell.
"""
