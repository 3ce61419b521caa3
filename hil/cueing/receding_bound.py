"""The receding bound: the bound's own QP solved over a moving window, the rungs between the
offline optimum and the MPC (``docs/results.md``, "Where the MPC loses to the bound").

At every ``solve_every``-th cueing period :class:`RecedingBound` solves :class:`hil.cueing.bound.BoundQp`
(the same code as the whole-drive bound of :func:`hil.cueing.bound.solve_bound`: the same plant,
platform limits, margins and run-score cost) over the next ``window_s`` at the cueing period, from
the current plant state and total Euler rates, and applies the plan's moves until the next solve.
What differs from the bound is only what a window must differ by:

* the **horizon**: the plan sees ``window_s`` ahead, not the rest of the drive; a window that ends
  before the drive ends at rest (``BoundQp(terminal_rest=True)``), so the next window, one stage
  longer, is always feasible under the hard limits;
* the **future** in the window: ``future = "true"`` is the drive's own felt vehicle signal (the
  bound's reference, sliced); a reference method of the MPC (:data:`hil.cueing.references.METHODS`
  less ``"road"``, which needs the bench's road preview) predicts the vehicle inputs over the
  window from the current motion (:func:`hil.cueing.references.predict_inputs` on a grid of
  one-period stages, the ``"decay"`` level filtered as the MPC filters it), and the reference
  model (:func:`hil.cueing.bound.propagate_reference`), kept on the past vehicle motion as the
  MPC's, turns them into felt signals. With ``"oracle"`` this reproduces the ``"true"`` rung;
* the **cost**: the run score's IRLS weights are not re-estimated per window (a window knows
  neither the drive's normalisation nor its error RMS): they are fixed to the whole-drive
  bound's final weights (``channel_costs``, :attr:`hil.cueing.bound.BoundResult.channel_weights`),
  per node ``channel_costs / n_drive`` as in the bound, so the rungs differ in horizon and
  prediction only. That uses the whole drive's normalisation, which no causal algorithm has; the
  decomposition is a measurement, not a cueing algorithm to run;
* the **successive linearisation** (lever arm, cos/sin of the tilt, exact leg lengths) about the
  last plan shifted by the periods since it was made (held at its last, resting node beyond),
  the head-motion correction's reference state kept on the applied moves. The first solve, which
  has no plan, makes :data:`FIRST_PASSES` passes, each about the previous pass's plan, as the
  bound does.

Every applied setpoint is checked against the platform's limits
(:func:`hil.cueing.mpc.setpoint_violation`); a plan whose move fails the check is re-linearised
about itself and solved again (:data:`RETRY_PASSES` times), a QP that does not solve keeps the
last plan's next move. Between two solves the plan's later moves are checked as they come: the
plan's legs are linearised about the plan before it, so a move some periods on can leave the
exact stroke; such a period solves again from the current state (counted in :attr:`resolves`).
A move that still fails is a :class:`hil.errors.CueingError`, never a setpoint outside a limit.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Sequence

import numpy as np

from hil.cueing import mpc_model
from hil.cueing import references
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.cueing.bound import (POSE_COLS, BoundQp, head_error, leg_residual, propagate_reference,
                              status_name)
from hil.cueing.mpc import setpoint_violation
from hil.cueing.mpc_params import MpcParams, platform_limits
from hil.errors import CueingError

__all__ = ["RecedingBound", "FUTURES", "FIRST_PASSES", "RETRY_PASSES"]

#: What a window can know of its future: the drive's own, or a reference method's prediction.
FUTURES = ("true",) + tuple(m for m in references.METHODS if m != "road")
#: Linearisation passes of the first solve (no earlier plan to linearise about), as the bound's.
FIRST_PASSES = 4
#: Re-linearised solves of a plan whose first move fails the limit check.
RETRY_PASSES = 3


class RecedingBound:
    """A :class:`hil.cueing.base.CueingAlgorithm`: the bound's QP over a receding window (module
    docstring).

    Parameters
    ----------
    f_mps2, omega_radps : (n, 3) the drive's vehicle head motion at ``dt_s`` (the ``"true"``
        future, and the drive's length: windows end at its last sample).
    platform : :class:`hil.platform.kinematics.PlatformConfig`
    dt_s : cueing period, s.
    channel_costs : (6,) the IRLS weights per plant output ``[w (3) | f (3)]``, the bound's
        :attr:`~hil.cueing.bound.BoundResult.channel_weights`.
    params : the MPC parameters (plant, margins; the ``"decay"`` time constants and level, the
        bicycle blend) as for the bound.
    window_s : the window, s (a whole number of periods).
    future : ``"true"`` or a method of :data:`FUTURES`.
    solve_every : periods between solves (the plan's moves are applied in between).
    """

    name = "receding_bound"

    def __init__(self, f_mps2: np.ndarray, omega_radps: np.ndarray, platform, dt_s: float,
                 channel_costs: Sequence[float], params: MpcParams | None = None, *, window_s: float,
                 future: str = "true", solve_every: int = 1):
        if future not in FUTURES:
            raise CueingError(f"receding bound: future: expected one of {', '.join(FUTURES)}, found {future!r}")
        f = np.asarray(f_mps2, float)
        w = np.asarray(omega_radps, float)
        if f.ndim != 2 or f.shape[1] != 3 or w.shape != f.shape or len(f) < 2:
            raise CueingError(f"receding bound: expected (n, 3) specific force and angular velocity with "
                              f"n >= 2, found {f.shape} and {w.shape}")
        self.dt_s = float(dt_s)
        n_win = int(round(window_s / self.dt_s))
        if n_win < 1 or abs(n_win * self.dt_s - window_s) > 1e-9 * max(1.0, window_s):
            raise CueingError(f"receding bound: window_s: expected a whole number >= 1 of periods of "
                              f"{self.dt_s} s, found {window_s!r}")
        if not (isinstance(solve_every, int) and solve_every >= 1):
            raise CueingError(f"receding bound: solve_every: expected an integer >= 1, found {solve_every!r}")
        self.params = p = params or MpcParams()
        self.platform = platform
        self.future = future
        self.solve_every = solve_every
        self.n_window = n_win
        self.horizon_s = n_win * self.dt_s            # the preview evaluate passes (oracle)
        self.n_samples = len(f)
        self.plant = mpc_model.build_plant(p.vestibular)
        self.g_mps2 = p.vestibular.g_mps2
        self.lim = platform_limits(p, platform, None, "cueing.mpc")
        self.qc = np.asarray(channel_costs, float)
        if self.qc.shape != (mpc_model.NY,) or not np.all(np.isfinite(self.qc)) or np.any(self.qc < 0):
            raise CueingError(f"receding bound: channel_costs: expected 6 finite weights >= 0, found {channel_costs!r}")
        # the drive's own felt signals at samples 1..n-1 (the bound's reference), sample 0 at rest
        u_veh = np.hstack([w, f + np.array([0.0, 0.0, self.g_mps2])])[:-1]
        self._y_true = np.vstack([np.zeros((1, mpc_model.NY)),
                                  propagate_reference(self.plant, self.dt_s, np.zeros(mpc_model.NX_REF), u_veh)])
        self._a_d, self._b_d = mpc_model.discretise(self.plant.a, self.plant.b, self.dt_s)
        self._ref_step = mpc_model.discretise(self.plant.a_ref, self.plant.b_ref, self.dt_s)
        self._qps: dict[tuple[int, bool], BoundQp] = {}
        self._decay_s = p.decay_rate_s + p.decay_force_s
        self._level_gain = -math.expm1(-self.dt_s / p.decay_level_s)   # the MPC's "decay" level filter
        self.status_counts: Counter[str] = Counter()
        self.solves = 0
        #: Periods between two scheduled solves whose held plan's move failed the limit check,
        #: solved again from the current state.
        self.resolves = 0
        self.solve_time_s = 0.0
        self.reset()

    @property
    def preview_needs(self) -> str | None:
        """What the future needs from the source (:data:`hil.cueing.references.NEEDS`)."""
        return None if self.future == "true" else references.NEEDS[self.future]

    def reset(self) -> None:
        self._k = 0
        self.x = np.zeros(mpc_model.NX)
        self.w_prev = np.zeros(3)
        self._x_ref = np.zeros(mpc_model.NX_REF)
        self._x_corr = np.zeros(mpc_model.NX_REF)
        self._level = np.zeros(6)
        self._previous: VehicleMotion | None = None
        self._plan_x: np.ndarray | None = None        # (W + 1, 26) nodes of the last plan
        self._plan_u: np.ndarray | None = None        # (W, 8) its stages
        self._pos = 0                                 # stages of it applied

    # ------------------------------------------------------------------------------------------
    def _qp(self, n_stages: int, terminal: bool) -> BoundQp:
        key = (n_stages, terminal)
        qp = self._qps.get(key)
        if qp is None:
            if len(self._qps) > 8:        # the drive's last windows shrink one stage a solve
                self._qps.clear()
            qp = self._qps[key] = BoundQp(self.plant, self.lim, n_stages, self.dt_s, terminal_rest=terminal)
        return qp

    def _future_outputs(self, motion: VehicleMotion, preview, n: int) -> np.ndarray:
        """The vehicle's linear felt signals (n, 6) at the window's nodes 1..n."""
        if self.future == "true":
            return self._y_true[self._k + 1:self._k + 1 + n]
        p = self.params
        inputs = references.predict_inputs(self.future, motion, np.full(n, self.dt_s), self.dt_s, self.g_mps2,
                                  preview=preview, previous=self._previous, decay_s=self._decay_s,
                                  bicycle_blend_s=p.bicycle_blend_s,
                                  level=self._level if self.future == "decay" else None)
        return propagate_reference(self.plant, self.dt_s, self._x_ref, inputs)

    def _linearisation(self, n: int, plan: tuple[np.ndarray, np.ndarray] | None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 26) at nodes 1..n and inputs (n, 8) to linearise about: ``plan`` (states of
        nodes 1.., inputs), else the last plan from the current stage on, held at its last node
        (inputs zero) beyond; with no plan, the current state held."""
        if plan is None and self._plan_x is not None:
            plan = (self._plan_x[self._pos + 1:], self._plan_u[self._pos:])
        if plan is None:
            return np.tile(self.x, (n, 1)), np.zeros((n, mpc_model.NU))
        xs, us = plan
        m = min(len(us), n)
        out_x = np.tile(xs[m - 1] if m else self.x, (n, 1))
        out_u = np.zeros((n, mpc_model.NU))
        out_x[:m], out_u[:m] = xs[:m], us[:m]
        return out_x, out_u

    def _solve(self, motion: VehicleMotion, preview) -> str | None:
        """Plan the window from the current state; None, or the reason no plan was made."""
        n_left = self.n_samples - 1 - self._k
        n = max(1, min(self.n_window, n_left))
        qp = self._qp(n, terminal=n < n_left)
        y = self._future_outputs(motion, preview, n)
        qd = np.tile(self.qc, n) / (self.n_samples - 1)
        passes = FIRST_PASSES if self._plan_x is None else 1
        plan = None
        for i_pass in range(passes + RETRY_PASSES):
            lin_x, lin_u = self._linearisation(n, plan)
            corr = propagate_reference(self.plant, self.dt_s, self._x_corr,
                                       head_error(self.platform, self.plant, lin_x, lin_u, self.w_prev, self.dt_s))
            t0 = time.perf_counter()
            status, z = qp.solve(qd, (y - corr).ravel(), x0=self.x, w_prev=self.w_prev,
                                 leg_resid=leg_residual(self.platform, self.lim, lin_x[:, POSE_COLS]))
            self.solves += 1
            self.solve_time_s += time.perf_counter() - t0
            if z is None:
                return "solver-" + status_name(status).removeprefix("PIQP_").lower()
            xs, us = qp.split(z)
            plan = (xs[1:], us)
            if i_pass + 1 >= passes and self._move(us[0])[1] is None:
                self._plan_x, self._plan_u, self._pos = xs, us, 0
                return None
        return "limit-" + str(self._move(plan[1][0])[1])

    def _move(self, u: np.ndarray) -> tuple[tuple[np.ndarray, PlatformSetpoint], str | None]:
        """The next state and setpoint of the input ``u``, and the limit it violates (or None)."""
        x_next = self._a_d @ self.x + self._b_d @ u
        w = mpc_model.rate_matrix() @ u
        sp = PlatformSetpoint(np.clip(x_next[POSE_COLS], self.platform.pos_min, self.platform.pos_max),
                              np.concatenate([x_next[mpc_model.VEL], w]),
                              np.concatenate([u[mpc_model.U_ACC], (w - self.w_prev) / self.dt_s]))
        return (x_next, sp), setpoint_violation(self.platform, sp, u[mpc_model.U_TILT], math.inf, tol=1e-6)

    def _next_input(self) -> np.ndarray:
        """The plan's move of this period (zero once a plan that ended at rest has run out)."""
        if self._plan_u is not None and self._pos < len(self._plan_u):
            return self._plan_u[self._pos]
        return np.zeros(mpc_model.NU)

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        t_start = time.perf_counter()
        u0 = references.vestibular_input(motion, self.g_mps2)
        self._level = self._level + self._level_gain * (u0 - self._level)
        status = "ok"
        exhausted = self._plan_u is None or self._pos >= len(self._plan_u)
        solved = exhausted or self._k % self.solve_every == 0
        if solved:
            reason = self._solve(motion, preview)
            if reason is not None:
                status = "fallback:" + reason
        (x_next, sp), bad = self._move(self._next_input())
        if bad is not None and not solved:     # the held plan's move left a limit: plan again now
            self.resolves += 1
            reason = self._solve(motion, preview)
            if reason is not None:
                status = "fallback:" + reason
            (x_next, sp), bad = self._move(self._next_input())
        u = self._next_input()
        if bad is not None:
            raise CueingError(f"receding bound: no move inside the limits at period {self._k} "
                              f"({status}; the last plan's move violates the {bad} limit)")
        err = head_error(self.platform, self.plant, x_next[None, :], u[None, :], self.w_prev, self.dt_s)[0]
        a_r, b_r = self._ref_step
        self._x_corr = a_r @ self._x_corr + b_r @ err
        self._x_ref = a_r @ self._x_ref + b_r @ u0
        self.x = x_next
        self.w_prev = mpc_model.rate_matrix() @ u
        self._pos += 1
        self._k += 1
        self._previous = motion
        sp.status = status
        self.status_counts[status] += 1
        sp.solve_time_s = time.perf_counter() - t_start
        return sp
