"""Generate the JSON Schemas of every bus message and of the world file, and the README's
diagram and API table from the services' declared interfaces (``schemas.interfaces``).

``python -m schemas.export`` rewrites ``schemas/json/`` and the generated parts of
``README.md``; a test fails when the committed files drift from the code, so other-language
clients (and readers) can trust them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import msgspec

from schemas import interfaces, topics
from schemas.base import Message
from schemas.status import ErrorReply
from schemas.world import World

SCHEMA_DIR = Path(__file__).resolve().parent / "json"
README = Path(__file__).resolve().parents[1] / "README.md"
GENERATED = {
    "diagram": lambda: "```mermaid\n" + interfaces.diagram() + "\n```",
    "api-table": interfaces.api_table,
}
"""README parts between ``<!-- generated:NAME -->`` and ``<!-- end:NAME -->``."""


def render_readme(text: str) -> str:
    """``text`` (the README) with every generated part rewritten from the code."""
    for name, render in GENERATED.items():
        begin, end = f"<!-- generated:{name} -->", f"<!-- end:{name} -->"
        if begin not in text or end not in text:
            raise ValueError(f"README.md lacks the markers {begin} ... {end}")
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{begin}\n{render()}\n{end}{tail}"
    return text


def message_types() -> list[type[Message]]:
    """Every type that crosses the bus (from the registry), plus the world and error reply."""
    found: dict[str, type[Message]] = {"World": World, "ErrorReply": ErrorReply}
    for entry in topics.registry().values():
        if isinstance(entry, topics.Topic):
            found[entry.message_type.__name__] = entry.message_type
        else:
            found[entry.request_type.__name__] = entry.request_type
            found[entry.reply_type.__name__] = entry.reply_type
    found["ServiceStatus"] = topics.status_topic("any").message_type
    return [found[name] for name in sorted(found)]


def render_schemas() -> dict[str, str]:
    """File name -> JSON Schema text, one file per message type."""
    rendered = {}
    for message_type in message_types():
        schema = msgspec.json.schema(message_type)
        rendered[f"{message_type.__name__}.json"] = (
            json.dumps(schema, indent=2, sort_keys=True) + "\n"
        )
    return rendered


def main() -> int:
    """Write every schema file and remove stale ones."""
    SCHEMA_DIR.mkdir(exist_ok=True)
    rendered = render_schemas()
    for stale in SCHEMA_DIR.glob("*.json"):
        if stale.name not in rendered:
            stale.unlink()
    for name, text in rendered.items():
        (SCHEMA_DIR / name).write_text(text)
    README.write_text(render_readme(README.read_text()))
    print(f"wrote {len(rendered)} schemas to {SCHEMA_DIR} and {README.name}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
