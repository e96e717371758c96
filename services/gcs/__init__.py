"""Ground station: the operator's web page, bridged to the bus (design §1, issue 14).

Consumes: ``perception/state`` (pose, trail, speed, altitude, battery), ``control/mode``
(the mode gate and its answers), ``decision/trajectory`` (the committed trajectory),
``decision/mission_status``, the failsafe events of control, decision and the supervisor,
and every service's status heartbeat (liveness); the world file it shows.
Produces: a web page on a loopback address (``http_host``, ``http_port``; 0 = ephemeral, the
URL is in the status detail) with live data over a WebSocket; ``control/mode_request`` for
its one-click autonomous / manual / hold buttons; in manual, the page's keys or gamepad as
the RC gateway's ground-station stream (UDP, ``landlib.ground_rc``; its address from
``rc_gateway/ground_stream``, its ``RcInput`` shown back); ``gcs/heartbeat`` (control's
link-loss watch); answers ``gcs/mission`` by forwarding the mission to ``decision/mission``;
asks ``decision/plan`` for the plan to a clicked goal before it is sent; lists the vehicles
on the bus (liveliness tokens) for the page's picker.

``live`` (what the page is told, pure), ``remote`` (the driving page's sticks -> stream
packets, pure) and ``web`` (the HTTP and WebSocket server, given plain callables) hold the
logic; ``service`` is the only bus code; ``static/`` the page
(plain HTML, CSS and JavaScript, no build step). docs/gcs.md has the details.
"""
