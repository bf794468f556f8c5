"""The node table (docs/nodes.md, `prospect node --help`, `prospect node NAME --help`): every installed
node with its description and parameters (its Params fields: the `--set KEY=VALUE` keys, the scan
document's `[nodes.NAME]` table) with type, default, unit and bound, from the fields' `setting`.

Regenerate with `python -m prospect_flow.apps.node_table > docs/nodes.md` (a test holds the file equal).
"""

from __future__ import annotations

import dataclasses
import textwrap
import typing
from dataclasses import dataclass

from prospect_flow.runtime.config import setting_of
from prospect_flow.runtime.node import Node, load_node, node_names

# a name's suffix is its unit where a setting names none (the naming rule: units in names)
SUFFIX_UNITS = {"_m": "m", "_mm": "mm", "_nm": "nm", "_s": "s", "_ms": "ms", "_us": "µs", "_ns": "ns",
                "_rad": "rad", "_hz": "Hz", "_mb": "MiB"}
NO_PARAMS = "no parameters of its own: the scan document's rig sections configure it"


@dataclass(frozen=True, slots=True)
class Param:
    """One parameter of a node, as text."""

    key: str
    type: str
    default: str
    unit: str
    bound: str  # "[0, 0.1]", "'travel' | 'plan'" or ""
    why: str  # where the bound comes from
    doc: str


def unit_of(name: str, unit: str = "") -> str:
    """`unit`, or the one `name`'s suffix names (`epsilon_m`: m), or ""."""
    return unit or next((u for suffix, u in SUFFIX_UNITS.items() if name.endswith(suffix)), "")


def params_of(cls: type[Node]) -> list[Param]:
    """The parameters of node class `cls`, in declaration order."""
    hints = typing.get_type_hints(cls.Params)
    out = []
    for f in dataclasses.fields(cls.Params):
        s = setting_of(f)
        hint = hints[f.name]
        bound = s.bound if s is not None else None
        out.append(Param(
            key=f.name,
            type=hint.__name__ if isinstance(hint, type) else str(hint),
            default=_default(f),
            unit=unit_of(f.name, s.unit if s is not None else ""),
            bound=" | ".join(map(repr, s.choices)) if s is not None and s.choices
            else bound.describe() if bound is not None else "",
            why=bound.why if bound is not None else "",
            doc=s.doc if s is not None else "",
        ))
    return out


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return repr(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return repr(f.default_factory())
    return "(required)"


def node_list(width: int = 100) -> str:
    """Every installed node with its description, one per line (wrapped to `width`): `prospect node --help`."""
    names = node_names()
    indent = max(map(len, names), default=0) + 4
    lines = ["nodes (prospect node NAME --help: its parameters):"]
    for name in names:
        lines += textwrap.wrap(load_node(name).description or "-", width, initial_indent=f"  {name:<{indent - 2}}",
                               subsequent_indent=" " * indent)
    return "\n".join(lines)


def node_help(name: str, width: int = 100) -> str:
    """Node `name`'s description and parameters (key, type, default and unit, bound, then what it is):
    `prospect node NAME --help`. An unknown name is a ConfigError listing the known ones."""
    cls = load_node(name)
    lines = [*textwrap.wrap(f"{name}: {cls.description}" if cls.description else name, width), ""]
    params = params_of(cls)
    if not params:
        return "\n".join([*lines, NO_PARAMS])
    lines.append(f"parameters (--set KEY=VALUE, or [nodes.{name}] in the scan document):")
    rows = [("KEY", "TYPE", "DEFAULT", "BOUND")]
    rows += [(p.key, p.type, f"{p.default} {p.unit}" if p.unit else p.default, p.bound) for p in params]
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    docs = ["", *(p.doc for p in params)]
    for row, doc in zip(rows, docs, strict=True):
        lines.append("  " + "  ".join(f"{cell:<{w}}" for cell, w in zip(row, widths, strict=False)) + "  " + row[3])
        lines += textwrap.wrap(doc, width, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(line.rstrip() for line in lines)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def node_table() -> str:
    names = node_names()
    lines = [
        "# Nodes",
        "",
        "Generated from the installed nodes (the `prospect_flow.nodes` entry points) and their parameters by",
        "`python -m prospect_flow.apps.node_table > docs/nodes.md`; `prospect node NAME --help` prints the same.",
        "Set a parameter with `prospect node NAME --set KEY=VALUE`, `prospect replay --nodes NAME --set",
        "NAME.KEY=VALUE` or in the scan document's `[nodes.NAME]` table (which also takes `host`: where",
        "`prospect scan` starts the node). Units are the key's suffix (`_m`: metres, `_s`: seconds, `_us`:",
        "microseconds) unless the parameter names its own; a bound is an interval, `(` excluding its end.",
        "",
        "| node | what |",
        "|---|---|",
        *(f"| [{n}](#{n}) | {_cell(load_node(n).description)} |" for n in names),
    ]
    for name in names:
        cls = load_node(name)
        lines += ["", f"## {name}", "", cls.description, ""]
        params = params_of(cls)
        if not params:
            lines.append(NO_PARAMS[0].upper() + NO_PARAMS[1:] + ".")
            continue
        lines += ["| key | type | default | unit | bound | what |", "|---|---|---|---|---|---|"]
        for p in params:
            bound = f"{p.bound} ({p.why})" if p.why else p.bound
            lines.append(f"| `{p.key}` | {p.type} | `{p.default}` | {p.unit or '–'} | {_cell(bound) or '–'} | "
                         f"{_cell(p.doc)} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(node_table())
