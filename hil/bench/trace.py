"""The bench's trace: its columns generated from the signal registry, its felt signals per chunk.

Columns (``trace.csv``, units in ``trace.units.json``), in this order, each group named from the
registry (:mod:`hil.signals`) by one rule::

    time_s
    steering_wheel_angle_rad, throttle, brake, speed_mps,   vehicle inputs and state (not for a
    vehicle_pos_x_m, vehicle_pos_y_m                         telemetry replay)
    vehicle_f_{x,y,z}_mps2, vehicle_omega_{x,y,z}_radps      vehicle head motion (frame E)
    setpoint_{x_m,...,yaw_rad}                               pose setpoint sent (interpolated)
    platform_{x_m,...,yaw_rad}, platform_{vel_x_mps,...}     platform pose and rates
    leg{i}_len_cmd_m                                         leg commands of the node
    leg{i}_len_m, leg{i}_vel_mps, leg{i}_acc_mps2            platform legs
    platform_f_{x,y,z}_mps2, platform_omega_{x,y,z}_radps    platform head motion (frame D)
    felt_{vehicle,platform}_f_{x,y,z}_mps2,                  felt signals (nonlinear vestibular
    felt_{vehicle,platform}_omega_{x,y,z}_radps              model, :func:`hil.perception.perceive`)
    platform_limit_flags, node_state                         discrete (index into NODE_STATES)

Wall-clock timings (the cueing step's solve time) are not in the trace, so two identical runs give
byte-identical traces; they go to ``timing.csv`` and ``summary.json``.

The felt signals are not computed in the 1 kHz loop: :class:`HeadSamples` keeps the head motion at
the perception period (``[run] perception_period_s``, independent of the trace rate), and the
recorder fills the felt columns of each chunk of rows just before writing it, from those samples,
with the perception state carried from chunk to chunk (one vectorised pass per chunk; the same
numbers as one pass over the whole run).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from hil.bench.state import PLAT_F, PLAT_OMEGA, VEH_F, VEH_OMEGA, BenchState
from hil.cosim.master import Observer
from hil.perception import VestibularParams, perceive, steady_state
from hil.signals import (AXES, HEAD, LEG_ACC, LEG_LEN, LEG_VEL, PLATFORM_OUT, POSE, POSE_RATE, VEHICLE_IN,
                         VEHICLE_OUT, unit_of)

#: Trace names of the pose DOF (``platform_x_m``, ``setpoint_roll_rad``...): the role name without ``pos_``.
POSE_TRACE = tuple(n.replace("pos_", "") for n in POSE)
FELT = tuple(f"felt_{who}_{q}_{a}_{u}" for who, q, u in (("vehicle", "f", "mps2"), ("platform", "f", "mps2"),
                                                         ("vehicle", "omega", "radps"),
                                                         ("platform", "omega", "radps"))
             for a in AXES)


def _head(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_f_{a}_mps2" for a in AXES) + tuple(f"{prefix}_omega_{a}_radps" for a in AXES)


Signal = tuple[tuple[str, ...], tuple[str, ...], Callable[[], object]]


def trace_signals(state: BenchState, *, telemetry: bool) -> list[Signal]:
    """The recorder's signal groups ``(names, units, getter)`` over ``state``, in trace order."""
    s = state
    groups: list[tuple[tuple[str, ...], Callable[[], object]]] = []
    if not telemetry:
        iv = VEHICLE_OUT.indices(("speed_mps", "pos_x_m", "pos_y_m"))
        groups.append((VEHICLE_IN.names, lambda: s.veh_in))
        groups.append((("speed_mps", "vehicle_pos_x_m", "vehicle_pos_y_m"), lambda: [s.veh[i] for i in iv]))
    head = slice(VEH_F.start, VEH_OMEGA.stop)
    groups.append((_head("vehicle"), lambda: s.veh[head]))
    groups.append((tuple(f"setpoint_{n}" for n in POSE_TRACE), lambda: s.pose_cmd))
    pose_rates = PLATFORM_OUT.slice(POSE + POSE_RATE)
    groups.append((tuple(f"platform_{n}" for n in POSE_TRACE + POSE_RATE), lambda: s.plat[pose_rates]))
    groups.append((tuple(n.replace("_len_m", "_len_cmd_m") for n in LEG_LEN), lambda: s.legs_cmd))
    legs_head = PLATFORM_OUT.slice(LEG_LEN + LEG_VEL + LEG_ACC + HEAD)
    groups.append((LEG_LEN + LEG_VEL + LEG_ACC + _head("platform"), lambda: s.plat[legs_head]))
    zeros = [0.0] * len(FELT)
    groups.append((FELT, lambda: zeros))             # filled per chunk by felt_deriver
    groups.append((("platform_limit_flags", "node_state"), lambda: (s.limit_flags, s.node_state)))
    return [(names, tuple("1" if n in ("platform_limit_flags", "node_state") else unit_of(n) for n in names), get)
            for names, get in groups]


