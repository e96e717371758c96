"""Control: the motion control unit (claim 1; [0057], [0058]) and the mode gate (design §8).

Consumes: ``decision/trajectory`` (decision's commits: the trajectory to follow, once
``decision/committed`` confirms it; see ``authority``), ``decision/task`` (a terminate ends
the active mission), the vehicle state from ``perception/state`` (default; in the sim
profile perception relays the simulator's ground truth there) or ``sim/truth``
(``state_source = "simulation_truth"``, simulation only), ``bridges/ground_state`` and
``bridges/flight_state`` (VCU and flight-controller feedback, the pilot-takeover flag),
``rc_gateway/input`` (the RC), ``control/mode_request`` (operator).
Produces: ``control/ground_command`` (50 Hz, from the ground MPC or the RC or hold),
``control/flight_setpoint`` (20 Hz, position + velocity feed-forward, yaw along the path),
``control/flight_command`` (take-off/landing actions), ``control/mode`` (the gate's
decision with its reason), ``control/progress`` (segment, distance to go, ETA) and
``decision/task`` (terminate on manual takeover, re-plan on large tracking error).

Core modules (pure, tested without the bus): ``authority`` (which commits are followed),
``mode_gate``, ``ground_mpc`` (with the CasADi model in ``casadi_model``), ``pure_pursuit``
(the baseline), ``air_tracking``, ``transitions``, ``reference`` (the trajectory as
arrays), ``execution``; ``plant`` is the kinematic-bicycle stand-in the bench and the
closed-loop tests drive.
"""
