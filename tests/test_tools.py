"""Every script in tools/ imports against the current package (a moved module breaks it here,
not in the hands of the next person who runs the benchmark)."""

import importlib.util
import sys
from pathlib import Path

import pytest

TOOLS = sorted((Path(__file__).resolve().parents[1] / "tools").glob("*.py"))


@pytest.mark.parametrize("path", TOOLS, ids=[p.stem for p in TOOLS])
def test_tool_imports_and_has_a_main(path, monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(path), "--help"])
    spec = importlib.util.spec_from_file_location(f"_tool_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)                  # imports only: main() runs under __main__
    assert callable(getattr(module, "main", None)), f"{path.name}: no main()"
