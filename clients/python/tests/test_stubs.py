"""The checked-in stubs are exactly what generate.py makes from proto/ today."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

from conftest import module_from_file

ROOT = Path(__file__).resolve().parent.parent


def load_generator() -> ModuleType:
    return module_from_file("generate", ROOT / "generate.py")


def contents(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in directory.iterdir() if p.is_file()}


def test_the_checked_in_stubs_match_the_protos(tmp_path: Path) -> None:
    generator = load_generator()
    generator.generate(tmp_path)
    fresh, checked_in = contents(tmp_path), contents(generator.OUTPUT)

    assert sorted(checked_in) == sorted(fresh), "stub files differ: run generate.py"
    stale = [name for name in fresh if fresh[name] != checked_in[name]]
    assert not stale, f"stale stubs {stale}: run clients/python/generate.py"


def test_every_api_proto_has_stubs() -> None:
    generator = load_generator()
    names = {p.stem for p in generator.protos()}
    assert {"types", "learning", "domains", "priors", "runs", "sessions"} <= names
    stubs = contents(generator.OUTPUT)
    for name in names:
        assert {f"{name}_pb2.py", f"{name}_pb2.pyi", f"{name}_pb2_grpc.py"} <= stubs.keys()
