"""Lazy re-exports for package ``__init__`` modules (PEP 562): a name is imported from its module on
first use, so importing one light submodule (the geometry a scan document needs) does not import the
package's heavy ones (scipy, the scenes, the drivers)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def lazy_exports(package: str, exports: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` resolving ``exports`` (name -> module) for `package`."""

    def __getattr__(name: str) -> object:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module), name)

    return __getattr__
