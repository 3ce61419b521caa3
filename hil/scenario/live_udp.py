"""The live vehicle source: head motion streamed over UDP by a running simulator or game.

Three parts, each testable alone:

* :class:`UdpSpec` -- the scenario's ``[udp]`` table (address, format, the timing of loss, pause
  and stop, the plausibility limits);
* :class:`UdpReceiver` -- the socket: non-blocking, at most ``max_packets_per_tick`` datagrams
  read per call (a flood costs the 1 kHz loop a bounded time; what it cannot read waits in, or is
  dropped by, the kernel's buffer), the sender allow-list, the decoder of the format
  (:mod:`hil.scenario.packets`). Nothing it reads raises: every bad datagram is counted by kind;
* :class:`LiveStream` -- received samples in, the cueing input out, once per cueing period:

  - **order**: a format with a sequence id drops duplicates and late (reordered) packets; a gap
    counts as lost until (if ever) the late packet arrives; a sender that restarts its count
    (a jump of :data:`MAX_SEQ_GAP` or more, or :data:`RESYNC_AFTER` packets in a row far behind)
    starts a new time base (``resyncs``), as does a time stamp that jumps by more than ``stop_s``;
  - **plausibility**: a non-finite value, a value beyond the range limits, or a jump from the
    last accepted sample beyond the spike limits drops the sample (a jump that persists for
    :data:`SPIKE_ACCEPT_AFTER` samples is a new level, not a spike, and is taken);
  - **resampling**: the sender's time stamps (the arrival time for a format without them) are
    mapped to bench time at the first sample of a stream; the input at bench time ``T`` is the
    stream at ``T - buffer_s`` (a playout delay that absorbs jitter), linearly interpolated with
    the telemetry replay's own resampling (:func:`hil.scenario.resample.interp_columns`);
  - **loss, pause, stop**: the input is ``rest + g (x - rest)`` with ``rest`` the vehicle at
    rest (f = (0, 0, -G), w = 0) and a gain ``g`` in [0, 1]. While samples are fresh (the newest
    at most ``hold_s`` behind the playout time, the stream not paused) ``g`` rises to 1 over
    ``resume_ramp_s``; otherwise ``x`` holds the newest sample and ``g`` decays with time
    constant ``decay_tau_s``: a lost or late packet holds, then decays to rest, and the cueing
    washes the platform out to neutral. After ``stop_s`` of silence the stream is *stopped*
    (a later packet starts a new stream: new time base, new sequence), after ``park_after_s``
    :meth:`LiveStream.should_park` says so once (the bench parks the platform; before the
    first packet of a run the platform waits at neutral);
  - **to neutral**: once a stream has stopped, :meth:`LiveStream.neutral_weight` goes from 1 to
    0 over ``neutral_ramp_s`` (a quintic smoothstep: no step in the blend's velocity or
    acceleration), and the bench sets the platform to that share of the cueing's pose
    (:class:`hil.bench.udp_source.UdpSourceBlock`): the platform is at neutral
    ``stop_s + neutral_ramp_s`` after the last packet whatever the cueing's own washout takes
    (a classical washout returns over seconds), and the next stream's first sample turns it back
    to 1 over ``resume_ramp_s``, as the input's gain.

Every event is a counter of :attr:`LiveStream.counters` (``summary.json``'s ``udp`` table).
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from hil.config import check_range
from hil.constants import G_MPS2
from hil.errors import ConfigError
from hil.scenario.packets import DECODERS, ERROR_KINDS, LiveSample, PacketError
from hil.scenario.resample import interp_columns
from hil.units import unit_from_name

__all__ = ["UdpSpec", "UdpReceiver", "LiveStream", "REST", "RECORD_COLUMNS", "SPIKE_ACCEPT_AFTER",
           "write_recording"]

#: The six head-motion values of a vehicle at rest (frame E, z down).
REST = (0.0, 0.0, -G_MPS2, 0.0, 0.0, 0.0)
#: The telemetry CSV columns a live run records (``time_s`` and the six head-motion signals).
RECORD_COLUMNS = ("time_s", "specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
                  "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
#: A jump beyond the spike limits that persists for this many consecutive samples is taken.
SPIKE_ACCEPT_AFTER = 3
#: Accepted samples kept for the interpolation at most (the playout delay needs a few).
_BUFFER_CAP = 256
_SEQ_WINDOW = 64
#: A sequence id this far or more ahead of the newest is a restarted sender, not a loss.
MAX_SEQ_GAP = 1024
#: This many packets in a row older than the last 64 ids: the sender restarted its count.
RESYNC_AFTER = 3
_SEQ_MOD = 1 << 32


@dataclass(frozen=True)
class UdpSpec:
    """``[udp]`` of a scenario with ``kind = "udp"`` (``docs/live-source.md``)."""

    #: Packet format: "hil" (the bench's own) or "beamng" (BeamNG's MotionSim).
    format: Literal["hil", "beamng"] = "hil"
    #: Address to listen on. Anything but a loopback address needs ``allow_remote = true`` and
    #: a non-empty ``allowed_senders``.
    address: str = "127.0.0.1"
    #: UDP port (0: any free port, for tests).
    port: int = 4444
    allow_remote: bool = False
    #: Sender IP addresses accepted (empty: any, on a loopback address only).
    allowed_senders: list[str] = field(default_factory=list)
    #: Playout delay: the input at bench time T is the stream at T - buffer_s, s.
    buffer_s: float = 0.03
    #: How long the newest sample is held before the input decays to rest, s.
    hold_s: float = 0.1
    #: Time constant of that decay, s.
    decay_tau_s: float = 0.3
    #: Time over which the input returns from rest to the stream after a loss, pause or stop, s.
    resume_ramp_s: float = 1.0
    #: Silence after which the stream counts as stopped (the next packet starts a new one), s.
    stop_s: float = 1.0
    #: Time over which a stopped stream's platform blends to neutral (``LiveStream.neutral_weight``), s.
    neutral_ramp_s: float = 0.8
    #: Silence after which the platform is parked (the run ends), s.
    park_after_s: float = 10.0
    #: Datagrams read at most per 1 ms tick.
    max_packets_per_tick: int = 16
    max_specific_force_mps2: float = 60.0
    max_angular_velocity_radps: float = 10.0
    #: Largest change of a specific force component from one accepted sample to the next, m/s2.
    spike_specific_force_mps2: float = 30.0
    #: Largest change of an angular velocity component from one accepted sample to the next, rad/s.
    spike_angular_velocity_radps: float = 5.0

    def __post_init__(self) -> None:
        try:
            addr = ipaddress.ip_address(self.address)
        except ValueError:
            raise ValueError(f"address: expected an IP address, found {self.address!r}") from None
        if addr.version != 4:
            raise ValueError(f"address: expected an IPv4 address, found {self.address!r}")
        if not addr.is_loopback:
            if not self.allow_remote:
                raise ValueError(f"address: {self.address!r} is not a loopback address; listening on it "
                                 "needs allow_remote = true and allowed_senders")
            if not self.allowed_senders:
                raise ValueError(f"allowed_senders: expected the sender addresses allowed on the "
                                 f"non-loopback address {self.address!r}, found none")
        for i, a in enumerate(self.allowed_senders):
            try:
                ipaddress.ip_address(a)
            except ValueError:
                raise ValueError(f"allowed_senders[{i}]: expected an IP address, found {a!r}") from None
        check_range("port", self.port, 0, 65535)
        check_range("buffer_s", self.buffer_s, 0.0, 1.0, unit="s")
        check_range("hold_s", self.hold_s, 0.0, 5.0, unit="s")
        check_range("decay_tau_s", self.decay_tau_s, 0.01, 10.0, unit="s")
        check_range("resume_ramp_s", self.resume_ramp_s, 0.01, 10.0, unit="s")
        check_range("stop_s", self.stop_s, 0.05, 60.0, unit="s")
        check_range("neutral_ramp_s", self.neutral_ramp_s, 0.05, 10.0, unit="s")
        check_range("park_after_s", self.park_after_s, self.stop_s, 3600.0, unit="s")
        check_range("max_packets_per_tick", self.max_packets_per_tick, 1, 1024)
        check_range("max_specific_force_mps2", self.max_specific_force_mps2, 1.0, 1000.0, unit="m/s2")
        check_range("max_angular_velocity_radps", self.max_angular_velocity_radps, 0.1, 100.0, unit="rad/s")
        check_range("spike_specific_force_mps2", self.spike_specific_force_mps2, 0.1, 1000.0, unit="m/s2")
        check_range("spike_angular_velocity_radps", self.spike_angular_velocity_radps, 0.01, 100.0, unit="rad/s")


def _receiver_counters() -> dict[str, int]:
    return {"datagrams": 0, "decoded": 0, **{k: 0 for k in ERROR_KINDS}, "foreign_sender": 0, "read_capped_ticks": 0,
            "discarded_before_start": 0}


class UdpReceiver:
    """The bound, non-blocking socket of a live run and its decoder (module docstring).

    :meth:`poll` reads at most ``limit`` datagrams and returns the decoded samples in arrival
    order; a datagram from a sender outside ``allowed_senders`` (when given), or one the decoder
    refuses, is counted in :attr:`counters` and dropped. ``port`` is the bound port.
    """

    def __init__(self, spec: UdpSpec, *, file: str | None = None):
        self.decoder = DECODERS[spec.format]
        self.allowed = frozenset(spec.allowed_senders)
        self.counters = _receiver_counters()
        self._buf = bytearray(self.decoder.max_bytes + 1)    # one byte more: an oversized datagram shows
        self._view = memoryview(self._buf)
        self._drops_at_close: int | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.bind((spec.address, spec.port))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"cannot listen on {spec.address}:{spec.port}: {exc.strerror}",
                              file=file, key="udp.port") from None
        self.address, self.port = self.sock.getsockname()

    def poll(self, limit: int) -> list[LiveSample]:
        out = []
        c = self.counters
        recv, buf, view, decode = self.sock.recvfrom_into, self._buf, self._view, self.decoder.decode
        for _ in range(limit):
            try:
                n, sender = recv(buf)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:                    # e.g. an ICMP error queued on the socket: not a packet
                continue
            c["datagrams"] += 1
            if self.allowed and sender[0] not in self.allowed:
                c["foreign_sender"] += 1
                continue
            try:
                out.append(decode(bytes(view[:n])))
            except PacketError as exc:
                c[exc.kind] += 1
                continue
            c["decoded"] += 1
        c["read_capped_ticks"] += 1
        return out

    def discard_pending(self, limit: int = 4096) -> int:
        """Read and drop, undecoded, what waits on the socket (at most ``limit`` datagrams): the
        backlog from before the run's first tick is stale, and a stream must not start its time
        base from it (``discarded_before_start``)."""
        n = 0
        for _ in range(limit):
            try:
                self.sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            n += 1
        self.counters["discarded_before_start"] += n
        return n

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped on this socket (its receive buffer full: a flood faster than
        the reads), from Linux's ``/proc/net/udp``; None where the system does not say. Read at
        the end of a run, not in the loop; after :meth:`close`, the count when it was closed."""
        if self.sock.fileno() < 0:
            return self._drops_at_close
        try:
            inode = os.fstat(self.sock.fileno()).st_ino
            with open("/proc/net/udp", encoding="ascii") as f:
                next(f)
                for line in f:
                    cols = line.split()
                    if len(cols) >= 13 and cols[9] == str(inode):
                        return int(cols[-1])
        except (OSError, ValueError, StopIteration):
            return None
        return None

    def close(self) -> None:
        if self.sock.fileno() >= 0:
            self._drops_at_close = self.kernel_drops()
        self.sock.close()


