"""The layers of DESIGN.md, checked on the import graph (every import statement, top level or inside
a function): apps -> nodes -> domain packages -> runtime/messages, and nothing the other way."""

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "prospect_flow"

DOMAIN = ("kinematics", "spectral", "planning", "sim", "drivers", "viz", "rig")


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "nodes":
        parts = ["prospect_flow", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in out if m.startswith("prospect_flow") or m.split(".")[0] == "nodes"}


def _sources(*dirs: Path) -> list[Path]:
    return sorted(p for d in dirs for p in d.rglob("*.py") if "_pb2" not in p.name)


def _violations(sources: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    bad = []
    for path in sources:
        for imported in sorted(_imports(path)):
            if any(imported == f or imported.startswith(f + ".") for f in forbidden):
                bad.append(f"{_module(path)} imports {imported}")
    return bad


def test_runtime_imports_nothing_of_the_domain():
    forbidden = tuple(f"prospect_flow.{p}" for p in (*DOMAIN, "apps", "nodes", "topics")) + ("nodes",)
    assert _violations(_sources(PACKAGE / "runtime"), forbidden) == []


def test_messages_import_only_errors():
    forbidden = tuple(f"prospect_flow.{p}" for p in (*DOMAIN, "apps", "nodes", "runtime", "topics"))
    assert _violations(_sources(PACKAGE / "messages"), forbidden) == []


@pytest.mark.parametrize("package", ["kinematics", "spectral", "planning"])
def test_algorithms_never_import_the_bus_drivers_or_viz(package):
    forbidden = ("prospect_flow.runtime.bus", "prospect_flow.drivers", "prospect_flow.viz", "prospect_flow.apps",
                 "prospect_flow.nodes", "prospect_flow.sim", "prospect_flow.rig")
    assert _violations(_sources(PACKAGE / package), forbidden) == []


def test_domain_never_imports_apps_or_nodes():
    dirs = [PACKAGE / p for p in DOMAIN]
    assert _violations(_sources(*dirs), ("prospect_flow.apps", "prospect_flow.nodes", "nodes")) == []


def test_nodes_never_import_apps():
    assert _violations(_sources(ROOT / "nodes"), ("prospect_flow.apps",)) == []


def test_the_layer_checker_sees_a_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from prospect_flow.kinematics.stewart import inverse_kinematics\n")
    assert _imports(bad) >= {"prospect_flow.kinematics.stewart"}


def test_every_package_is_installed_and_nodes_live_under_the_namespace():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = {_module(p) for p in PACKAGE.rglob("__init__.py")}
    assert found - listed == set(), "add these packages to pyproject.toml's packages list"
    assert config["package-dir"] == {"prospect_flow.nodes": "nodes"}
    assert "nodes" not in listed
    entry_points = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    assert all(v.startswith("prospect_flow.nodes.") for v in entry_points["prospect_flow.nodes"].values())
