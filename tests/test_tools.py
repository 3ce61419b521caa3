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


def _load_tool(name):
    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_tool_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_mpc_kkt_residuals_vanish_at_the_analytic_optimum_only():
    """A two-variable QP with its optimum known by hand: min 1/2|x|^2 - x1 - 3 x2 s.t.
    x1 + x2 = 2, x2 <= 1.5, 0 <= x <= 10: x* = (0.5, 1.5), the equality's multiplier 0.5 and the
    upper bound's 1.0 (P x + c + A'y + G'z = 0). Every residual is ~0 there; a feasible point off
    the optimum fails stationarity, a multiplier pushing on a slack bound fails complementarity,
    an infeasible point fails primal feasibility."""
    from types import SimpleNamespace

    import numpy as np
    import scipy.sparse as sp

    tool = _load_tool("bench_mpc")
    qp = SimpleNamespace(P=sp.identity(2, format="csc"), A=sp.csc_matrix([[1.0, 1.0]]), G=sp.csc_matrix([[0.0, 1.0]]),
                         x_l=np.zeros(2), x_u=np.full(2, 10.0), n_var=2)
    c, b, h_l, h_u = np.array([-1.0, -3.0]), np.array([2.0]), np.array([-np.inf]), np.array([1.5])
    x, lam = np.array([0.5, 1.5]), np.array([0.5, 1.0, 0.0, 0.0])
    at = tool.kkt_residuals(qp, c, b, h_l, h_u, x, lam)
    assert max(at.values()) < 1e-15, at
    off = tool.kkt_residuals(qp, c, b, h_l, h_u, np.array([1.0, 1.0]), lam)
    assert off["primal"] == 0.0 and off["stationarity"] == pytest.approx(0.5)
    assert off["complementarity"] == pytest.approx(0.5)             # z = 1 on x2 <= 1.5 with 0.5 of slack
    assert tool.kkt_residuals(qp, c, b, h_l, h_u, np.array([0.5, 1.6]), lam)["primal"] == pytest.approx(0.1)
    wrong_sign = tool.kkt_residuals(qp, c, b, h_l, h_u, x, np.array([0.5, -1.0, 0.0, 0.0]))
    assert wrong_sign["dual"] == pytest.approx(1.0)                 # pushing on the row's infinite lower bound
