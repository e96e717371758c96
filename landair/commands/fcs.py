"""``landair fcs selftest``: bench bring-up of the flight controller with the FCS bridge's code.

Connects, waits until the autopilot can arm (ArduPilot needs its EKF on GPS: about 40 s after
a SITL boot), GUIDED, arms, takes off to 5 m, flies a 10 m square with position setpoints
streamed at 20 Hz, lands, disarms, and prints each phase with its time. It speaks as the
vehicle's companion computer (``--system-id``, component 191), as the FCS bridge does. The same
command runs against the simulator (``tcp:127.0.0.1:PORT`` or ``udpout:127.0.0.1:PORT``) and a
real ArduPilot Copter SITL (``tcp:127.0.0.1:5760``). With ``--key-file`` it signs what it
sends and refuses what arrives unsigned, signed with another key or replayed (MAVLink 2
signing, as the bridge's ``[signing]`` with ``required = true``), and prints those counts.

``landair fcs signing-key FILE`` writes a new random signing key (64 hex digits, mode 0600),
never over an existing file. ``landair fcs install-key --url URL --key-file FILE`` gives the
autopilot that key with SETUP_SIGNING (in plain text: over a wire, USB, only) and checks that
its next heartbeat is signed with it; an autopilot that has a key already takes a new one
only signed with the current one (``--current-key-file``). The FCS bridge itself never sends
SETUP_SIGNING (docs/vehicle.md, "MAVLink 2 signing").
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import threading
import time

from landlib.mavlink_signing import (
    KEY_LENGTH_BYTES,
    SigningError,
    SigningGuard,
    read_key,
    signing_timestamp,
)
from schemas.vehicle import FlightSetpoint, FlightState
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import Heartbeat, MavlinkLink


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``fcs selftest``, ``fcs signing-key`` and ``fcs install-key``."""
    parser = subparsers.add_parser("fcs", help="flight controller (MAVLink) bench tools")
    commands = parser.add_subparsers(dest="fcs_command", required=True, metavar="COMMAND")
    selftest = commands.add_parser("selftest", help="arm, take off, fly a square, land")
    selftest.add_argument("--url", required=True, help="tcp:127.0.0.1:5760, udpout:127.0.0.1:14550")
    selftest.add_argument(
        "--system-id", type=int, default=1, help="the vehicle's MAVLink system id (SYSID_THISMAV)"
    )
    selftest.add_argument("--altitude", type=float, default=5.0, help="take-off height (m)")
    selftest.add_argument("--side", type=float, default=10.0, help="square side (m)")
    selftest.add_argument("--tolerance", type=float, default=0.5, help="arrival radius (m)")
    selftest.add_argument("--ready-timeout", type=float, default=120.0, help="(s)")
    selftest.add_argument("--leg-timeout", type=float, default=30.0, help="per phase (s)")
    selftest.add_argument(
        "--key-file", help="MAVLink 2 signing key (64 hex digits): sign, refuse unsigned frames"
    )
    selftest.add_argument("--link-id", type=int, default=1, help="signing link id (0..255)")
    selftest.set_defaults(handler=run_selftest)
    key = commands.add_parser("signing-key", help="write a new random MAVLink 2 signing key")
    key.add_argument("file", help="where to write it (must not exist)")
    key.set_defaults(handler=run_signing_key)
    install = commands.add_parser(
        "install-key", help="give the autopilot a signing key (SETUP_SIGNING; over USB only)"
    )
    install.add_argument("--url", required=True, help="/dev/ttyACM0, tcp:127.0.0.1:5760")
    install.add_argument("--key-file", required=True, help="the new key (64 hex digits)")
    install.add_argument("--current-key-file", help="the autopilot's current key, when it has one")
    install.add_argument("--system-id", type=int, default=1, help="SYSID_THISMAV")
    install.add_argument("--timeout", type=float, default=10.0, help="(s)")
    install.set_defaults(handler=run_install_key)


