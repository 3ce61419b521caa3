"""The known future of an open-loop scenario: the vehicle model run ahead on its scheduled inputs.

An open-loop scenario (``kind = "open_loop"``) fixes the driver's steering and pedals as
functions of time, and the vehicle model does not depend on the platform: the vehicle's whole
future head motion is known before the run, as a lab that replays a scripted manoeuvre knows it.
:func:`open_loop_future` computes it with the bench's own driver and vehicle blocks
(:class:`hil.bench.blocks.DriverBlock`, :class:`hil.bench.blocks.VehicleBlock`, the same FMU,
step size and Discard policy) on a scratch state, so the motion it records at each cueing
period is the motion the run's cueing block will read at that period, bit for bit.

It is what the MPC's ``oracle`` reference gets on an open-loop scenario in the bench
(:mod:`hil.cueing.references`). Path-following scenarios get the road look-ahead instead
(``road``): their driver closes the loop, and the bench never hands the cueing the vehicle
model's future there.
"""

from __future__ import annotations

from typing import Sequence

from hil.bench import blocks as B
from hil.bench.state import BenchState, vehicle_motion
from hil.bench.supervisor import SafetySupervisor
from hil.cueing.base import VehicleMotion

__all__ = ["OpenLoopFuture", "open_loop_future"]


class OpenLoopFuture:
    """The recorded future: ``motions[j]`` is what the cueing step of period ``j`` reads.

    :meth:`preview` is the ``preview`` of the MPC's ``oracle`` reference at a period: the motions
    of the next ``n`` periods (beyond the run's end the last one is held, as for telemetry).
    """

    def __init__(self, motions: Sequence[VehicleMotion], period_s: float, stopped_at_s: float | None = None):
        if not motions:
            raise ValueError("OpenLoopFuture: no motion recorded")
        self.motions = list(motions)
        self.period_s = float(period_s)
        #: Where the vehicle model failed in the run ahead (its future ends there), else None.
        self.stopped_at_s = stopped_at_s

    def preview(self, t_s: float, n: int) -> list[VehicleMotion]:
        j = int(round(t_s / self.period_s))
        last = len(self.motions) - 1
        return [self.motions[min(j + 1 + i, last)] for i in range(n)]


def open_loop_future(scenario, open_vehicle, n_ticks: int, dt_s: float, cue_ticks: int,
                     snapshots: bool = False) -> OpenLoopFuture:
    """Run the vehicle of ``scenario`` (open loop) ahead for ``n_ticks`` ticks of ``dt_s``.

    ``open_vehicle()`` opens a fresh vehicle slave exactly as the run opens its own (closed here).
    The blocks tick in the bench's order (driver every ``cue_ticks``, then the vehicle), and the
    motion is recorded where the cueing block reads it: after the vehicle step of each cueing tick.
    """
    if scenario.kind != "open_loop":
        raise ValueError(f"open_loop_future: scenario {scenario.name!r} is {scenario.kind!r}, not open_loop")
    state = BenchState()
    supervisor = SafetySupervisor(state, snapshots=snapshots)
    slave = open_vehicle()
    try:
        driver = B.DriverBlock(state, scenario.make_driver(), supervisor)
        vehicle = B.VehicleBlock(state, slave, supervisor)
        motions: list[VehicleMotion] = []
        stopped = None
        for tick in range(n_ticks):
            t_s = tick * dt_s
            cue = tick % cue_ticks == 0
            if cue:
                driver.do_step(tick, t_s, dt_s)
            vehicle.do_step(tick, t_s, dt_s)
            if supervisor.stopping:
                stopped = t_s
                break
            if cue:
                motions.append(vehicle_motion(state.veh))
        if not motions:
            motions.append(vehicle_motion(state.veh))
    finally:
        slave.close()
    return OpenLoopFuture(motions, cue_ticks * dt_s, stopped)
