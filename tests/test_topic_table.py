"""docs/topics.md is generated from the catalogue and the nodes' declarations, and kept equal to them."""

from pathlib import Path

from prospect_flow import topics
from prospect_flow.apps.topic_table import topic_table

DOC = Path(__file__).resolve().parents[1] / "docs" / "topics.md"


def test_the_committed_topic_table_is_the_generated_one():
    assert DOC.read_text() == topic_table(), "regenerate: python -m prospect_flow.apps.topic_table > docs/topics.md"


def test_the_table_names_every_catalogued_key_with_its_publishers():
    text = topic_table()
    for t in topics.CATALOGUE:
        assert f"| `{t.key}` | `{t.schema}` |" in text
    row = next(line for line in text.splitlines() if line.startswith(f"| `{topics.PLAN.key}` |"))
    assert "| planner |" in row and "sequencer" in row
