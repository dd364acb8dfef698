"""Regenerates the gRPC stubs in src/action_priors/_proto/ from ../../proto.

Run from anywhere with grpcio-tools installed (it is in the ``test`` extra)::

    python clients/python/generate.py

Every ``proto/actionpriors/v1/*.proto`` becomes ``<name>_pb2.py``, a typing
stub ``<name>_pb2.pyi`` and ``<name>_pb2_grpc.py``, flattened into one package
with relative imports. ``tests/test_stubs.py`` fails when the checked-in files
differ from what this script writes.
"""

from __future__ import annotations

import re
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto"
PACKAGE_DIR = Path("actionpriors") / "v1"
OUTPUT = HERE / "src" / "action_priors" / "_proto"
INIT = '"""Generated gRPC stubs; regenerate with clients/python/generate.py."""\n'

# `from actionpriors.v1 import types_pb2 as ...` -> `from . import types_pb2 as ...`
_ABSOLUTE_IMPORT = re.compile(r"^from actionpriors\.v1 import ", re.MULTILINE)


def protos() -> list[Path]:
    """The API's proto files, relative to the proto root, in name order."""
    return sorted(p.relative_to(PROTO_ROOT) for p in (PROTO_ROOT / PACKAGE_DIR).glob("*.proto"))


def generate(output: Path) -> None:
    """Writes the stubs of every proto into ``output`` (replacing its contents)."""
    from grpc_tools import protoc  # imported here: only needed to regenerate

    well_known = Path(protoc.__file__).parent / "_proto"
    with tempfile.TemporaryDirectory() as scratch:
        args = [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{well_known}",
            f"--python_out={scratch}",
            f"--pyi_out={scratch}",
            f"--grpc_python_out={scratch}",
            *map(str, protos()),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError("protoc failed on " + " ".join(args[3:]))
        if output.exists():
            shutil.rmtree(output)
        output.mkdir(parents=True)
        (output / "__init__.py").write_text(INIT)
        for generated in sorted((Path(scratch) / PACKAGE_DIR).iterdir()):
            text = _ABSOLUTE_IMPORT.sub("from . import ", generated.read_text())
            (output / generated.name).write_text(text)


if __name__ == "__main__":
    generate(OUTPUT)
    print(f"wrote {len(list(OUTPUT.iterdir()))} files to {OUTPUT}", file=sys.stderr)
