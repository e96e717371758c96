"""Typed configuration: struct <- TOML file <- ``--set a.b=value`` overrides.

Every config is a frozen msgspec struct that rejects unknown keys, so a typo in a file or an
override is an error that names the key, never a silently ignored setting. Only entry points
call ``load_config``; logic receives the struct.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from schemas.vehicle_description import VehicleDescription


class Settings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every config struct: frozen, keyword-only, unknown keys rejected (subclasses
    repeat ``frozen=True, kw_only=True``, as ``schemas.base.Message`` explains)."""


Endpoint = Annotated[str, msgspec.Meta(pattern=r"^(tcp|udp|tls|quic)/[^\s]+:[0-9]{1,5}$")]


DEFAULT_EVENT_QUEUE_CAPACITY = 512
"""Over 5 s (zenoh's longest blocking put before it closes a link) at 100 events/s."""


class BusConfig(Settings, frozen=True, kw_only=True):
    """How a process reaches the bus.

    ``mode`` is "client" for services (they connect to the router) and "router" for the
    router process. Multicast scouting is always off, whatever ``zenoh_config_file`` says.
    """

    mode: Literal["client", "peer", "router"] = "client"
    connect: tuple[Endpoint, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[Endpoint, ...] = ()
    zenoh_config_file: str | None = None
    """A zenoh JSON5 file to start from (auth, TLS, ACL); endpoints and mode override it."""
    connect_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 10.0
    lease_s: Annotated[float, msgspec.Meta(ge=0.5, le=60.0)] = 2.0
    """How long the router waits for a silent peer before dropping it (and its tokens)."""
    event_queue_capacity: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = (
        DEFAULT_EVENT_QUEUE_CAPACITY
    )
    """Events (rate-0 topics) that may wait to be published before a publisher has to wait."""


class ServiceConfig(Settings, frozen=True, kw_only=True):
    """What every service has; each service's config struct subclasses this."""

    vehicle_id: Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_\-]{1,32}$")] = "car1"
    bus: BusConfig = msgspec.field(default_factory=BusConfig)
    status_rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=50.0)] = 2.0
    clock: Literal["monotonic", "simulation"] = "monotonic"
    """"simulation" follows the simulator's clock topic (faster than real time in tests)."""
    is_simulation: bool = False
    """True only in the sim profile: allows subscribing to simulation-only topics."""
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    vehicle_file: str | None = None
    """The vehicle description (TOML, ``schemas.vehicle_description``); None: the project's
    ``deploy/vehicle.toml``. Every service reads the same one."""


class ConfigError(ValueError):
    """A config file or override that cannot be applied; the message names the key."""


ConfigType = TypeVar("ConfigType", bound=msgspec.Struct)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b=value`` into its key path and value (a TOML value, else a plain string)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form key=value")
    key, raw = text.split("=", 1)
    path = key.strip().split(".")
    if not all(part.isidentifier() for part in path):
        raise ConfigError(f"override {text!r}: {key!r} is not a dotted key")
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw
    return path, value


def merge_overrides(document: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``a.b=value`` overrides to a nested mapping (returns a new one)."""
    merged = _deep_copy(document)
    for text in overrides:
        path, value = parse_override(text)
        node = merged
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {text!r}: {part!r} is not a table")
            node = child
        node[path[-1]] = value
    return merged


def _deep_merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    merged = _deep_copy(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = _deep_copy(value) if isinstance(value, Mapping) else value
    return merged


def _deep_copy(document: Mapping[str, Any]) -> dict[str, Any]:
    return {
        key: _deep_copy(value) if isinstance(value, Mapping) else value
        for key, value in document.items()
    }


def build_config(
    config_type: type[ConfigType], document: Mapping[str, Any], overrides: Iterable[str] = ()
) -> ConfigType:
    """Validate ``document`` plus ``overrides`` into ``config_type``; raise ``ConfigError``.

    Both are laid over the type's own defaults, so a partial table (``--set bus.lease_s=3``)
    changes one value and keeps the defaults beside it.
    """
    try:
        defaults: dict[str, Any] = msgspec.to_builtins(config_type())
    except TypeError:  # the type has required fields: no defaults to start from
        defaults = {}
    merged = merge_overrides(_deep_merge(defaults, document), overrides)
    try:
        return msgspec.convert(merged, type=config_type)
    except msgspec.ValidationError as error:
        raise ConfigError(f"invalid config: {error}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; raise ``ConfigError`` naming the file on any problem."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"config file {path} is not valid TOML: {error}") from None


def load_config(
    config_type: type[ConfigType],
    path: str | Path | Sequence[str | Path] | None,
    overrides: Iterable[str] = (),
) -> ConfigType:
    """The config of ``config_type`` from the TOML file at ``path`` (optional; several are
    laid over each other in order, a later file's values winning, tables merged) and
    overrides."""
    paths = [] if path is None else [path] if isinstance(path, (str, Path)) else list(path)
    document: dict[str, Any] = {}
    for each in paths:
        document = _deep_merge(document, read_toml(each))
    return build_config(config_type, document, overrides)


DEFAULT_VEHICLE_FILE = Path(__file__).resolve().parents[1] / "deploy" / "vehicle.toml"
"""The project's one vehicle description (design §11)."""


def load_vehicle(
    path: str | Path | None = None, overrides: Iterable[str] = ()
) -> VehicleDescription:
    """The vehicle description from ``path`` (default: ``deploy/vehicle.toml``).

    Every field is required, so a file that lacks one is an error that names it, like an
    unknown key or a value out of range.
    """
    return load_config(VehicleDescription, path or DEFAULT_VEHICLE_FILE, overrides)