class HeadSamples(Observer):
    """Observer: the head motion of vehicle and platform at the perception period, and its felt signals.

    Sample 0 is the run's initial state (felt 0; the perception models start at the steady state
    of its specific force); sample ``j`` is the state after tick ``j*P - 1`` (``P`` =
    ``period_ticks``), one perception step each. The felt signals are computed on demand
    (:meth:`felt_upto`), chunk by chunk, with the perception state carried between chunks.
    """

    def __init__(self, state: BenchState, period_ticks: int, dt_s: float, capacity: int,
                 params: VestibularParams = VestibularParams()):
        self.state, self.period_ticks, self.dt_s, self.params = state, period_ticks, dt_s, params
        self.head = np.zeros((capacity, 12))         # vehicle f, omega; platform f, omega
        self.felt = np.zeros((capacity, 12))         # order of FELT
        self.n = 0
        self._done = 1                               # felt computed for samples < _done (row 0: 0)
        self._runs = None
        self._h = slice(VEH_F.start, VEH_OMEGA.stop)
        self._p = slice(PLAT_F.start, PLAT_OMEGA.stop)

    def commit_memory(self) -> None:
        """Write every page of the sample blocks now (see
        :meth:`hil.analysis.recording.TraceRecorder.commit_memory`)."""
        self.head.fill(0.0)
        self.felt.fill(0.0)

    def _sample(self) -> None:
        if self.n == self.head.shape[0]:
            self.head = np.concatenate([self.head, np.zeros_like(self.head)])
            self.felt = np.concatenate([self.felt, np.zeros_like(self.felt)])
        row = self.head[self.n]
        row[0:6] = self.state.veh[self._h]
        row[6:12] = self.state.plat[self._p]
        self.n += 1

    def run_started(self, tick: int, t_s: float) -> None:
        if self.n == 0:
            self._sample()

    def step_complete(self, tick: int, t_s: float) -> None:
        if (tick + 1) % self.period_ticks == 0:
            self._sample()

    def felt_upto(self, j: int) -> None:
        """Compute the felt signals of every sample up to ``j`` (inclusive)."""
        stop = min(j + 1, self.n)
        a = self._done
        if stop <= a:
            return
        if self._runs is None:                       # steady state of sample 0's specific force
            self._runs = (steady_state(self.head[0, 0:3], self.dt_s, self.params),
                          steady_state(self.head[0, 6:9], self.dt_s, self.params))
        h, f = self.head[a:stop], self.felt[a:stop]
        f[:, 0:3], f[:, 6:9] = perceive(h[:, 0:3], h[:, 3:6], self.dt_s, self.params, state=self._runs[0])
        f[:, 3:6], f[:, 9:12] = perceive(h[:, 6:9], h[:, 9:12], self.dt_s, self.params, state=self._runs[1])
        self._done = stop


def felt_deriver(names: list[str], head: HeadSamples, record_ticks: int):
    """``derive(block, a, b)`` for the trace recorder: the felt columns of trace rows ``a:b``.

    Trace row ``m`` (recorded after tick ``m*R - 1``) holds the felt signals of the latest
    perception sample at or before it: sample ``floor(m*R/P)`` (sample-and-hold, as a felt-signal
    display would show them).
    """
    col = {n: k for k, n in enumerate(names)}
    felt = [col[n] for n in FELT]

    def derive(block: np.ndarray, a: int, b: int) -> None:
        idx = (np.arange(a, b) * record_ticks) // head.period_ticks
        head.felt_upto(int(idx[-1]))
        block[a:b, felt] = head.felt[idx]

    return derive
