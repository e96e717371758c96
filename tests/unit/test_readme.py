"""The README's picture and API table name every key of the registry."""

from __future__ import annotations

from pathlib import Path

from schemas import topics

ROOT = Path(__file__).resolve().parents[2]


def test_readme_names_every_registered_key() -> None:
    readme = (ROOT / "README.md").read_text()
    diagram = readme.split("```mermaid", 1)[1].split("```", 1)[0]
    prefix = "landair/{vehicle_id}/"
    for name, entry in topics.registry().items():
        short = entry.key_template.removeprefix(prefix)
        assert short in diagram, f"{name} ({short}) is missing from the README diagram"
        assert f"`{short}`" in readme, f"{name} ({short}) is missing from the README API table"
