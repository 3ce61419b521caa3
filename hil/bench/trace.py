"""The bench's trace: the getters of its columns over the bench state, its felt signals per chunk.

The columns, their order, names and units are the trace schema (:mod:`hil.trace_schema`); this
module adds what needs the bench's state: which value of :class:`~hil.bench.state.BenchState`
fills each group (:func:`trace_signals`), and the felt signals.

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

from hil import trace_schema
from hil.bench.state import PLAT_F, PLAT_OMEGA, VEH_F, VEH_OMEGA, BenchState
from hil.cosim.master import Observer
from hil.perception import VestibularParams, perceive, steady_state
from hil.signals import HEAD, LEG_ACC, LEG_LEN, LEG_VEL, PLATFORM_OUT, POSE, POSE_RATE, VEHICLE_OUT

Signal = tuple[tuple[str, ...], tuple[str, ...], Callable[[], object]]


def trace_signals(state: BenchState, *, telemetry: bool, actuators: bool = False,
                  leg_forces: bool = False) -> list[Signal]:
    """The recorder's signal groups ``(names, units, getter)`` over ``state``, in trace order
    (:data:`hil.trace_schema.OPTIONAL_GROUPS`; ``actuators``: the platform FMU reports its drives,
    ``state.act``; ``leg_forces``: the leg forces alone, ``state.force``: a remote platform's, as
    heard in its LegForce frames)."""
    s = state
    iv = VEHICLE_OUT.indices(trace_schema.VEHICLE_STATE_SOURCES)
    head = slice(VEH_F.start, VEH_OMEGA.stop)
    pose_rates = PLATFORM_OUT.slice(POSE + POSE_RATE)
    legs_head = PLATFORM_OUT.slice(LEG_LEN + LEG_VEL + LEG_ACC + HEAD)
    zeros = [0.0] * len(trace_schema.FELT)
    n_force = len(trace_schema.LEG_FORCE)
    getters: dict[str, Callable[[], object]] = {
        "driver": lambda: s.veh_in,
        "vehicle_state": lambda: [s.veh[i] for i in iv],
        "vehicle_head": lambda: s.veh[head],
        "setpoint": lambda: s.pose_cmd,
        "platform_pose": lambda: s.plat[pose_rates],
        "leg_cmd": lambda: s.legs_cmd,
        "platform_legs_head": lambda: s.plat[legs_head],
        "felt": lambda: zeros,                       # filled per chunk by felt_deriver
        "discrete": lambda: (s.limit_flags, s.node_state),
        "leg_force": (lambda: s.act[:n_force]) if actuators else (lambda: s.force),
        "drives": lambda: s.act[n_force:],
    }
    have = {"leg_force": actuators or leg_forces, "drives": actuators}
    return [(names, trace_schema.units(names), getters[g]) for g, names in trace_schema.GROUPS
            if g != "time" and not (telemetry and g in trace_schema.TELEMETRY_ABSENT) and have.get(g, True)]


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
        self.felt = np.zeros((capacity, 12))         # order of trace_schema.FELT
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
    felt = [col[n] for n in trace_schema.FELT]

    def derive(block: np.ndarray, a: int, b: int) -> None:
        idx = (np.arange(a, b) * record_ticks) // head.period_ticks
        head.felt_upto(int(idx[-1]))
        block[a:b, felt] = head.felt[idx]

    return derive