class LiveStream:
    """Samples in (:meth:`offer`), the cueing input out (:meth:`cue_input`); module docstring.

    Times are bench times, s: ``offer(sample, t_s)`` the time the sample was read,
    ``cue_input(t_s)`` the time the input is for (called once per cueing period ``period_s``).
    """

    def __init__(self, spec: UdpSpec, period_s: float):
        self.spec = spec
        self.period_s = float(period_s)
        self._decay = math.exp(-self.period_s / spec.decay_tau_s)
        self._ramp = self.period_s / spec.resume_ramp_s
        self.counters: dict[str, int] = {
            "accepted": 0, "lost": 0, "duplicate": 0, "reordered": 0, "stale_stamp": 0,
            "implausible_nonfinite": 0, "implausible_range": 0, "implausible_spike": 0,
            "paused_packets": 0, "pauses": 0, "stops": 0, "resumes": 0, "held_periods": 0,
            "decay_periods": 0, "parks": 0, "resyncs": 0, "neutral_blends": 0}
        self.gain = 0.0
        #: The neutral blend (:meth:`neutral_weight`): from, to, start time (s), length (s).
        self._blend = (1.0, 1.0, 0.0, 1.0)
        #: Bench times at which a blend to neutral began, s.
        self.neutral_blend_times_s: list[float] = []
        self.paused = False
        self.stopped = True              # no stream yet: the first packet starts one
        self._parked = False
        self._ever_started = False
        self._t: list[float] = []        # sender times of the accepted samples, increasing
        self._rows: list[tuple] = []
        self._offset = 0.0               # sender time - bench time at the stream's first sample
        self._last_seq: int | None = None
        self._seen = 0                   # bit i: seq last_seq - i arrived
        self._gaps = 0                   # bit i: seq last_seq - i was skipped and counted lost
        self._far_behind = 0             # packets in a row older than the window
        self._last_head: tuple | None = None
        self._spikes = 0
        self._last_arrival = 0.0         # bench time of the last packet (the run's start before any)
        self.last_input = REST

    # -- samples in ------------------------------------------------------------------------
    def offer(self, sample: LiveSample, t_s: float) -> bool:
        """Take one decoded sample read at bench time ``t_s``; True if it is accepted into the stream."""
        c = self.counters
        silence = t_s - self._last_arrival
        if not self.stopped and silence > self.spec.stop_s:
            self._stop()
        if self.stopped:
            self._start(sample, t_s)
        elif sample.seq is not None:
            order = self._in_order(sample.seq)
            if order == "drop":
                return False
            if order == "resync":                         # the sender restarted: a new time base
                self._t.clear()
                self._rows.clear()
                self._offset = (t_s if sample.stamp_s is None else sample.stamp_s) - t_s
        self._last_arrival = t_s
        if sample.paused:
            c["paused_packets"] += 1
            if not self.paused:
                c["pauses"] += 1
                self.paused = True
            return False
        self.paused = False
        head = sample.head
        if not self._plausible(head):
            return False
        stamp = t_s if sample.stamp_s is None else sample.stamp_s
        if self._t:
            newest = self._t[-1]
            if abs(stamp - newest) > self.spec.stop_s:      # the sender's clock jumped: a new time base
                c["resyncs"] += 1
                self._t.clear()
                self._rows.clear()
                self._offset = stamp - t_s
            elif stamp <= newest:
                if sample.stamp_s is None:                  # two arrivals in one tick: keep the later
                    self._rows[-1] = head
                    c["accepted"] += 1
                    return True
                c["stale_stamp"] += 1
                return False
        self._t.append(stamp)
        self._rows.append(head)
        if len(self._t) > _BUFFER_CAP:
            del self._t[0], self._rows[0]
        c["accepted"] += 1
        return True

    def _start(self, sample: LiveSample, t_s: float) -> None:
        """A new stream: a new time base and sequence (its first sample is offered as usual)."""
        if self.counters["accepted"] or self.counters["paused_packets"]:
            self.counters["resumes"] += 1
        self.stopped = False
        self._parked = False
        self._ever_started = True
        self._t.clear()
        self._rows.clear()
        self._offset = (t_s if sample.stamp_s is None else sample.stamp_s) - t_s
        self._last_seq = sample.seq
        self._seen, self._gaps = 1, 0
        self._far_behind = 0
        self._last_head = None
        self._spikes = 0

    def _stop(self) -> None:
        self.stopped = True
        self.paused = False
        self.counters["stops"] += 1

    def _in_order(self, seq: int) -> str:
        """Sequence bookkeeping of one packet: ``"new"`` (a later packet), ``"drop"`` (a duplicate
        or a late one) or ``"resync"`` (the sender restarted its count: a jump ahead of
        :data:`MAX_SEQ_GAP` or more, or :data:`RESYNC_AFTER` packets in a row far behind; counted
        ``resyncs``, not as losses)."""
        c = self.counters
        last = self._last_seq
        if last is None:
            self._last_seq, self._seen, self._gaps = seq, 1, 0
            return "new"
        ahead = (seq - last) % _SEQ_MOD
        if ahead == 0:
            c["duplicate"] += 1
            return "drop"
        if ahead < _SEQ_MOD // 2:
            if ahead >= MAX_SEQ_GAP:
                return self._resync(seq)
            c["lost"] += ahead - 1                    # the ones skipped are lost (for now)
            window = (1 << _SEQ_WINDOW) - 1
            self._seen = ((self._seen << ahead) | 1) & window
            self._gaps = ((self._gaps << ahead) | (((1 << (ahead - 1)) - 1) << 1)) & window
            self._last_seq = seq
            self._far_behind = 0
            return "new"
        behind = _SEQ_MOD - ahead
        if behind < _SEQ_WINDOW:
            if self._seen >> behind & 1:
                c["duplicate"] += 1
            else:
                c["reordered"] += 1
                self._seen |= 1 << behind
                if self._gaps >> behind & 1:          # it was counted lost when the gap opened
                    c["lost"] -= 1
                    self._gaps &= ~(1 << behind)
            return "drop"
        self._far_behind += 1
        if self._far_behind >= RESYNC_AFTER:
            return self._resync(seq)
        c["reordered"] += 1
        return "drop"

    def _resync(self, seq: int) -> str:
        self.counters["resyncs"] += 1
        self._last_seq, self._seen, self._gaps, self._far_behind = seq, 1, 0, 0
        return "resync"

    def _plausible(self, head: tuple) -> bool:
        c, sp = self.counters, self.spec
        if not all(map(math.isfinite, head)):
            c["implausible_nonfinite"] += 1
            return False
        fmax, wmax = sp.max_specific_force_mps2, sp.max_angular_velocity_radps
        if any(abs(v) > fmax for v in head[:3]) or any(abs(v) > wmax for v in head[3:]):
            c["implausible_range"] += 1
            return False
        last = self._last_head
        if last is not None:
            df, dw = sp.spike_specific_force_mps2, sp.spike_angular_velocity_radps
            jump = (any(abs(a - b) > df for a, b in zip(head[:3], last[:3]))
                    or any(abs(a - b) > dw for a, b in zip(head[3:], last[3:])))
            if jump:
                self._spikes += 1
                if self._spikes < SPIKE_ACCEPT_AFTER:
                    c["implausible_spike"] += 1
                    return False
        self._spikes = 0
        self._last_head = head
        return True

    # -- the cueing input out ---------------------------------------------------------------
    def cue_input(self, t_s: float) -> tuple:
        """The six head-motion values of the cueing input at bench time ``t_s`` (module docstring)."""
        c = self.counters
        if not self.stopped and t_s - self._last_arrival > self.spec.stop_s:
            self._stop()
        tau = t_s + self._offset - self.spec.buffer_s
        times, rows = self._t, self._rows
        fresh = bool(times) and not self.paused and not self.stopped and tau - times[-1] <= self.spec.hold_s
        if fresh:
            self.gain = min(1.0, self.gain + self._ramp)
            if tau > times[-1]:
                c["held_periods"] += 1
        else:
            self.gain *= self._decay
            c["decay_periods"] += self.gain > 0.0
        if not times:
            x = REST
        elif len(times) == 1 or tau >= times[-1]:
            x = rows[-1]
        elif tau <= times[0]:
            x = rows[0]
        else:
            j = len(times) - 1
            while times[j - 1] > tau:
                j -= 1
            # keep one sample before the bracket: the playout time only moves forward
            if j > 2:
                del times[:j - 2], rows[:j - 2]
                j = 2
            cols = np.array(rows[j - 1:j + 1], dtype=float).T
            x = tuple(float(v) for v in interp_columns(tau, np.array(times[j - 1:j + 1]), cols))
        g = self.gain
        self.last_input = tuple(r + g * (v - r) for r, v in zip(REST, x))
        return self.last_input

    def neutral_weight(self, t_s: float) -> float:
        """The share of the cueing's pose the platform is set to at bench time ``t_s`` (1: all of
        it, 0: neutral; module docstring): towards 0 over ``neutral_ramp_s`` once a stream has
        stopped, back towards 1 over ``resume_ramp_s`` once a new one runs, each a quintic
        smoothstep from the weight where it turned (``t_s`` non-decreasing; call it after
        :meth:`cue_input`, which notices a stop)."""
        w_from, w_to, t0, length = self._blend
        u = min(max((t_s - t0) / length, 0.0), 1.0)
        w = w_from + (w_to - w_from) * u * u * u * (10.0 + u * (6.0 * u - 15.0))
        to = 0.0 if self.stopped and self._ever_started else 1.0
        if to != w_to:
            if to == 0.0:
                self.counters["neutral_blends"] += 1
                self.neutral_blend_times_s.append(float(t_s))
            self._blend = (w, to, t_s, self.spec.neutral_ramp_s if to == 0.0 else self.spec.resume_ramp_s)
        return w

    def should_park(self, t_s: float) -> bool:
        """True once per silence longer than ``park_after_s`` after a stream (the platform is
        parked then). Before the first packet the platform waits at neutral: a sender that has
        not started yet is not a stream that stopped."""
        if (self._parked or not self._ever_started
                or t_s - self._last_arrival <= self.spec.park_after_s):
            return False
        self._parked = True
        self.counters["parks"] += 1
        return True

    def start_clock(self, t_s: float) -> None:
        """The run starts at bench time ``t_s``: silence is counted from here."""
        self._last_arrival = t_s


def write_recording(path: str | Path, times_s: np.ndarray, rows: np.ndarray, comment: str = "") -> Path:
    """A telemetry CSV (:data:`RECORD_COLUMNS`) of a live run's cueing input and its units sidecar
    (``<name>.units.json``). Every value is written with ``repr`` (shortest round trip), so
    :class:`hil.scenario.scenarios.Telemetry` reads back the same floats: on the recorded tick
    grid its interpolation returns them exactly, and a telemetry replay of the file feeds the
    cueing the same input bit for bit."""
    path = Path(path)
    lines = [f"# {line}" for line in comment.splitlines()]
    lines.append("# Frame E, SI units, x fwd, y right, z down.")
    lines.append(",".join(RECORD_COLUMNS))
    for t, row in zip(times_s.tolist(), rows.tolist()):
        lines.append(",".join(map(repr, [t, *row])))
    path.write_text("\n".join(lines) + "\n")
    path.with_name(path.stem + ".units.json").write_text(
        json.dumps({c: unit_from_name(c) for c in RECORD_COLUMNS}, indent=1) + "\n")
    return path
