"""The known future of an open-loop scenario: the vehicle model run ahead on its scheduled inputs.

An open-loop scenario (``kind = "open_loop"``) fixes the driver's steering and pedals as
functions of time, and the vehicle model does not depend on the platform: the vehicle's whole
future head motion is known before the run, as a lab that replays a scripted manoeuvre knows it.
:func:`open_loop_future` computes it with the bench's own driver and vehicle blocks
(:class:`hil.bench.blocks.DriverBlock`, :class:`hil.bench.blocks.VehicleBlock`, the same FMU,
step size and Discard policy) on a scratch state, so the motion it records at each cueing
period is the motion the run's cueing block will read at that period, bit for bit.

The same run (:func:`run_vehicle`, open-loop and path scenarios) gives the offline suite its
vehicle motion (:func:`hil.study.suite.vehicle_motion`) without a full bench run.

It is what the MPC's ``oracle`` reference gets on an open-loop scenario in the bench
(:mod:`hil.cueing.references`). Path-following scenarios get the road preview instead
(``road``): their driver closes the loop, and the bench never hands the cueing the vehicle
model's future there.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from hil.bench import blocks
from hil.bench.state import BenchState, vehicle_motion
from hil.bench.supervisor import SafetySupervisor
from hil.cueing.base import VehicleMotion
from hil.motion import PreviewWords, motion_words

__all__ = ["KnownFuture", "open_loop_future", "telemetry_future", "run_vehicle"]


class KnownFuture:
    """The future known before the run: ``motions[j]`` is what the cueing step of period ``j``
    reads (an open-loop scenario's vehicle run ahead, :func:`open_loop_future`; a telemetry
    replay's file sampled once, :func:`telemetry_future`).

    :meth:`preview` is the ``preview`` of the MPC's ``oracle`` reference at a period: the motions
    of the next ``n`` periods, as far as they are known: none beyond the run's end (the list is
    then shorter; the cueing decides what it expects after the end, as it does offline).
    """

    def __init__(self, motions: Sequence[VehicleMotion], period_s: float, stopped_at_s: float | None = None):
        if not motions:
            raise ValueError("KnownFuture: no motion recorded")
        self.motions = list(motions)
        self.words = np.stack([motion_words(m) for m in self.motions])     # once, not per period
        self.period_s = float(period_s)
        #: Where the vehicle model failed in the run ahead (its future ends there), else None.
        self.stopped_at_s = stopped_at_s

    def preview(self, t_s: float, n: int) -> list[VehicleMotion]:
        j = int(round(t_s / self.period_s))
        return PreviewWords(self.words[j + 1:j + 1 + n], self.motions[j + 1:j + 1 + n])   # as far as known


def run_vehicle(scenario, open_vehicle, n_ticks: int, dt_s: float, cue_ticks: int,
                record: Callable[[int, list], None], snapshots: bool = False) -> float | None:
    """Run the driver and vehicle of ``scenario`` alone for ``n_ticks`` ticks of ``dt_s``.

    ``open_vehicle()`` opens a fresh vehicle slave exactly as a run opens its own (closed here).
    The blocks tick in the bench's order (driver every ``cue_ticks``, then the vehicle) with the
    bench's Discard policy, and ``record(tick, vehicle_outputs)`` is called after each tick's
    vehicle step (``tick = -1``: the initial outputs). Valid wherever the vehicle does not depend
    on the platform: open-loop scenarios and path-following drivers (the driver closes the loop
    on the vehicle only). Returns the time the vehicle model failed at (the run ends there), or
    None.
    """
    if scenario.kind == "telemetry":
        raise ValueError(f"run_vehicle: scenario {scenario.name!r} is a telemetry replay: it has no vehicle model")
    state = BenchState()
    supervisor = SafetySupervisor(state, snapshots=snapshots)
    slave = open_vehicle()
    try:
        driver = blocks.DriverBlock(state, scenario.make_driver(), supervisor)
        vehicle = blocks.VehicleBlock(state, slave, supervisor)
        record(-1, state.veh)
        for tick in range(n_ticks):
            t_s = tick * dt_s
            if tick % cue_ticks == 0:
                driver.do_step(tick, t_s, dt_s)
            vehicle.do_step(tick, t_s, dt_s)
            if supervisor.stopping:
                return t_s
            record(tick, state.veh)
    finally:
        slave.close()
    return None


def open_loop_future(scenario, open_vehicle, n_ticks: int, dt_s: float, cue_ticks: int,
                     snapshots: bool = False) -> KnownFuture:
    """The future of an open-loop ``scenario`` over ``n_ticks`` (:func:`run_vehicle`), recorded
    where the cueing block reads it: after the vehicle step of each cueing tick."""
    if scenario.kind != "open_loop":
        raise ValueError(f"open_loop_future: scenario {scenario.name!r} is {scenario.kind!r}, not open_loop")
    motions: list[VehicleMotion] = []

    def record(tick: int, veh: list) -> None:
        if tick >= 0 and tick % cue_ticks == 0:
            motions.append(vehicle_motion(veh))

    stopped = run_vehicle(scenario, open_vehicle, n_ticks, dt_s, cue_ticks, record, snapshots)
    if not motions:
        raise ValueError(f"open_loop_future: the vehicle model of {scenario.name!r} failed in its first tick")
    return KnownFuture(motions, cue_ticks * dt_s, stopped)


def telemetry_future(scenario, n_ticks: int, dt_s: float, cue_ticks: int) -> KnownFuture:
    """A telemetry replay's future: the motion each cueing step reads (the file at ``t + dt``,
    :class:`hil.bench.blocks.TelemetryBlock`), sampled once before the run instead of ~300
    interpolations per cueing period."""
    n_periods = (n_ticks - 1) // cue_ticks + 1
    return KnownFuture([scenario.motion_at(j * cue_ticks * dt_s + dt_s) for j in range(n_periods)],
                       cue_ticks * dt_s)
