"""Start and stop a profile of the stack, and tell which services are alive.

``deploy/up PROFILE`` starts the zenoh router and the profile's services (``deploy/stack.toml``)
in the background, with pid and log files under ``run/PROFILE/``; it waits until every
service's liveliness token is up, and if one does not come up in time it prints that
service's last log lines, stops what this call started (never what was already running)
and exits non-zero. A second ``up`` starts only what is not already running. Once all are
alive it starts the supervisor (``runtime.supervisor``, pid and log file ``supervisor`` in the
same folder) unless one runs already. ``deploy/down`` stops the supervisor first (so it
restarts nothing), then sends SIGTERM, then SIGKILL after a grace period, services first and
the router last. ``deploy/systemd PROFILE --out DIR`` writes the profile's systemd units
instead (``runtime.systemd``), for the vehicle, where systemd supervises.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated

import msgspec
import zenoh

from runtime.bus import open_session
from runtime.config import BusConfig, ConfigError, Settings, build_config, read_toml
from schemas import topics

ROOT = Path(__file__).resolve().parent.parent
SUPERVISOR = "supervisor"
"""The supervisor's name in the run directory (``supervisor.pid``, ``supervisor.log``)."""
SUPERVISOR_MODULE = "runtime.supervisor"
RECORDER = "recorder"
"""The recorder's name in the run directory: ``landair record`` of the running profile."""
RECORDER_MODULE = "landair.cli"
RECORDER_START_S = 10.0
"""How long (s) ``up`` waits for the recorder to say it records before giving up."""


class ServiceEntry(Settings, frozen=True, kw_only=True):
    """One service of the stack: the module that runs it, its human description, and how
    readily it yields the processor."""

    module: Annotated[str, msgspec.Meta(pattern=r"^[a-z_][a-z0-9_.]*$")]
    description: str = ""
    nice: Annotated[int, msgspec.Meta(ge=0, le=19)] = 0
    """The process's niceness (``nice(1)``; systemd's ``Nice=``): above 0 for services whose
    work comes in bursts without a deadline (a plan, a page), so that on a busy processor the
    loops with deadlines (the simulator, the bridges, control) run first. Only raised, never
    lowered: that needs no privilege."""


class Profile(Settings, frozen=True, kw_only=True):
    """A way to run the stack: which services on which machine, with which config folder."""

    machine: str
    services: list[str]
    config_dir: str
    vehicle_id: str = "car1"
    endpoint: str = "tcp/127.0.0.1:7447"
    description: str = ""
    record: bool = False
    """Record every topic while the profile runs (``landair record``, started by ``up`` after
    the supervisor, stopped first by ``down``) to ``RUN_DIR/recordings/PROFILE-TIME.mcap``."""


Seconds = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]


class Supervision(Settings, frozen=True, kw_only=True):
    """How the supervisor (``runtime.supervisor``) judges and restarts services (s)."""

    heartbeat_timeout_s: Seconds = 3.0
    """A live process whose status heartbeat (2 Hz) is missing this long is frozen."""
    startup_timeout_s: Seconds = 60.0
    """A restarted process that sends no first heartbeat in this time is frozen."""
    restart_initial_s: Seconds = 0.5
    """The delay before the first restart; each further restart doubles it..."""
    restart_max_s: Seconds = 30.0
    """...up to this."""
    stable_s: Seconds = 60.0
    """A service that ran this long since its last start is restarted after the initial delay
    again."""
    check_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.2
    """How often processes and heartbeats are checked."""


class Stack(Settings, frozen=True, kw_only=True):
    """``deploy/stack.toml``: the services, the profiles and the supervision."""

    services: dict[str, ServiceEntry]
    profiles: dict[str, Profile]
    supervision: Supervision = Supervision()


def load_stack(path: Path) -> Stack:
    """Read and check the stack manifest: every profile names known services only."""
    stack = build_config(Stack, read_toml(path))
    for name, profile in stack.profiles.items():
        unknown = [service for service in profile.services if service not in stack.services]
        if unknown:
            raise ConfigError(f"profile {name!r} names unknown services {unknown}")
        if "router" not in profile.services:
            raise ConfigError(f"profile {name!r} has no router")
    return stack


