"""Regenerate prospect_flow/messages/*_pb2.py(i) from the .proto sources.

Usage: python scripts/gen_messages.py [--out DIR]

The Foxglove schemas are taken from the installed foxglove-schemas-protobuf package (as a
descriptor set), so no .proto file outside this repository is needed. The generated imports of
`foxglove` are rewritten to `foxglove_schemas_protobuf`, the package that ships them.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

MESSAGES = Path(__file__).resolve().parent.parent / "prospect_flow" / "messages"


def foxglove_descriptor_set() -> bytes:
    import importlib
    import pkgutil

    import foxglove_schemas_protobuf
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    for info in sorted(pkgutil.iter_modules(foxglove_schemas_protobuf.__path__), key=lambda m: m.name):
        if info.name.endswith("_pb2"):
            add(importlib.import_module(f"foxglove_schemas_protobuf.{info.name}").DESCRIPTOR)
    return fds.SerializeToString()


def generate(out: Path) -> list[Path]:
    from grpc_tools import protoc

    out.mkdir(parents=True, exist_ok=True)
    protos = sorted(p.name for p in MESSAGES.glob("*.proto"))
    with tempfile.TemporaryDirectory() as tmp:
        deps = Path(tmp) / "foxglove.binpb"
        deps.write_bytes(foxglove_descriptor_set())
        args = [
            "protoc",
            f"--proto_path={MESSAGES}",
            f"--descriptor_set_in={deps}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            *protos,
        ]
        if protoc.main(args) != 0:
            raise SystemExit(f"protoc failed on {protos}")
    written = []
    for proto in protos:
        stem = proto.removesuffix(".proto")
        for suffix in ("_pb2.py", "_pb2.pyi"):
            path = out / f"{stem}{suffix}"
            text = path.read_text()
            text = re.sub(r"^from foxglove import ", "from foxglove_schemas_protobuf import ", text, flags=re.M)
            path.write_text(text)
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MESSAGES)
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
