"""Help that teaches (issue #16): every option described, defaults shown, `prospect node --help` lists
the nodes and `prospect node NAME --help` that node's parameters with default, unit and bound."""

from __future__ import annotations

import argparse

import pytest

from prospect_flow.apps.cli import build_parser, main
from prospect_flow.runtime.node import load_node, node_names

PENDING: set[str] = set()
NO_DEFAULT_SHOWN = (None, False, [], argparse.SUPPRESS)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _actions(exclude=PENDING):
    parser = build_parser()
    yield "prospect", parser._actions
    for name, sp in _subparsers(parser).items():
        if name not in exclude:
            yield name, sp._actions


def test_every_option_of_every_command_is_described():
    missing = [f"{name} {a.option_strings[0] if a.option_strings else a.dest}"
               for name, actions in _actions() for a in actions
               if not isinstance(a, argparse._SubParsersAction) and not (a.help or "").strip()]
    assert not missing, f"options without help: {', '.join(missing)}"


def test_every_default_is_shown():
    hidden = [f"{name} {a.option_strings[0] if a.option_strings else a.dest} (default {a.default!r})"
              for name, actions in _actions() for a in actions
              if a.default not in NO_DEFAULT_SHOWN and "default" not in (a.help or "")]
    assert not hidden, f"defaults not in the help: {', '.join(hidden)}"
    text = _subparsers(build_parser())["replay"].format_help()
    assert "(default: 1.0)" in text and "(default: peer)" in text  # --rate, --mode


def _help(capsys, argv: list[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    out, err = capsys.readouterr()
    return stop.value.code or 0, out, err


def test_node_help_lists_every_node_with_its_description(capsys):
    code, out, _ = _help(capsys, ["node", "--help"])
    assert code == 0 and "--set KEY=VALUE" in out
    listed = out[out.index("\nnodes (prospect node NAME --help"):]
    for name in node_names():
        first_words = " ".join(load_node(name).description.split()[:3])
        assert f"\n  {name} " in listed and first_words in " ".join(listed.split()), name


def test_node_name_help_lists_its_parameters_with_default_unit_and_bound(capsys):
    code, out, err = _help(capsys, ["node", "annotator", "--help"])
    assert code == 0 and not err
    assert out.startswith("usage: prospect node")
    line = next(line for line in out.splitlines() if line.split()[:1] == ["epsilon_m"])
    assert line.split() == ["epsilon_m", "float", "0.005", "m", "[0,", "0.1]"]
    assert "cone depth" in out and "[nodes.annotator]" in out
    for key in ("na", "cloud_every", "point_bands"):
        assert f"\n  {key} " in out


def test_a_node_without_parameters_says_so(capsys):
    code, out, _ = _help(capsys, ["node", "arm", "--help"])
    assert code == 0 and "no parameters of its own" in out


def test_an_unknown_node_is_a_one_line_error(capsys):
    code, out, err = _help(capsys, ["node", "nosuch", "--help"])
    assert code == 2 and not out
    assert err.count("\n") == 1 and err.startswith("prospect: error: unknown node 'nosuch' (known: annotator, ")
    assert main(["node", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown node 'nosuch' (known: annotator, " in err
