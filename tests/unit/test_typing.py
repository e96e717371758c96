"""Types that check: mypy sees messages and configs as what they are, and every message and
config struct is frozen, keyword-only and strict at run time."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import msgspec
from mypy import api

import landlib
import runtime
import schemas
import services
from runtime.config import Settings
from schemas.base import Message
from schemas.vehicle_description import Description

MISTAKES = Path(__file__).resolve().parents[1] / "typing" / "mistakes.py"


def test_mypy_rejects_each_deliberate_mistake_and_nothing_else() -> None:
    expected = {
        number: code
        for number, line in enumerate(MISTAKES.read_text().splitlines(), start=1)
        if (code := (re.search(r"# error: ([a-z-]+)$", line) or [None, None])[1])
    }
    stdout, _, _ = api.run([str(MISTAKES), "--no-incremental", "--show-error-codes"])
    reported: dict[int, set[str]] = {}
    for match in re.finditer(r"mistakes\.py:(\d+): error: .*\[([a-z-]+)\]", stdout):
        reported.setdefault(int(match[1]), set()).add(match[2])
    assert set(reported) == set(expected), stdout
    for number, code in expected.items():
        assert code in reported[number], f"line {number}: expected [{code}]\n{stdout}"


def _all_structs() -> list[type[msgspec.Struct]]:
    for package in (schemas, runtime, landlib, services):
        for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if not module.name.endswith("__main__"):
                importlib.import_module(module.name)
    found: list[type[msgspec.Struct]] = []
    pending: list[type[msgspec.Struct]] = [Message, Settings, Description]
    while pending:
        cls = pending.pop()
        found.append(cls)
        pending.extend(cls.__subclasses__())
    return found


def test_every_message_and_config_struct_is_frozen_keyword_only_and_strict() -> None:
    structs = _all_structs()
    assert len(structs) > 60
    for struct in structs:
        config = struct.__struct_config__
        assert config.frozen and config.forbid_unknown_fields, struct
        kinds = {parameter.kind for parameter in inspect.signature(struct).parameters.values()}
        assert kinds <= {inspect.Parameter.KEYWORD_ONLY}, f"{struct.__qualname__} is positional"