def _pid_alive(pid: int, module: str) -> bool:
    """True when process ``pid`` exists and is still running ``module`` (not a reused pid)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as handle:
            command_line = handle.read().split(b"\0")
        with open(f"/proc/{pid}/stat", "rb") as handle:
            is_zombie = handle.read().rsplit(b")", 1)[1].split()[0] == b"Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return not is_zombie and module.encode() in command_line


class Deployment:
    """One profile of one stack, with its run directory of pid and log files."""

    def __init__(
        self,
        stack: Stack,
        profile_name: str,
        run_dir: Path,
        endpoint: str | None,
        stack_path: Path = ROOT / "deploy" / "stack.toml",
        overlay_dir: Path | None = None,
        record: bool = False,
    ):
        """``overlay_dir``: a folder of ``SERVICE.toml`` files laid over the profile's (a
        site's own values: ``landair sil`` writes one pointing at a separate simulator);
        ``record``: record every topic even if the profile does not say so."""
        if profile_name not in stack.profiles:
            raise ConfigError(f"unknown profile {profile_name!r}; known: {sorted(stack.profiles)}")
        self.stack = stack
        self.profile_name = profile_name
        self.profile = stack.profiles[profile_name]
        self.run_dir = run_dir
        self.endpoint = endpoint or self.profile.endpoint
        self.stack_path = stack_path
        """The manifest ``stack`` was read from (the supervisor reads it again)."""
        self.overlay_dir = overlay_dir
        self.is_recording = self.profile.record or record
        if overlay_dir is not None and not overlay_dir.is_dir():
            raise ConfigError(f"overlay {overlay_dir} is not a folder")

    def _pid_file(self, service: str) -> Path:
        return self.run_dir / f"{service}.pid"

    def log_file(self, service: str) -> Path:
        """Where ``service`` writes its log."""
        return self.run_dir / f"{service}.log"

    def pid_file_pid(self, service: str) -> int | None:
        """The pid in ``service``'s pid file (running or not), None without one."""
        try:
            return int(self._pid_file(service).read_text().strip())
        except (FileNotFoundError, ValueError):
            return None

    def running_pid(self, service: str) -> int | None:
        """The pid of ``service`` if it is running from this run directory, else None."""
        pid = self.pid_file_pid(service)
        modules = {SUPERVISOR: SUPERVISOR_MODULE, RECORDER: RECORDER_MODULE}
        module = modules.get(service) or self.stack.services[service].module
        return pid if pid is not None and _pid_alive(pid, module) else None

    def command(self, service: str, python: str = sys.executable) -> list[str]:
        """The command line that runs ``service`` of this profile with ``python``."""
        module = self.stack.services[service].module
        command = [python, "-m", module]
        folders = [ROOT / self.profile.config_dir]
        if self.overlay_dir is not None:
            folders.append(self.overlay_dir)
        for folder in folders:
            config_file = folder / f"{service}.toml"
            if config_file.exists():
                command += ["--config", str(config_file)]
        command += ["--set", f"vehicle_id={self.profile.vehicle_id!r}"]
        if service == "router":
            command += ["--set", f"bus.listen=[{self.endpoint!r}]"]
        else:
            command += ["--set", f"bus.connect=[{self.endpoint!r}]"]
        return command

    def _supervisor_command(self) -> list[str]:
        return [
            sys.executable,
            "-m",
            SUPERVISOR_MODULE,
            self.profile_name,
            "--stack",
            str(self.stack_path),
            "--run-dir",
            str(self.run_dir),
            "--endpoint",
            self.endpoint,
            *(["--overlay", str(self.overlay_dir)] if self.overlay_dir is not None else []),
        ]

    def spawn(self, service: str, command: Sequence[str]) -> subprocess.Popen[bytes]:
        """Start ``command`` as ``service`` in its own session, at the service's niceness
        (``ServiceEntry.nice``): log and pid file."""
        log_path = self.log_file(service)
        entry = self.stack.services.get(service)
        # nice(1) execs the command: the pid is the service's, and it runs niced from its
        # first instruction (os.setpriority after the start would race its threads).
        niced = ["nice", "-n", str(entry.nice)] if entry is not None and entry.nice else []
        with open(log_path, "ab") as log:
            process = subprocess.Popen(
                [*niced, *command],
                cwd=ROOT,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        self._pid_file(service).write_text(f"{process.pid}\n")
        return process

    def up(self, timeout_s: float, output: Iterable[str] | None = None) -> int:
        """Start what is not running and wait for every token; 0 when all are alive."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        started: dict[str, subprocess.Popen[bytes]] = {}
        for service in self.profile.services:
            if self.running_pid(service) is not None:
                print(f"{service}: already running (pid {self.running_pid(service)})")
                continue
            started[service] = self.spawn(service, self.command(service))
        missing = self.wait_alive(self.profile.services, timeout_s, started)
        if not missing:
            print(f"profile {self.profile_name}: {len(self.profile.services)} services alive")
            supervisor_pid = self.running_pid(SUPERVISOR)
            if supervisor_pid is not None:
                print(f"supervisor: already running (pid {supervisor_pid})")
                return self._start_recorder(started)
            started[SUPERVISOR] = self.spawn(SUPERVISOR, self._supervisor_command())
            missing = self.wait_alive([SUPERVISOR], timeout_s, started)
            if not missing:
                print(f"supervisor: pid {started[SUPERVISOR].pid}")
                return self._start_recorder(started)
        for service in missing:
            process = started.get(service)
            code = process.poll() if process is not None else None
            state = "not alive on the bus" if code is None else f"exited with code {code}"
            print(f"{service}: did not come up within {timeout_s:.0f} s ({state}); last log lines:")
            for line in self._tail(service, 20):
                print(f"  | {line}")
        self.stop_started(started)
        return 1

    def _start_recorder(self, started: dict[str, subprocess.Popen[bytes]]) -> int:
        """Start the recorder when the profile records and none runs; 0 once it records, 1
        (after stopping what this ``up`` started) when it does not within
        ``RECORDER_START_S``."""
        if not self.is_recording:
            return 0
        recorder_pid = self.running_pid(RECORDER)
        if recorder_pid is not None:
            print(f"recorder: already running (pid {recorder_pid})")
            return 0
        folder = self.run_dir / "recordings"
        folder.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        path = folder / f"{self.profile_name}-{stamp}.mcap"
        command = [
            sys.executable,
            "-m",
            RECORDER_MODULE,
            "record",
            "--out",
            str(path),
            "--endpoint",
            self.endpoint,
            "--vehicle-id",
            self.profile.vehicle_id,
        ]
        log = self.log_file(RECORDER)
        log.unlink(missing_ok=True)
        started[RECORDER] = process = self.spawn(RECORDER, command)
        deadline = time.monotonic() + RECORDER_START_S
        while time.monotonic() < deadline and process.poll() is None:
            if "recording" in log.read_text():
                print(f"recorder: pid {process.pid}, writing {path}")
                return 0
            time.sleep(0.05)
        print(f"recorder: not recording within {RECORDER_START_S:.0f} s; last log lines:")
        for line in self._tail(RECORDER, 20):
            print(f"  | {line}")
        self.stop_started(started)
        return 1

    def stop_started(
        self, started: Mapping[str, subprocess.Popen[bytes]], grace_s: float = 3.0
    ) -> None:
        """Stop the processes this call started, by their handles (never a pid file's pid, which
        may be another ``up``'s): SIGTERM, SIGKILL after ``grace_s``; router last."""
        groups = [[s for s in started if s != "router"], [s for s in started if s == "router"]]
        for group in groups:
            for service in group:
                if started[service].poll() is None:
                    started[service].terminate()
            deadline = time.monotonic() + grace_s
            for service in group:
                process = started[service]
                try:
                    process.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    print(f"{service}: did not stop within {grace_s} s, killing pid {process.pid}")
                    process.kill()
                    process.wait()
                if self.pid_file_pid(service) == process.pid:
                    self._pid_file(service).unlink()

    def _tail(self, service: str, count: int) -> list[str]:
        try:
            return self.log_file(service).read_text(errors="replace").splitlines()[-count:]
        except FileNotFoundError:
            return ["(no log file)"]

    def wait_alive(
        self,
        services: Sequence[str],
        timeout_s: float,
        started: Mapping[str, subprocess.Popen[bytes]],
    ) -> list[str]:
        """Wait until every one of ``services`` has its token; return those that did not.

        A service whose process exits fails at once rather than at the timeout. ``started``
        holds the processes this call started: they are watched directly, since a process
        just forked shows its parent's command line for a moment.
        """

        def has_exited(service: str) -> bool:
            if service in started:
                return started[service].poll() is not None
            return self.running_pid(service) is None

        deadline = time.monotonic() + timeout_s
        session: zenoh.Session | None = None
        try:
            while True:
                exited = [s for s in services if has_exited(s)]
                if exited:
                    return exited
                if session is None:
                    try:
                        session = open_session(self.client_bus(connect_timeout_s=1.0))
                    except ConnectionError:
                        session = None
                alive = live_services(session, self.profile.vehicle_id) if session else set()
                missing = [s for s in services if s not in alive]
                if not missing or time.monotonic() > deadline:
                    return missing
                time.sleep(0.1)
        finally:
            if session is not None:
                session.close()

    def client_bus(self, connect_timeout_s: float) -> BusConfig:
        """A client of this deployment's router."""
        return BusConfig(connect=(self.endpoint,), connect_timeout_s=connect_timeout_s)

    def stop(self, services: Iterable[str], grace_s: float = 3.0) -> None:
        """SIGTERM ``services``, SIGKILL those still running after ``grace_s``; router last."""
        services = list(services)
        groups = [[s for s in services if s != "router"], [s for s in services if s == "router"]]
        for group in groups:
            pids = {s: self.running_pid(s) for s in group}
            for pid in pids.values():
                if pid is not None:
                    os.kill(pid, signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            while time.monotonic() < deadline and any(self.running_pid(s) for s in group):
                time.sleep(0.05)
            for service in group:
                pid = self.running_pid(service)
                if pid is not None:
                    print(f"{service}: did not stop within {grace_s} s, killing pid {pid}")
                    os.kill(pid, signal.SIGKILL)
                self._pid_file(service).unlink(missing_ok=True)

    def down(self) -> int:
        """Stop the recorder (its file is finished while the bus still runs), the supervisor,
        then every service of the profile."""
        self.stop([RECORDER])
        self.stop([SUPERVISOR])
        self.stop(self.profile.services)
        print(f"profile {self.profile_name}: stopped")
        return 0


def live_services(session: zenoh.Session, vehicle_id: str, timeout_s: float = 1.0) -> set[str]:
    """The services whose liveliness token is up for ``vehicle_id``."""
    prefix = topics.health_key(vehicle_id, "")
    alive = set()
    for reply in session.liveliness().get(topics.health_key(vehicle_id, "*"), timeout=timeout_s):
        if reply.ok is not None:
            alive.add(str(reply.ok.key_expr)[len(prefix) :])
    return alive


def add_deployment_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments that name a deployment: profile, ``--stack``, ``--run-dir``,
    ``--endpoint`` (shared by ``deploy`` and the supervisor it starts)."""
    parser.add_argument("profile")
    parser.add_argument("--stack", default=str(ROOT / "deploy" / "stack.toml"))
    parser.add_argument("--run-dir", help="pid and log files (default run/PROFILE)")
    parser.add_argument("--endpoint", help="router endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument(
        "--overlay", help="a folder of SERVICE.toml files laid over the profile's configs"
    )


def deployment_from(arguments: argparse.Namespace) -> tuple[Stack, Deployment]:
    """The stack and the deployment those arguments name; ``ConfigError`` if they are bad."""
    stack = load_stack(Path(arguments.stack))
    run_dir = Path(arguments.run_dir or ROOT / "run" / arguments.profile)
    overlay = Path(arguments.overlay).resolve() if arguments.overlay else None
    deployment = Deployment(
        stack,
        arguments.profile,
        run_dir,
        arguments.endpoint,
        Path(arguments.stack),
        overlay,
        record=getattr(arguments, "record", False),
    )
    return stack, deployment


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m runtime.deploy up|down|systemd PROFILE [--endpoint E] [--run-dir D]
    [--out DIR] [--python P]``."""
    parser = argparse.ArgumentParser(prog="deploy", description=__doc__)
    parser.add_argument("action", choices=["up", "down", "systemd"])
    add_deployment_arguments(parser)
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for tokens")
    parser.add_argument(
        "--record",
        action="store_true",
        help="up: record every topic (as a profile's record); systemd: with a recorder unit",
    )
    parser.add_argument("--out", help="systemd: the folder to write the unit files into")
    parser.add_argument(
        "--python",
        default=str(ROOT / ".venv" / "bin" / "python"),
        help="systemd: the interpreter the units run (default the project's venv)",
    )
    arguments = parser.parse_args(argv)
    try:
        _, deployment = deployment_from(arguments)
    except ConfigError as error:
        print(f"deploy: {error}", file=sys.stderr)
        return 2
    if arguments.action == "up":
        return deployment.up(arguments.timeout)
    if arguments.action == "systemd":
        # Imported here: up and down do not need it, and it imports this module.
        from runtime.systemd import describe, write_units

        if arguments.out is None:
            print("deploy: systemd needs --out DIR", file=sys.stderr)
            return 2
        print(describe(write_units(deployment, Path(arguments.out), arguments.python)))
        return 0
    return deployment.down()


if __name__ == "__main__":
    raise SystemExit(main())
