"""Regenerate the SAPIENT protobuf classes (``sapient_pb/``) from the vendored ``proto/`` files.

The documented command (needs the ``protos`` extra, ``grpcio-tools``, whose bundled protoc
matches the protobuf runtime's major version)::

    python -m services.interop.gen_protos          # rewrite services/interop/sapient_pb/
    python -m services.interop.gen_protos --check  # exit 1 if the checked-in code differs

protoc writes absolute imports (``from sapient_msg.bsi_flex_335_v2_0 import x_pb2``, the
.proto files' own package layout); they are rewritten to relative imports so the classes
live inside this package and no top-level ``sapient_msg`` package is installed (it would
clash with the PyPI distributions that use that name). Nothing else is edited: the
descriptors, and so the wire format and full message names, are protoc's.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO_DIR = HERE / "proto"
OUT_DIR = HERE / "sapient_pb"
_V2 = "bsi_flex_335_v2_0"


def _protos() -> list[Path]:
    return sorted(PROTO_DIR.glob("sapient_msg/**/*.proto"))


def _rewrite(text: str, depth: int) -> str:
    """protoc's absolute ``sapient_msg`` imports -> relative imports inside ``sapient_pb``."""
    up = "." * depth
    text = re.sub(rf"^from sapient_msg\.{_V2} import ", f"from {up if depth == 1 else up[:-1]} import ",
                  text, flags=re.MULTILINE)
    return re.sub(r"^from sapient_msg import ", f"from {up} import ", text, flags=re.MULTILINE)


def generate(out_dir: Path) -> dict[str, str]:
    """Run protoc on every vendored .proto; returns relative path -> rewritten module text."""
    import grpc_tools
    from grpc_tools import protoc  # the protos extra

    include = str(Path(grpc_tools.__file__).parent / "_proto")  # google/protobuf/*.proto
    with tempfile.TemporaryDirectory() as tmp:
        args = ["protoc", f"-I{PROTO_DIR}", f"-I{include}", f"--python_out={tmp}",
                *[str(p.relative_to(PROTO_DIR)) for p in _protos()]]
        if protoc.main(args) != 0:
            raise RuntimeError("protoc failed")
        files = {}
        for f in sorted(Path(tmp, "sapient_msg").rglob("*_pb2.py")):
            rel = f.relative_to(Path(tmp, "sapient_msg"))
            depth = len(rel.parts)  # 1: sapient_pb/x_pb2.py, 2: sapient_pb/v2/x_pb2.py
            files[str(rel)] = _rewrite(f.read_text(), depth)
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="compare with the checked-in code; exit 1 on a difference")
    args = p.parse_args(argv)
    files = generate(OUT_DIR)
    differ = [rel for rel, text in files.items()
              if not (OUT_DIR / rel).is_file() or (OUT_DIR / rel).read_text() != text]
    if args.check:
        for rel in differ:
            print(f"differs: sapient_pb/{rel}")
        return 1 if differ else 0
    for rel, text in files.items():
        (OUT_DIR / rel).parent.mkdir(parents=True, exist_ok=True)
        (OUT_DIR / rel).write_text(text)
    print(f"wrote {len(files)} modules to {OUT_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
