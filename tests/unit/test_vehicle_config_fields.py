"""No service config repeats the vehicle description (design §11), and every profile loads.

Every config struct of every service is walked, nested structs included (the simulator's
``SimulatorSettings`` and ``AutopilotSettings`` too), and no field may carry the name of a
field of ``VehicleDescription`` (its leaves: the numbers and the name) or of one of its
derived quantities. The names these quantities had in the configs before the vehicle
description existed are refused as well, so that one cannot come back under its old name.
Nothing is allow-listed: a tuning value that would collide must be renamed.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from collections.abc import Iterator
from pathlib import Path

import msgspec
import msgspec.inspect as types
import pytest

import services
from runtime.config import ServiceConfig, load_config, read_toml
from schemas.vehicle_description import VehicleDescription
from services.sim.copter import AutopilotSettings
from services.sim.simulation import SimulatorSettings

ROOT = Path(__file__).resolve().parents[2]

FORMER_NAMES = frozenset(
    {
        "vehicle_radius_m",  # perception's and the simulator's inflation: inflation_radius_m
        "speed_time_constant_s",  # control's motor lag: motor_time_constant_s
        "max_climb_rate_m_s",  # the simulator's: max_climb_speed_m_s
        "max_descent_rate_m_s",  # the simulator's: max_descent_speed_m_s
        "drag_coefficient_per_m",  # the simulator's: air_drag_area_m2 and mass_kg
        "hover_power_w",  # the simulator's: landlib.energy.hover_power_w of the vehicle
        "ground_power_w",  # the simulator's electronics: electronics_power_w
        "climb_speed_m_s",  # the autopilot's WPNAV_SPEED_UP: max_climb_speed_m_s
        "descent_speed_m_s",  # the autopilot's WPNAV_SPEED_DN: max_descent_speed_m_s
        "land_speed_m_s",  # the autopilot's LAND_SPEED: landing_speed_m_s
    }
)
"""Names vehicle quantities had in service configs before ``deploy/vehicle.toml``."""


def _structs(info: types.Type, seen: set[type]) -> Iterator[types.StructType]:
    """Every struct type reachable from ``info`` (fields, unions, containers), once each."""
    if isinstance(info, types.StructType):
        if info.cls in seen:
            return
        seen.add(info.cls)
        yield info
        for field in info.fields:
            yield from _structs(field.type, seen)
        return
    for attribute in ("types", "item_types"):
        for inner in getattr(info, attribute, ()):
            yield from _structs(inner, seen)
    for attribute in ("item_type", "key_type", "value_type"):
        inner = getattr(info, attribute, None)
        if isinstance(inner, types.Type):
            yield from _structs(inner, seen)


def _leaf_names(struct_type: type) -> set[str]:
    """Names of the fields of ``struct_type`` and its nested structs that hold values."""
    names: set[str] = set()
    for struct in _structs(types.type_info(struct_type), set()):
        names.update(
            field.name for field in struct.fields if not isinstance(field.type, types.StructType)
        )
    return names


def vehicle_names() -> frozenset[str]:
    """What no config may be called: the description's fields, derived values, former names."""
    derived = {
        name
        for name, member in inspect.getmembers(VehicleDescription)
        if isinstance(member, property)
    }
    return frozenset(_leaf_names(VehicleDescription) | derived | FORMER_NAMES)


def service_config_types() -> dict[str, list[type[ServiceConfig]]]:
    """The ServiceConfig subclasses of every service package module (``__main__`` aside),
    by module name."""
    found: dict[str, list[type[ServiceConfig]]] = {}
    for package in pkgutil.iter_modules(services.__path__, "services."):
        module_names = [package.name]
        if package.ispkg:
            module = importlib.import_module(package.name)
            module_names += [
                info.name
                for info in pkgutil.iter_modules(module.__path__, package.name + ".")
                if not info.name.endswith(".__main__")
            ]
        for name in module_names:
            module = importlib.import_module(name)
            for _, member in inspect.getmembers(module, inspect.isclass):
                if (
                    issubclass(member, ServiceConfig)
                    and member is not ServiceConfig
                    and member.__module__ == name
                ):
                    found.setdefault(name, []).append(member)
    return found


CONFIG_TYPES = service_config_types()


def test_every_service_has_a_config_that_is_walked() -> None:
    packages = {name.split(".")[1] for name in CONFIG_TYPES}
    with_main = {path.parent.name for path in (ROOT / "services").glob("*/__main__.py")}
    assert with_main <= packages, f"services without a config found: {with_main - packages}"
    assert "bridges" in packages  # the VCU and FCS bridges, started as modules


def test_the_vehicle_names_are_the_description_s_fields() -> None:
    names = vehicle_names()
    for name in ("mass_kg", "wheelbase_m", "max_speed_m_s", "max_steering_rad", "spin_up_s"):
        assert name in names
    assert {"inflation_radius_m", "min_turning_radius_m", "weight_n"} <= names
    # Sections are containers, not values: a config may have its own "air" or "ground".
    assert not {"body", "ground", "air", "energy"} & names


@pytest.mark.parametrize(
    "config_type",
    sorted(
        {config for configs in CONFIG_TYPES.values() for config in configs}
        | {SimulatorSettings, AutopilotSettings},
        key=lambda config: f"{config.__module__}.{config.__qualname__}",
    ),
    ids=lambda config: config.__qualname__,
)
def test_no_config_field_repeats_the_vehicle_description(config_type: type) -> None:
    forbidden = vehicle_names()
    repeats = sorted(
        f"{struct.cls.__qualname__}.{field.name}"
        for struct in _structs(types.type_info(config_type), set())
        for field in struct.fields
        if field.name in forbidden
    )
    assert repeats == [], (
        f"{config_type.__qualname__} repeats the vehicle description (deploy/vehicle.toml): "
        f"{repeats}; read it from context.vehicle, or rename a tuning value"
    )


def _profile_files() -> Iterator[tuple[Path, type[ServiceConfig]]]:
    stack = read_toml(ROOT / "deploy" / "stack.toml")
    for profile in stack["profiles"].values():
        for service in profile["services"]:
            path = ROOT / profile["config_dir"] / f"{service}.toml"
            module = stack["services"][service]["module"]
            if not path.exists() or not module.startswith("services."):
                continue
            configs = [
                config
                for name, found in CONFIG_TYPES.items()
                if name == module or name.startswith(module + ".")
                for config in found
            ]
            assert len(configs) == 1, f"{module}: config types {configs}"
            yield path, configs[0]


@pytest.mark.parametrize(
    ("path", "config_type"),
    list(_profile_files()),
    ids=lambda value: f"{value.parent.name}/{value.name}" if isinstance(value, Path) else "",
)
def test_every_profile_loads_without_a_removed_key(path: Path, config_type: type) -> None:
    config = load_config(config_type, path)
    assert isinstance(config, config_type)
    assert msgspec.to_builtins(config)
