"""Physical constants are declared once (``hil/constants.py``): the FMUs' gravity parameter is
that constant, and no other module of ``hil/`` writes a gravity literal."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import hil
from hil.constants import G_MPS2
from hil.fmi.build import load_model_spec

HIL = Path(hil.__file__).resolve().parent
#: Every model folder of fmus/ whose variables.toml declares a gravity parameter.
MODELS = [p.parent for p in sorted((hil.REPO_ROOT / "fmus").glob("*/variables.toml"))]
GRAVITY_VALUES = (9.81, 9.80665)
GRAVITY_TEXT = re.compile(r"(?<![\w.])9\.8(?:1|0665)0*(?!\d)")


def test_gravity_is_the_conventions_value():
    """docs/conventions.md: f = a - g with f = (0, 0, -9.81) m/s^2 at rest."""
    assert G_MPS2 == 9.81


@pytest.mark.parametrize("model", MODELS, ids=lambda p: p.name)
def test_every_fmu_gravity_parameter_starts_at_the_constant(model):
    spec = load_model_spec(model)
    gravity = [v for v in spec.variables if v.name == "gravity_mps2"]
    assert len(gravity) == 1, f"{model.name}: expected one gravity_mps2 parameter"
    assert gravity[0].causality == "parameter" and gravity[0].unit == "m/s2"
    assert gravity[0].start == G_MPS2, f"{model.name}/variables.toml: gravity_mps2 start {gravity[0].start} != G_MPS2"


def test_the_fmu_models_read_gravity_from_their_parameter():
    """The C equations use the parameter, never a literal of their own."""
    hits = [f"{p.relative_to(hil.REPO_ROOT)}:{i + 1}" for p in sorted((hil.REPO_ROOT / "fmus").rglob("*.[ch]"))
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines()) if GRAVITY_TEXT.search(line)]
    assert not hits, f"gravity literal in C sources: {hits}"


def _gravity_literals(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    hits = [f"line {i + 1} (text)" for i, line in enumerate(text.splitlines()) if GRAVITY_TEXT.search(line)]
    hits += [f"line {n.lineno} (number {n.value!r})" for n in ast.walk(ast.parse(text))
             if isinstance(n, ast.Constant) and type(n.value) is float
             and any(abs(n.value - g) < 1e-12 for g in GRAVITY_VALUES)]
    return hits


def test_no_module_but_the_constants_module_writes_gravity():
    bad = {str(p.relative_to(HIL.parent)): h for p in sorted(HIL.rglob("*.py"))
           if p.name != "constants.py" or p.parent != HIL
           for h in [_gravity_literals(p)] if h}
    assert not bad, f"gravity literals outside hil/constants.py (use hil.constants.G_MPS2): {bad}"


def test_the_scan_sees_a_literal(tmp_path):
    """The scan itself: a literal in code (in any float spelling) and in a comment is found."""
    probe = tmp_path / "probe.py"
    probe.write_text("g = 9.810\nh = 981e-2  # at rest -9.81\nk = 9.812\n")
    assert sorted(_gravity_literals(probe)) == ["line 1 (number 9.81)", "line 1 (text)", "line 2 (number 9.81)",
                                                "line 2 (text)"]
