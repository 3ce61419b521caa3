"""Shared fixtures: the FMUs every test module needs, built once per test session.

``pytest -m "not slow"`` is the fast tier (well under a minute); the default run (``.ci/run``)
runs everything, the end-to-end bench runs marked ``slow`` included.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import hil
from hil.fmi.build import build, ensure_fmu

#: Source folders of the test-only FMUs (a third-party-style platform, a pose-setpoint platform,
#: a platform that breaks on purpose, an oscillator with an analytic solution).
TEST_MODELS = hil.REPO_ROOT / "tests" / "fmu_models"


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> dict[str, Path]:
    """The test-only platform FMUs (FMI 2), built once: name -> .fmu path."""
    out = tmp_path_factory.mktemp("test_fmus")
    return {m: build(TEST_MODELS / m, out, 2) for m in ("thirdparty_platform", "pose_platform", "broken_platform")}


@pytest.fixture(scope="session")
def vehicle_fmu() -> Path:
    """Our vehicle FMU (FMI 2), built on demand."""
    return ensure_fmu("vehicle")


@pytest.fixture(scope="session")
def platform_fmu() -> Path:
    """Our Stewart-platform FMU (FMI 2), built on demand."""
    return ensure_fmu("stewart_platform")
