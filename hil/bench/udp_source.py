"""The live UDP source as a bench block: the stream's cueing input in place of driver and vehicle.

Every 1 ms tick the block reads at most ``max_packets_per_tick`` datagrams (non-blocking, so a
flood never holds the loop; the first tick drops what arrived before the run, a stale backlog) and hands the decoded samples to the stream; every cueing period it
sets the head motion the cueing step reads (:meth:`hil.scenario.live_udp.LiveStream.cue_input`)
and holds it over the period. A stopped stream blends the platform to neutral: the cueing's
plans are set to :meth:`LiveStream.neutral_weight` of their pose (:meth:`UdpSourceBlock.shape`,
which the cueing block applies to every plan), their legs by inverse kinematics. A silence
longer than ``park_after_s`` begins the supervisor's safe stop (the platform parks, the run ends).

The head motion of every tick is recorded on the same tick grid a telemetry replay resamples
onto (``t = 0`` and ``k dt + dt``), so :meth:`UdpSourceBlock.write_recording` writes a telemetry
CSV whose replay feeds the cueing the same input, bit for bit.
"""

from __future__ import annotations

import numpy as np

from hil.bench.state import VEH_F, VEH_OMEGA, BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.cueing.base import VehicleMotion
from hil.scenario.live_udp import REST, LiveStream, UdpReceiver, write_recording

_NAN3 = np.full(3, np.nan)
_NAN2 = np.full(2, np.nan)

#: The run folder's recording of a live run (and its ``.units.json``).
RECORDING = "udp_recording.csv"


class UdpSourceBlock:
    """Receiver and stream of a live run as the bench's vehicle side (module docstring)."""

    def __init__(self, state: BenchState, receiver: UdpReceiver, stream: LiveStream, supervisor: SafetySupervisor,
                 cue_ticks: int, n_ticks: int, dt_s: float, inverse_kinematics=None):
        self.state, self.receiver, self.stream, self.supervisor = state, receiver, stream, supervisor
        #: pose (6,) -> legs (6,) of the platform, for the neutral blend (None: no blend)
        self.inverse_kinematics = inverse_kinematics
        #: The neutral blend's weight of this cueing period (:meth:`LiveStream.neutral_weight`).
        self.weight = 1.0
        self.cue_ticks = cue_ticks
        self.limit = stream.spec.max_packets_per_tick
        #: The tick grid of a telemetry replay (hil.bench.builder.graph) and the input on it.
        self.times_s = np.concatenate([[0.0], np.arange(n_ticks) * dt_s + dt_s])
        self.rows = np.empty((n_ticks + 1, 6))
        self.rows[0] = REST
        self.n_rows = 1
        self._row = list(REST)
        state.veh[VEH_F] = list(REST[0:3])
        state.veh[VEH_OMEGA] = list(REST[3:6])
        state.motion = self._motion(REST)
        self._started = False

    @staticmethod
    def _motion(row) -> VehicleMotion:
        return VehicleMotion(np.array(row[0:3]), np.array(row[3:6]), euler_rad=_NAN3, velocity_mps=_NAN2)

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s, stream = self.state, self.stream
        if not self._started:
            self.receiver.discard_pending()
            stream.start_clock(t_s)
            self._started = True
        for sample in self.receiver.poll(self.limit):
            stream.offer(sample, t_s)
        if tick % self.cue_ticks == 0:
            row = stream.cue_input(t_s + h)
            self._row = list(row)
            s.veh[VEH_F] = self._row[0:3]
            s.veh[VEH_OMEGA] = self._row[3:6]
            s.motion = self._motion(row)
            self.weight = stream.neutral_weight(t_s + h)
            if stream.should_park(t_s + h) and not self.supervisor.stopping:
                self.supervisor.begin_safe_stop(tick, t_s, f"udp stream silent for more than "
                                                           f"{stream.spec.park_after_s} s: parked")
        if tick + 1 < len(self.rows):
            self.rows[tick + 1] = self._row
            self.n_rows = tick + 2

    def shape(self, pose, legs):
        """A plan's pose and legs as the platform is set to them: unchanged at weight 1, else the
        weight's share of the pose (neutral is the zero pose) and its legs."""
        w = self.weight
        if w >= 1.0 or self.inverse_kinematics is None:
            return pose, legs
        pose = np.asarray(pose, dtype=float) * w
        return pose, self.inverse_kinematics(pose)

    def summary(self) -> dict:
        """The receiver's and the stream's counters and settings (``summary.json``'s ``udp``)."""
        sp = self.stream.spec
        return {"format": sp.format, "address": self.receiver.address, "port": self.receiver.port,
                "receiver": {**self.receiver.counters, "kernel_drops": self.receiver.kernel_drops()},
                "stream": dict(self.stream.counters),
                "neutral_blends_at_s": list(self.stream.neutral_blend_times_s),
                "recording": RECORDING}

    def write_recording(self, run_dir, scenario_name: str):
        """The recorded cueing input as a telemetry CSV in ``run_dir`` (module docstring)."""
        n = self.n_rows
        return write_recording(run_dir / RECORDING, self.times_s[:n], self.rows[:n],
                               comment=f"Cueing input of the live udp run of scenario {scenario_name!r}, recorded "
                                       f"by the bench on its tick grid;\nreplay: a telemetry scenario with "
                                       f"duration_s = {float(self.times_s[n - 1])!r}.")
