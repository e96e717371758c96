"""The README's picture and API table are generated from the declared interfaces."""

from __future__ import annotations

from pathlib import Path

from schemas import interfaces, topics
from schemas.export import render_readme

ROOT = Path(__file__).resolve().parents[2]


def test_readme_generated_parts_match_the_declarations() -> None:
    readme = (ROOT / "README.md").read_text()
    assert render_readme(readme) == readme, "README drifted: run python -m schemas.export"


def test_the_api_table_names_every_registered_key_and_who_uses_it() -> None:
    table = interfaces.api_table()
    for name, entry in topics.registry().items():
        short = entry.key_template.removeprefix("landair/{vehicle_id}/")
        assert f"| `{short}` |" in table, f"{name} ({short}) is missing from the API table"


def test_every_declared_key_is_registered_and_every_consumed_topic_has_a_producer() -> None:
    registered = set(topics.registry().values())
    produced = {t for i in interfaces.INTERFACES.values() for t in i.publishes}
    served = {q for i in interfaces.INTERFACES.values() for q in i.serves}
    for name, interface in interfaces.INTERFACES.items():
        for entry in (
            *interface.publishes,
            *interface.subscribes,
            *interface.serves,
            *interface.queries,
        ):
            assert entry in registered, f"{name} declares an unregistered key"
        for topic in interface.subscribes:
            assert topic in produced, f"{name} subscribes {topic.key_template}: nobody sends it"
        for query in interface.queries:
            assert query in served, f"{name} queries {query.key_template}: nobody serves it"


def test_the_diagram_draws_the_decision_to_trajectory_query() -> None:
    assert 'decision -. "trajectory/generate ?>" .-> trajectory' in interfaces.diagram()