def run_signing_key(arguments: argparse.Namespace) -> int:
    """Exit 0 written, 2 when the file exists or cannot be created."""
    try:
        # O_EXCL: never over a key in use; 0600: only its owner reads it.
        descriptor = os.open(arguments.file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as error:
        print(f"fcs signing-key: cannot create {arguments.file}: {error.strerror}")
        return 2
    with os.fdopen(descriptor, "w", encoding="ascii") as file:
        file.write(secrets.token_hex(KEY_LENGTH_BYTES) + "\n")
    print(f"fcs signing-key: wrote {arguments.file}")
    return 0


class _Ticker:
    """Runs the bridge's ``tick`` (heartbeat, telemetry requests, setpoints) at 20 Hz."""

    def __init__(self, bridge: FcsBridge) -> None:
        self._bridge = bridge
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="fcs-selftest", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._bridge.tick(time.monotonic())
            self._stop.wait(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def _distance(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return math.dist(a, b)


def fly_selftest(bridge: FcsBridge, arguments: argparse.Namespace) -> list[str]:
    """The phases; returns the failures (empty when everything passed)."""
    started = time.monotonic()
    phase_started = started

    def phase(name: str, is_ok: bool) -> bool:
        nonlocal phase_started
        now = time.monotonic()
        print(
            f"{now - started:6.2f} s  {name}: {'ok' if is_ok else 'FAILED'}"
            f" ({now - phase_started:.2f} s)"
        )
        phase_started = now
        return is_ok

    def now_state() -> FlightState:
        return bridge.flight_state(time.monotonic())

    if not phase("connect", bridge.wait_for(lambda: bridge.is_connected(time.monotonic()), 10.0)):
        return ["no HEARTBEAT from the autopilot"]
    print(
        f"          waiting until the autopilot can arm (pre-arm checks, EKF position;"
        f" ArduPilot SITL needs about 40 s after boot), up to {arguments.ready_timeout:.0f} s"
    )
    if not phase("ready to arm", bridge.wait_until_ready(arguments.ready_timeout)):
        return [f"not ready to arm: {bridge.status_texts[-3:]}"]
    if not phase("GUIDED", bridge.set_mode("GUIDED")):
        return [f"GUIDED refused: {bridge.last_command_detail}"]
    if not phase("arm", bridge.arm(timeout_s=30.0)):
        return [f"arming refused: {bridge.last_command_detail} {bridge.status_texts[-3:]}"]
    origin = now_state().position_m
    if not phase("take-off command", bridge.takeoff(arguments.altitude)):
        return [f"take-off refused: {bridge.last_command_detail}"]
    altitude_target = origin[2] + arguments.altitude
    climbed = bridge.wait_for(
        lambda: now_state().position_m[2] >= altitude_target - 0.3, arguments.leg_timeout
    )
    if not phase(f"climb to {arguments.altitude:.1f} m", climbed):
        return [f"did not reach take-off height: at {now_state().position_m[2]:.2f} m"]
    side = arguments.side
    corners = [(side, 0.0), (side, side), (0.0, side), (0.0, 0.0)]
    failures = []
    for east, north in corners:
        target = (origin[0] + east, origin[1] + north, altitude_target)

        def arrived(target: tuple[float, float, float] = target) -> bool:
            now = time.monotonic()
            bridge.set_setpoint(FlightSetpoint(stamp_s=now, position_m=target), now)
            return _distance(now_state().position_m, target) <= arguments.tolerance

        reached = bridge.wait_for(arrived, arguments.leg_timeout)
        error = _distance(now_state().position_m, target)
        if not phase(
            f"fly to ({target[0]:.1f}, {target[1]:.1f}, {target[2]:.1f}) m, error {error:.2f} m",
            reached,
        ):
            failures.append(f"setpoint {target} not reached: {error:.2f} m off")
            break
    if not phase("land command", bridge.land()):
        failures.append(f"land refused: {bridge.last_command_detail}")
        return failures
    landed = bridge.wait_for(
        lambda: now_state().landed_state == "on_ground" or not now_state().is_armed,
        arguments.leg_timeout,
    )
    if not phase("touch-down", landed):
        failures.append("did not land")
        return failures
    disarmed = not now_state().is_armed or bridge.disarm()
    if not phase("disarm", disarmed):
        failures.append(f"disarm refused: {bridge.last_command_detail}")
    print(f"{time.monotonic() - started:6.2f} s  total")
    return failures


def _wait_for_heartbeat(link: MavlinkLink, deadline_s: float) -> bool:
    """True once the autopilot's heartbeat arrives (and passes the link's signing) before
    ``deadline_s`` (monotonic s)."""
    while (left_s := deadline_s - time.monotonic()) > 0:
        if isinstance(link.receive(min(left_s, 0.5)), Heartbeat):
            return True
    return False


def _open_link(
    command: str, arguments: argparse.Namespace, signing: SigningGuard | None
) -> MavlinkLink | None:
    """The link to ``arguments.url`` for ``fcs COMMAND``; None (said) when it cannot open."""
    try:
        return MavlinkLink(arguments.url, arguments.system_id, signing=signing)
    except Exception as error:  # pymavlink raises OSError, ValueError, SerialException ...
        print(f"fcs {command}: cannot open {arguments.url}: {error}")
        return None


def run_install_key(arguments: argparse.Namespace) -> int:
    """Exit 0 installed and checked, 1 no heartbeat or none signed with the new key, 2 a bad
    system id, key file or URL."""
    if not 1 <= arguments.system_id <= 255:
        print(f"fcs install-key: --system-id must be 1..255, got {arguments.system_id}")
        return 2
    try:
        key = read_key(arguments.key_file)
        current = None
        if arguments.current_key_file is not None:
            current = SigningGuard(read_key(arguments.current_key_file))
    except SigningError as error:
        print(f"fcs install-key: {error}")
        return 2
    link = _open_link("install-key", arguments, current)
    if link is None:
        return 2
    deadline_s = time.monotonic() + arguments.timeout
    try:
        if not _wait_for_heartbeat(link, deadline_s):
            print("fcs install-key: no HEARTBEAT from the autopilot")
            return 1
        print("fcs install-key: sending SETUP_SIGNING (the key in plain text: a wire only)")
        link.send_setup_signing(key, signing_timestamp(time.time()))
        # From now on only frames signed with the new key pass: the next heartbeat proves it.
        link.use_signing(SigningGuard(key))
        if not _wait_for_heartbeat(link, deadline_s):
            print(
                "fcs install-key: FAIL: no heartbeat signed with the new key (an autopilot"
                " with a key takes a new one only signed with it: --current-key-file)"
            )
            return 1
    finally:
        link.close()
    print("fcs install-key: installed, the autopilot signs with the new key")
    return 0


def run_selftest(arguments: argparse.Namespace) -> int:
    """Exit 0 when every phase passed, 1 when one failed, 2 when the URL cannot be opened, the
    system or link id is not one, or the signing key is bad."""
    if not 1 <= arguments.system_id <= 255:
        print(f"fcs selftest: --system-id must be 1..255, got {arguments.system_id}")
        return 2
    if not 0 <= arguments.link_id <= 255:
        print(f"fcs selftest: --link-id must be 0..255, got {arguments.link_id}")
        return 2
    signing = None
    if arguments.key_file is not None:
        try:
            signing = SigningGuard(read_key(arguments.key_file), link_id=arguments.link_id)
        except SigningError as error:
            print(f"fcs selftest: {error}")
            return 2
    link = _open_link("selftest", arguments, signing)
    if link is None:
        return 2
    bridge = FcsBridge(link, FcsBridgeSettings(), log=lambda text: print(f"          {text}"))
    bridge.start()
    ticker = _Ticker(bridge)
    try:
        failures = fly_selftest(bridge, arguments)
    finally:
        ticker.close()
        bridge.close()
        link.close()
    print(
        f"counters: {bridge.counters}, messages unused {link.unused_messages},"
        f" from other systems {link.foreign_messages}, parse failures {link.parse_failures}"
    )
    if signing is not None:
        print(f"signing: {link.signing_counters}")
    for failure in failures:
        print(f"FAIL: {failure}")
    print("fcs selftest: " + ("PASS" if not failures else "FAIL"))
    return 0 if not failures else 1
