"""Shared fixtures: the FMUs every test module needs, built once per test session.

``pytest -m "not slow"`` is the fast tier (under a minute); the default run (``.ci/run``) runs
everything, the end-to-end tests marked ``slow`` included (bench runs, worker and CLI processes,
C compiler runs, long drives).
"""

from __future__ import annotations

from pathlib import Path

import pytest

import hil
from hil.fmi.build import ensure_fmu

#: Source folders of the test-only FMUs (a third-party-style platform, a pose-setpoint platform,
#: a platform that breaks on purpose, an oscillator with an analytic solution).
TEST_MODELS = hil.REPO_ROOT / "tests" / "fmu_models"


#: Where the test-only FMUs are kept between sessions (rebuilt when a source is newer, as
#: :func:`hil.fmi.build.ensure_fmu` does for ours; ``build/`` is not in the repository).
TEST_FMU_DIR = hil.REPO_ROOT / "build" / "test_fmus"


@pytest.fixture(scope="session")
def test_fmu_dir() -> Path:
    """:data:`TEST_FMU_DIR`, for a module that keeps its own test FMUs there."""
    return TEST_FMU_DIR


@pytest.fixture(scope="session")
def test_fmus() -> dict[str, Path]:
    """The test-only platform FMUs (FMI 2), built when missing or stale: name -> .fmu path.
    Tests read them and never change them."""
    return {m: ensure_fmu(TEST_MODELS / m, 2, TEST_FMU_DIR)
            for m in ("thirdparty_platform", "pose_platform", "broken_platform")}


@pytest.fixture(scope="session")
def vehicle_fmu() -> Path:
    """Our vehicle FMU (FMI 2), built on demand."""
    return ensure_fmu("vehicle")


@pytest.fixture(scope="session")
def platform_fmu() -> Path:
    """Our Stewart-platform FMU (FMI 2), built on demand."""
    return ensure_fmu("stewart_platform")


@pytest.fixture
def loopback_bus():
    """A python-can-remote websocket bus on 127.0.0.1 (a virtual bus behind it) for the tests that
    put the platform node in a process of its own; the test module skips without can_remote."""
    import subprocess
    import sys

    from hil.loopback import free_port, wait_port

    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "--interface", "virtual", "--channel",
                               f"hil-{port}", "--host", "127.0.0.1", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_port(port)
        yield f"ws://127.0.0.1:{port}"
    finally:
        server.terminate()
        server.wait(timeout=10)
