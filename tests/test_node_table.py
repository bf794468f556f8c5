"""docs/nodes.md is generated from the installed nodes' Params settings, and kept equal to them."""

from pathlib import Path

import pytest

from prospect_flow.apps.node_table import node_table, params_of, unit_of
from prospect_flow.errors import ConfigError
from prospect_flow.runtime.config import Bound, Setting
from prospect_flow.runtime.node import load_node, node_names

DOC = Path(__file__).resolve().parents[1] / "docs" / "nodes.md"


def test_the_committed_node_table_is_the_generated_one():
    assert DOC.read_text() == node_table(), "regenerate: python -m prospect_flow.apps.node_table > docs/nodes.md"


def test_the_table_has_every_node_and_parameter():
    text = node_table()
    for name in node_names():
        assert f"\n## {name}\n" in text
        for p in params_of(load_node(name)):
            assert f"| `{p.key}` | {p.type} | `{p.default}` |" in text
    row = next(line for line in text.splitlines() if line.startswith("| `epsilon_m` |"))
    assert row.startswith("| `epsilon_m` | float | `0.005` | m | [0, 0.1] (the subsurface margin")


def test_every_node_says_what_it_does_and_every_parameter_what_it_is():
    for name in node_names():
        cls = load_node(name)
        assert cls.description, f"{name}: set its `description`"
        for p in params_of(cls):
            assert p.doc, f"{name}.{p.key}: declare it with runtime.config.setting(default, doc, ...)"


def test_units_come_from_the_setting_or_the_name():
    assert unit_of("timeout_s") == "s" and unit_of("integration_time_us") == "µs" and unit_of("voxel_m") == "m"
    assert unit_of("period_ms") == "ms" and unit_of("min_free_mb") == "MiB" and unit_of("captures") == ""
    assert unit_of("heartbeat_timeout", "heartbeats") == "heartbeats"


@pytest.mark.parametrize(("bound", "text"), [
    (Bound(0, 0.1), "[0, 0.1]"),
    (Bound(hi=0.5, positive=True), "(0, 0.5]"),
    (Bound(1e-3, 1.0, positive=True), "[0.001, 1]"),
    (Bound(1, 1000), "[1, 1000]"),
    (Bound(positive=True), "> 0"),
    (Bound(lo=0), ">= 0"),
    (Bound(hi=2.0), "<= 2"),
])
def test_a_bound_reads_as_an_interval(bound, text):
    assert bound.describe() == text


def test_a_setting_checks_its_choices_and_bound():
    Setting("d", choices=("a", "b")).check("k", "a")
    with pytest.raises(ConfigError, match=r"^k: expected 'a' or 'b', got 'c'$"):
        Setting("d", choices=("a", "b")).check("k", "c")
    with pytest.raises(ConfigError, match=r"^k: expected one of 'a', 'b', 'c', got 'd'$"):
        Setting("d", choices=("a", "b", "c")).check("k", "d")
    with pytest.raises(ConfigError, match=r"^k: must be at most 1"):
        Setting("d", bound=Bound(0, 1)).check("k", 2)
