"""Fault injection: link, FMU and cueing faults, reproducible from a seed (``docs/faults.md``).

The injector is a master :class:`~hil.cosim.master.Manipulator`: at the start of every tick it
draws that tick's faults. It never touches the bench: the wrappers of
:mod:`hil.bench.manipulators` stand in for the link, the FMU slaves and the cueing algorithm and
ask it, at these points of a tick::

    before_tick(tick, t_s)                  start of every tick (as Manipulator.before_step)
    fmu_fault("vehicle", tick)              before the vehicle FMU step   -> None | error | discard | nan
    cueing_fault(tick)                      before a cueing step          -> None | exception | overrun |
                                                                             qp_infeasible | qp_status
    frames = tx_frames(tick, frames)        bench -> node frames after encoding, before sending
    for m in frames:                        one call per frame, in order:
        if bus_error(tick): count a send error (frame lost)  else: send m
    fmu_fault("platform", tick)             before the platform FMU step
    force_offset_N(tick)                    the platform's reported leg forces, read after its step
    operator_requests(tick)                 before the link's step: the operator's commands due
    counts()                                at the end, for summary.json (see :meth:`summary`)

Link pipeline of :meth:`FaultInjector.tx_frames` (per frame of the tick, in order)::

    silence (t >= silence_from_s: nothing at all, held frames discarded too)
    -> stuck counter (counter nibble rewritten to a constant, CRC re-sealed: only the counter
       check can catch it)
    -> drop (bursts, then probability) -> corrupt (1..3 distinct bit flips anywhere in the 8 data
       bytes; CRC-8 0x1D has Hamming distance 3 on these frames: it detects every 1- and 2-bit error
       but misses about 0.5 % of 3-bit patterns, so a 3-bit pattern the CRC would miss is cut to its
       first two flips: every corrupted frame fails the CRC check)
    -> duplicate (an identical copy right after) -> reorder (the two setpoint frames swap, or this
       pair goes out after the next pair) -> delay (held ``delay_ms``, released in order; what is
       still held when the delay window ends is released at once, ahead of that tick's frames)
    -> forge (another sender on the bus: one forged frame, at a random place between the tick's
       frames; garbage that fails the E2E check, or a frame with a valid E2E CRC)

Randomness is a pure function of ``(seed, tick)``: one ``numpy`` Generator, seeded once, draws a
fixed block of uniforms per tick (in blocks of :data:`BLOCK_TICKS` ticks, in tick order), whatever
frames pass. Random link faults act only inside ``[random_from_s, random_until_s)``. Time is
``tick * dt_s``; a fault "at t" fires at the first call whose tick starts at or after ``t``.

What a correct node must reject of the frames that reach the bus is not predicted here: the tests
run an independent model receiver (``tests/fault_model.py``) on the frames of the run's CAN log and
compare it with the node's ``platform_node.frames_rejected``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, Mapping, Sequence

import can
import numpy as np

from hil.config import from_dict, is_finite_number, to_dict
from hil.errors import ConfigError
from hil.can import LinkCodec
from hil.cosim.master import Manipulator

__all__ = ["Burst", "LinkFaults", "VehicleFaults", "PlatformFaults", "CueingFaults", "FaultsParams",
           "FaultInjector", "KINDS", "QP_FAULT_STATUS", "FMU_FAULTS", "CUEING_FAULTS",
           "OperatorCommands", "OPERATOR_REQUESTS"]

#: Every injected-fault kind that :meth:`FaultInjector.counts` reports (all present, 0 if unused).
KINDS = ("drop", "drop_burst", "delay", "duplicate", "reorder", "corrupt", "stuck_counter", "silence",
         "bus_error", "forge", "vehicle_error", "vehicle_discard", "vehicle_nan", "platform_error",
         "platform_discard", "platform_nan", "platform_force", "cueing_exception", "cueing_overrun",
         "cueing_qp_infeasible", "cueing_qp_status", "operator_engage", "operator_park", "operator_estop",
         "operator_reset")
FMU_FAULTS = ("error", "discard", "nan")
CUEING_FAULTS = ("exception", "overrun", "qp_infeasible", "qp_status")
#: The node commands an operator can schedule (``[faults.operator]``), in the DBC's ``Request`` names.
OPERATOR_REQUESTS = ("engage", "park", "estop", "reset")
#: The PIQP status a QP fault stands for (the MPC's non-solved path; names of ``piqp.PIQP_*``).
QP_FAULT_STATUS = {"qp_infeasible": "PIQP_PRIMAL_INFEASIBLE", "qp_status": "PIQP_MAX_ITER_REACHED"}

#: Frame slots with their own random draws per tick (frame i uses slot i mod SLOTS).
SLOTS = 4
#: Uniforms per frame slot: drop, duplicate, corrupt, number of flips, three bit positions.
_PER_SLOT = 7
#: bus_error calls with their own draws per tick (call j uses j mod BUS_SLOTS).
BUS_SLOTS = 8
_COL_REORDER = 0
_COL_SLOT = 1
_COL_BUS = _COL_SLOT + SLOTS * _PER_SLOT
_COLS = _COL_BUS + BUS_SLOTS
#: Uniforms per tick of the forger (its own generator): probability, place, id, other id, length,
#: counter, 8 data bytes.
_FORGE_COLS = 14
#: Ticks of uniforms drawn at once (a pure function of the seed: blocks are drawn in tick order).
BLOCK_TICKS = 1000
_NEVER = sys.maxsize


# ---------------------------------------------------------------------------------------------
# Schema ([faults] table)
# ---------------------------------------------------------------------------------------------

def _bad(key: str, detail: str) -> None:
    raise ConfigError(detail, key=key)


def _prob(key: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
        _bad(key, f"expected a number in [0, 1], found {v!r}")


def _time(key: str, v: float | None) -> None:
    if v is not None and not (is_finite_number(v) and v >= 0.0):
        _bad(key, f"expected a time >= 0 s, found {v!r}")


def _dur(key: str, v: float | None) -> None:
    if v is not None and not (is_finite_number(v) and v > 0.0):
        _bad(key, f"expected a duration > 0 s, found {v!r}")


def _times(v: float | Sequence[float] | None) -> tuple[float, ...]:
    if v is None:
        return ()
    if isinstance(v, (int, float)):
        return (float(v),)
    return tuple(v)


@dataclass(frozen=True)
class Burst:
    """A time window ``[start_s, start_s + duration_s)`` (both required), s."""

    start_s: float | None = None
    duration_s: float | None = None


def _check_bursts(key: str, bursts: Sequence[Burst]) -> None:
    for i, b in enumerate(bursts):
        if not isinstance(b, Burst):
            _bad(f"{key}[{i}]", f"expected a table {{start_s = ..., duration_s = ...}}, found {b!r}")
        for name in ("start_s", "duration_s"):
            if getattr(b, name) is None:
                _bad(f"{key}[{i}].{name}", "missing (a burst needs start_s and duration_s)")
        _time(f"{key}[{i}].start_s", b.start_s)
        _dur(f"{key}[{i}].duration_s", b.duration_s)


@dataclass(frozen=True)
class LinkFaults:
    """``[faults.link]``: faults of the bench -> node frames (all off by default).

    Attributes
    ----------
    random_from_s, random_until_s : float, float or None
        Window of the probability faults (drop, duplicate, reorder, corrupt, bus error), s;
        ``None``: to the end. Keep the first ticks clean so the engage command gets through.
    drop_probability : float
        Each frame is lost with this probability.
    drop_bursts : tuple of Burst
        Every frame inside a burst is lost.
    delay_ms : float
        Frames inside ``[delay_start_s, delay_start_s + delay_duration_s)`` are held this long
        (a whole number of ticks), then released in order; ``delay_duration_s`` None: to the end.
    duplicate_probability : float
        A frame is followed by an identical copy (same counter: a correct node rejects it).
    reorder_probability : float
        Per call with a setpoint pair: ``reorder_mode = "within_pair"`` swaps the two frames
        (harmless: each id has its own counter); ``"with_previous_pair"`` holds the pair and sends it
        after the next pair, so a pair arrives after its successor (a stale counter).
    corrupt_probability : float
        Fraction of frames with 1..3 distinct random bit flips in the 8 data bytes.
    stuck_counter_start_s, stuck_counter_duration_s : float or None
        Inside this window every frame id keeps the counter of its first frame in the window; the
        CRC is re-sealed (duration None: to the end).
    silence_from_s : float or None
        From this time on no frame at all reaches the bus.
    bus_error_probability : float
        Each send fails as a python-can ``CanError`` would (the frame is lost).
    bus_error_bursts : tuple of Burst
        Every send inside a burst fails.
    forge_probability : float
        Per tick (inside the random window), one forged frame from another sender goes onto the bus
        at a random place between the bench's frames of that tick.
    forge_ids : tuple of int
        Identifiers of the forged frames (11-bit); empty: each forged frame is on one of the two
        setpoint ids, the command id or a random other 11-bit id, a quarter of the time each.
    forge_crc : "wrong" or "valid"
        ``"wrong"``: random length 0..8 and random bytes; an 8-byte frame on an id of the DBC never
        carries its E2E CRC (garbage the node must reject). ``"valid"``: 8 random bytes with a
        random alive counter, sealed with the id's E2E CRC (a forgery the CRC cannot catch; the
        node's counter, value and motion limits must).
        Forged frames go out through the bench's endpoint (its CAN log, frame counts and bus load
        include them; a bus error can lose one like any frame).
    """

    _key: ClassVar[str] = "faults.link"

    random_from_s: float = 0.0
    random_until_s: float | None = None
    drop_probability: float = 0.0
    drop_bursts: tuple[Burst, ...] = ()
    delay_ms: float = 0.0
    delay_start_s: float = 0.0
    delay_duration_s: float | None = None
    duplicate_probability: float = 0.0
    reorder_probability: float = 0.0
    reorder_mode: Literal["within_pair", "with_previous_pair"] = "within_pair"
    corrupt_probability: float = 0.0
    stuck_counter_start_s: float | None = None
    stuck_counter_duration_s: float | None = None
    silence_from_s: float | None = None
    bus_error_probability: float = 0.0
    bus_error_bursts: tuple[Burst, ...] = ()
    forge_probability: float = 0.0
    forge_ids: tuple[int, ...] = ()
    forge_crc: Literal["wrong", "valid"] = "wrong"

    def __post_init__(self) -> None:
        k = self._key
        object.__setattr__(self, "drop_bursts", tuple(self.drop_bursts))
        object.__setattr__(self, "forge_ids", tuple(self.forge_ids))
        for i, fid in enumerate(self.forge_ids):
            if isinstance(fid, bool) or not isinstance(fid, int) or not 0 <= fid <= 0x7FF:
                _bad(f"{k}.forge_ids[{i}]", f"expected an 11-bit CAN identifier 0..2047, found {fid!r}")
        if self.forge_crc not in ("wrong", "valid"):
            _bad(f"{k}.forge_crc", f"expected 'wrong' or 'valid', found {self.forge_crc!r}")
        object.__setattr__(self, "bus_error_bursts", tuple(self.bus_error_bursts))
        for name in ("drop_probability", "duplicate_probability", "reorder_probability",
                     "corrupt_probability", "bus_error_probability", "forge_probability"):
            _prob(f"{k}.{name}", getattr(self, name))
        for name in ("random_from_s", "random_until_s", "delay_start_s", "stuck_counter_start_s",
                     "silence_from_s"):
            _time(f"{k}.{name}", getattr(self, name))
        _dur(f"{k}.delay_duration_s", self.delay_duration_s)
        _dur(f"{k}.stuck_counter_duration_s", self.stuck_counter_duration_s)
        if not (is_finite_number(self.delay_ms) and self.delay_ms >= 0):
            _bad(f"{k}.delay_ms", f"expected a delay >= 0 ms, found {self.delay_ms!r}")
        if self.random_until_s is not None and self.random_until_s <= self.random_from_s:
            _bad(f"{k}.random_until_s", f"expected a time after random_from_s = {self.random_from_s} s, "
                 f"found {self.random_until_s}")
        if self.stuck_counter_duration_s is not None and self.stuck_counter_start_s is None:
            _bad(f"{k}.stuck_counter_duration_s", "set stuck_counter_start_s too (the window's start)")
        if self.reorder_mode not in ("within_pair", "with_previous_pair"):
            _bad(f"{k}.reorder_mode", f"expected 'within_pair' or 'with_previous_pair', found {self.reorder_mode!r}")
        _check_bursts(f"{k}.drop_bursts", self.drop_bursts)
        _check_bursts(f"{k}.bus_error_bursts", self.bus_error_bursts)

    def setpoint_losing_keys(self) -> list[str]:
        """The configured keys whose faults lose, hold back or corrupt bench frames (drop, delay,
        reorder with the previous pair, corrupt, stuck counter, silence, bus error): a node that
        is lock-stepped to the bench's valid setpoint pairs cannot answer such a period."""
        keys = [name for name in ("drop_probability", "drop_bursts", "delay_ms", "corrupt_probability",
                                  "stuck_counter_start_s", "silence_from_s", "bus_error_probability",
                                  "bus_error_bursts") if getattr(self, name) not in (0, 0.0, (), None)]
        if self.reorder_probability and self.reorder_mode == "with_previous_pair":
            keys.append("reorder_probability")
        return keys

    @property
    def active(self) -> bool:
        """Any link fault configured."""
        return bool(self.drop_probability or self.drop_bursts or self.delay_ms or self.duplicate_probability
                    or self.reorder_probability or self.corrupt_probability or self.bus_error_probability
                    or self.bus_error_bursts or self.stuck_counter_start_s is not None
                    or self.silence_from_s is not None or self.forge_probability)


@dataclass(frozen=True)
class FmuFaults:
    """``[faults.vehicle]`` / ``[faults.platform]``: step faults of one FMU (a time or times, s).

    Attributes
    ----------
    error_at_s, discard_at_s, nan_at_s : float or tuple of float
        The FMU step at (the first tick at or after) each time returns Error / returns Discard /
        gives NaN outputs.
    discard_attempts : int
        Step attempts at one discard time that return Discard: 1 = the bench's retry with two half
        steps succeeds; 2 = the retry fails too (the bench then treats it as Error).
    """

    _key: ClassVar[str] = "faults.fmu"

    error_at_s: float | tuple[float, ...] = ()
    discard_at_s: float | tuple[float, ...] = ()
    nan_at_s: float | tuple[float, ...] = ()
    discard_attempts: int = 1

    def __post_init__(self) -> None:
        for name in ("error_at_s", "discard_at_s", "nan_at_s"):
            object.__setattr__(self, name, _times(getattr(self, name)))
            for i, t in enumerate(getattr(self, name)):
                _time(f"{self._key}.{name}" + (f"[{i}]" if len(getattr(self, name)) > 1 else ""), t)
        if not (isinstance(self.discard_attempts, int) and 1 <= self.discard_attempts <= 2):
            _bad(f"{self._key}.discard_attempts", f"expected 1 or 2, found {self.discard_attempts!r}")

    def events(self) -> list[tuple[float, str]]:
        """``(t_s, kind)`` of every configured fault, sorted by time."""
        return sorted((t, kind) for kind in FMU_FAULTS for t in getattr(self, f"{kind}_at_s"))


@dataclass(frozen=True)
class VehicleFaults(FmuFaults):
    """``[faults.vehicle]``, see :class:`FmuFaults`."""

    _key: ClassVar[str] = "faults.vehicle"


@dataclass(frozen=True)
class PlatformFaults(FmuFaults):
    """``[faults.platform]``: the step faults of :class:`FmuFaults`, and a fault of the leg
    forces the platform reports (a load-cell or drive-current fault, or an external load: what
    the node's force supervision must catch).

    Attributes
    ----------
    force_offset_N : float
        Added to the reported force of each leg of ``force_offset_legs`` inside the bursts, N.
    force_offset_legs : tuple of int
        The legs (1..6) whose reported force is offset.
    force_offset_bursts : tuple of Burst
        The windows ``[start_s, start_s + duration_s)`` of the offset (ticks whose platform
        step starts inside a window: the forces read after that step).
    """

    _key: ClassVar[str] = "faults.platform"

    force_offset_N: float = 0.0
    force_offset_legs: tuple[int, ...] = (1,)
    force_offset_bursts: tuple[Burst, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        k = self._key
        object.__setattr__(self, "force_offset_legs", tuple(self.force_offset_legs))
        object.__setattr__(self, "force_offset_bursts", tuple(self.force_offset_bursts))
        if not (is_finite_number(self.force_offset_N) and abs(self.force_offset_N) <= 1e6):
            _bad(f"{k}.force_offset_N", f"expected a force of at most 1e6 N in magnitude, found {self.force_offset_N!r}")
        legs = self.force_offset_legs
        for i, leg in enumerate(legs):
            if isinstance(leg, bool) or not isinstance(leg, int) or not 1 <= leg <= 6:
                _bad(f"{k}.force_offset_legs[{i}]", f"expected a leg 1..6, found {leg!r}")
        if not legs or len(set(legs)) != len(legs):
            _bad(f"{k}.force_offset_legs", f"expected distinct legs 1..6, found {list(legs)}")
        _check_bursts(f"{k}.force_offset_bursts", self.force_offset_bursts)
        if self.force_offset_bursts and not self.force_offset_N:
            _bad(f"{k}.force_offset_N", "expected a nonzero offset with force_offset_bursts, found 0")

    @property
    def force_active(self) -> bool:
        """A leg-force fault is configured."""
        return bool(self.force_offset_bursts)


@dataclass(frozen=True)
class CueingFaults:
    """``[faults.cueing]``: faults of the cueing step (a time or times, s, each fires once).

    Attributes
    ----------
    exception_at_s : the cueing step raises.
    overrun_at_s : the step takes longer than its period (the setpoint is held for that period).
    qp_infeasible_at_s : the MPC's QP reports primal infeasibility.
    qp_status_at_s : the MPC's QP returns another non-solved status (max iterations).
    """

    _key: ClassVar[str] = "faults.cueing"

    exception_at_s: float | tuple[float, ...] = ()
    overrun_at_s: float | tuple[float, ...] = ()
    qp_infeasible_at_s: float | tuple[float, ...] = ()
    qp_status_at_s: float | tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for kind in CUEING_FAULTS:
            name = f"{kind}_at_s"
            object.__setattr__(self, name, _times(getattr(self, name)))
            for i, t in enumerate(getattr(self, name)):
                _time(f"{self._key}.{name}" + (f"[{i}]" if len(getattr(self, name)) > 1 else ""), t)

    def events(self) -> list[tuple[float, str]]:
        """``(t_s, kind)`` of every configured fault, sorted by time."""
        return sorted((t, kind) for kind in CUEING_FAULTS for t in getattr(self, f"{kind}_at_s"))


@dataclass(frozen=True)
class OperatorCommands:
    """``[faults.operator]``: an operator's node commands at given times (a time or times, s).

    Each is sent once, as the DBC's ``Command`` frame, at the first tick at or after its time,
    ahead of that tick's setpoints (several at one time: in the order engage, park, estop,
    reset). Unlike the live console's Park and E-stop they do not end the run: the bench keeps
    cueing and streaming, so an ``estop`` then ``reset`` then ``engage`` re-engages the platform
    (through the node's engage ramp, ``node.engage_ramp_s``).

    Attributes
    ----------
    engage_at_s, park_at_s, estop_at_s, reset_at_s : float or tuple of float
    """

    _key: ClassVar[str] = "faults.operator"

    engage_at_s: float | tuple[float, ...] = ()
    park_at_s: float | tuple[float, ...] = ()
    estop_at_s: float | tuple[float, ...] = ()
    reset_at_s: float | tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for kind in OPERATOR_REQUESTS:
            name = f"{kind}_at_s"
            object.__setattr__(self, name, _times(getattr(self, name)))
            for i, t in enumerate(getattr(self, name)):
                _time(f"{self._key}.{name}" + (f"[{i}]" if len(getattr(self, name)) > 1 else ""), t)

    def events(self) -> list[tuple[float, int, str]]:
        """``(t_s, order, request)`` of every scheduled command, sorted by time, then request order."""
        return sorted((t, i, kind) for i, kind in enumerate(OPERATOR_REQUESTS) for t in getattr(self, f"{kind}_at_s"))


@dataclass(frozen=True)
class FaultsParams:
    """The ``[faults]`` table (everything off by default). Build it with :meth:`from_table`.

    Attributes
    ----------
    seed : int
        Seed of the injector's random draws (>= 0).
    link, vehicle, platform, cueing, operator : sub-tables, see :class:`LinkFaults`,
        :class:`FmuFaults`, :class:`CueingFaults`, :class:`OperatorCommands`.
    """

    seed: int = 0
    link: LinkFaults = field(default_factory=LinkFaults)
    vehicle: VehicleFaults = field(default_factory=VehicleFaults)
    platform: PlatformFaults = field(default_factory=PlatformFaults)
    cueing: CueingFaults = field(default_factory=CueingFaults)
    operator: OperatorCommands = field(default_factory=OperatorCommands)

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            _bad("faults.seed", f"expected an integer >= 0, found {self.seed!r}")

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None, file: str | None = None) -> "FaultsParams":
        """Build from the ``[faults]`` table (``BenchConfig.faults``); errors name ``file`` and the key.

        Raises
        ------
        ConfigError
            Unknown key (with the near miss), wrong type, or a value out of range, e.g.
            ``faults.link.drop_probability: expected a number in [0, 1], found 1.5``.
        """
        try:
            return from_dict(cls, table or {}, key="faults", file=file)
        except ConfigError as exc:
            if exc.file is None and file is not None:
                detail = str(exc)[len(exc.key) + 2:] if exc.key else str(exc)
                raise ConfigError(detail, file=file, key=exc.key) from None
            raise

    @property
    def enabled(self) -> bool:
        """Any fault configured."""
        return bool(self.link.active or self.vehicle.events() or self.platform.events() or self.cueing.events()
                    or self.platform.force_active or self.operator.events())

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)


# ---------------------------------------------------------------------------------------------
# The injector
# ---------------------------------------------------------------------------------------------

class FaultInjector(Manipulator):
    """Injects the faults of a :class:`FaultsParams`, deterministically; see the module docstring.

    Parameters
    ----------
    params : FaultsParams
    dt_s : float
        The master's base step, s (fault times become ticks: ``t = tick * dt_s``).
    seed : int, optional
        Seed of the random draws (default ``params.seed``).
    codec : LinkCodec, optional
        For frame ids and the E2E CRC (default: the packaged DBC).
    """

    def __init__(self, params: FaultsParams | None = None, dt_s: float = 0.001, seed: int | None = None, *,
                 codec: LinkCodec | None = None):
        self.params = p = params or FaultsParams()
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ConfigError(f"expected dt_s > 0 s, found {dt_s!r}", key="run.dt_s")
        self.dt_s = float(dt_s)
        self.seed = p.seed if seed is None else int(seed)
        self._rng = np.random.default_rng(self.seed)
        self.codec = codec or LinkCodec()
        L = p.link
        self._link_on = L.active
        tk = self.tick_at
        self._rand_from = tk(L.random_from_s)
        self._rand_until = _NEVER if L.random_until_s is None else tk(L.random_until_s)
        self._p_drop, self._p_dup = L.drop_probability, L.duplicate_probability
        self._p_corrupt, self._p_reorder, self._p_bus = L.corrupt_probability, L.reorder_probability, \
            L.bus_error_probability
        self._random = bool(self._p_drop or self._p_dup or self._p_corrupt or self._p_reorder or self._p_bus)
        self._drop_windows = [self._window(b.start_s, b.duration_s) for b in L.drop_bursts]
        self._bus_windows = [self._window(b.start_s, b.duration_s) for b in L.bus_error_bursts]
        self._bus_on = bool(self._p_bus or self._bus_windows)
        d = L.delay_ms * 1e-3 / self.dt_s
        if abs(d - round(d)) > 1e-6:
            raise ConfigError(f"expected a whole number of {self.dt_s * 1e3:g} ms ticks, found {L.delay_ms} ms",
                              key="faults.link.delay_ms")
        self._delay_ticks = int(round(d))
        self._delay_window = self._window(L.delay_start_s, L.delay_duration_s) if self._delay_ticks else (0, 0)
        self._stuck_window = (self._window(L.stuck_counter_start_s, L.stuck_counter_duration_s)
                              if L.stuck_counter_start_s is not None else (0, 0))
        self._silence = _NEVER if L.silence_from_s is None else tk(L.silence_from_s)
        self._reorder_prev = L.reorder_mode == "with_previous_pair"
        c = self.codec
        self._sp_ids = tuple(c.setpoint_ids)
        # the forger: its own generator, so the other faults' draws do not depend on it
        self._p_forge = L.forge_probability
        self._forge_ids = L.forge_ids
        self._forge_valid = L.forge_crc == "valid"
        self._forge_rng = np.random.default_rng([self.seed, 1])
        self._forge_block: list[list[float]] = []
        self._forge_block_start = 0
        self._forge_next = 0
        self._forge_row: list[float] | None = None
        self._fmu_events = {"vehicle": [(tk(t), k) for t, k in p.vehicle.events()],
                            "platform": [(tk(t), k) for t, k in p.platform.events()]}
        self._fmu_next = {"vehicle": 0, "platform": 0}
        self._discard_attempts = {"vehicle": p.vehicle.discard_attempts, "platform": p.platform.discard_attempts}
        self._discarding: dict[str, int] = {}
        self._force_windows = [self._window(b.start_s, b.duration_s) for b in p.platform.force_offset_bursts]
        self._force_offset = float(p.platform.force_offset_N)
        #: The legs (0-based) whose reported force :meth:`force_offset_N` offsets.
        self.force_offset_legs = tuple(leg - 1 for leg in p.platform.force_offset_legs)
        self._cue_events = [(tk(t), k) for t, k in p.cueing.events()]
        self._cue_next = 0
        self._operator_events = [(tk(t), kind) for t, _, kind in p.operator.events()]
        self._operator_next = 0
        self._counts = {k: 0 for k in KINDS}
        self._force_tick = -1
        # per-tick state
        self._tick = -1
        self._block: list[list[float]] | None = None
        self._block_start = 0
        self._block_next = 0
        self._row: list[float] | None = None
        self._bus_k = 0
        # link state
        self._held: list[tuple[int, can.Message]] = []      # delay queue (release tick, frame), FIFO
        self._reorder_held: list[can.Message] = []
        self._stuck: dict[int, int] = {}

    # -- time ---------------------------------------------------------------------------------

    def tick_at(self, t_s: float) -> int:
        """The first tick whose start time ``tick * dt_s`` is at or after ``t_s``."""
        x = t_s / self.dt_s
        k = round(x)
        return int(k) if abs(k - x) <= 1e-6 else int(math.ceil(x))

    def _window(self, start_s: float, duration_s: float | None) -> tuple[int, int]:
        k0 = self.tick_at(start_s)
        return k0, (_NEVER if duration_s is None else self.tick_at(start_s + duration_s))

    def _advance(self, tick: int) -> None:
        if tick == self._tick:
            return
        if tick < self._tick:
            raise ValueError(f"FaultInjector: tick must not decrease, got {tick} after {self._tick}")
        self._tick = tick
        self._bus_k = 0
        self._row = None
        if self._random:
            while tick >= self._block_next:            # blocks in tick order: a function of (seed, tick)
                self._block_start = self._block_next
                self._block = self._rng.random((BLOCK_TICKS, _COLS)).tolist()
                self._block_next += BLOCK_TICKS
            if self._rand_from <= tick < self._rand_until:
                self._row = self._block[tick - self._block_start]
        self._forge_row = None
        if self._p_forge:
            while tick >= self._forge_next:
                self._forge_block_start = self._forge_next
                self._forge_block = self._forge_rng.random((BLOCK_TICKS, _FORGE_COLS)).tolist()
                self._forge_next += BLOCK_TICKS
            row = self._forge_block[tick - self._forge_block_start]
            if self._rand_from <= tick < self._rand_until and row[0] < self._p_forge:
                self._forge_row = row

    # -- the Manipulator ------------------------------------------------------------------------

    def before_tick(self, tick: int, t_s: float = 0.0) -> None:
        """Start of a tick: draw this tick's uniforms (``t_s`` is not used: time is ``tick*dt_s``)."""
        self._advance(int(tick))

    before_step = before_tick

    @property
    def tick(self) -> int:
        """The current tick (the last one :meth:`before_tick` started)."""
        return self._tick

    # -- link -----------------------------------------------------------------------------------

    def tx_frames(self, tick: int, frames: Sequence[can.Message]) -> list[can.Message]:
        """The frames to send this tick instead of ``frames`` (bench -> node, encoded, not yet sent).

        Call it every tick (an empty list when nothing is due) so delayed frames are released on
        time; then call :meth:`bus_error` once per returned frame, in order. The input frames are
        not modified (faulted frames are new ``can.Message`` objects).
        """
        self._advance(int(tick))
        if not self._link_on:
            return list(frames)
        k = self._tick
        n = self._counts
        if k >= self._silence:
            n["silence"] += len(frames) + len(self._held) + len(self._reorder_held)
            self._held.clear()
            self._reorder_held.clear()
            return []
        row = self._row
        s0, s1 = self._stuck_window
        out: list[can.Message] = []
        for i, m in enumerate(frames):
            if s0 <= k < s1:
                m = self._stick(m)
            if any(a <= k < b for a, b in self._drop_windows):
                n["drop_burst"] += 1
                continue
            c = _COL_SLOT + (i % SLOTS) * _PER_SLOT
            if row is not None and row[c] < self._p_drop:
                n["drop"] += 1
                continue
            if row is not None and row[c + 2] < self._p_corrupt:
                m = self._flip(m, row[c + 3:c + 7])
                n["corrupt"] += 1
            out.append(m)
            if row is not None and row[c + 1] < self._p_dup:
                out.append(_copy(m))
                n["duplicate"] += 1
        if self._reorder_held:
            if out:
                out.extend(self._reorder_held)
                self._reorder_held = []
        elif row is not None and row[_COL_REORDER] < self._p_reorder:
            out = self._reorder(out)
        d0, d1 = self._delay_window
        if self._held or d0 <= k < d1:
            if d0 <= k < d1:
                due = 0
                while due < len(self._held) and self._held[due][0] <= k:
                    due += 1
                released = [f for _, f in self._held[:due]]
                del self._held[:due]
                self._held.extend((k + self._delay_ticks, f) for f in out)
                n["delay"] += len(out)
                out = released
            else:                                       # the window is over: release all, in order
                out = [f for _, f in self._held] + out
                self._held.clear()
        if self._forge_row is not None:
            u = self._forge_row
            out.insert(int(u[1] * (len(out) + 1)), self._forged(u))
            n["forge"] += 1
        return out

    def bus_error(self, tick: int) -> bool:
        """True if sending the next frame (of the last :meth:`tx_frames` result) must fail.

        The bench counts it as a send error, exactly as a python-can ``CanError`` from ``send``;
        the frame is lost.
        """
        self._advance(int(tick))
        if not self._bus_on:
            return False
        k = self._tick
        j = self._bus_k
        self._bus_k += 1
        fail = any(a <= k < b for a, b in self._bus_windows)
        if not fail and self._row is not None:
            fail = self._row[_COL_BUS + j % BUS_SLOTS] < self._p_bus
        if fail:
            self._counts["bus_error"] += 1
        return fail

    def _forged(self, u: Sequence[float]) -> can.Message:
        """The forged frame of the uniforms ``u`` (a row of the forger's draws)."""
        c = self.codec
        if self._forge_ids:
            fid = self._forge_ids[min(int(u[2] * len(self._forge_ids)), len(self._forge_ids) - 1)]
        else:
            known = (*c.setpoint_ids, c.command_id)
            j = int(u[2] * 4)
            fid = known[j] if j < 3 else int(u[3] * 0x800)
        data = bytearray(int(x * 256) for x in u[6:14])
        if self._forge_valid:
            data[1] = (data[1] & 0xF0) | int(u[5] * 16)
            if fid in c.data_id:
                data[0] = c.crc(fid, data)
        else:
            del data[int(u[4] * 9):]                    # length 0..8
            if fid in c.data_id and c.crc_ok(fid, data):
                data[0] ^= 0xFF                         # never the E2E CRC: garbage
        return can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(data), dlc=len(data))

    def _stick(self, m: can.Message) -> can.Message:
        fid = m.arbitration_id
        data = bytearray(m.data)
        if len(data) != 8 or fid not in self.codec.data_id:
            return m
        stuck = self._stuck.get(fid)
        if stuck is None:                               # the first frame of the window goes out as is
            self._stuck[fid] = data[1] & 0x0F
            return m
        data[1] = (data[1] & 0xF0) | stuck
        data[0] = self.codec.crc(fid, data)
        self._counts["stuck_counter"] += 1
        return _copy(m, data)

    def _flip(self, m: can.Message, u: Sequence[float]) -> can.Message:
        data = bytearray(m.data)
        nbits = 8 * len(data)
        chosen: list[int] = []
        for j in range(min(1 + int(u[0] * 3), 3, nbits)):
            r = int(u[1 + j] * (nbits - j))             # the r-th bit not chosen yet: distinct, uniform
            for c in sorted(chosen):
                if r >= c:
                    r += 1
            chosen.append(r)
        for b in chosen:
            data[b >> 3] ^= 1 << (b & 7)
        fid = m.arbitration_id
        if len(chosen) == 3 and len(data) == 8 and fid in self.codec.data_id and self.codec.crc_ok(fid, data):
            b = chosen[2]                               # an undetectable 3-bit pattern (~0.5 %): keep 2 flips,
            data[b >> 3] ^= 1 << (b & 7)                # which the CRC always detects (Hamming distance 3)
        return _copy(m, data)

    def _reorder(self, out: list[can.Message]) -> list[can.Message]:
        pos = [next((i for i, f in enumerate(out) if f.arbitration_id == fid), None) for fid in self._sp_ids]
        if None in pos:
            return out
        self._counts["reorder"] += 1
        if self._reorder_prev:
            self._reorder_held = [f for f in out if f.arbitration_id in self._sp_ids]
            return [f for f in out if f.arbitration_id not in self._sp_ids]
        a, b = pos
        out[a], out[b] = out[b], out[a]
        return out

    # -- FMU and cueing faults ----------------------------------------------------------------

    def fmu_fault(self, name: str, tick: int, attempt: int = 0) -> str | None:
        """The fault of FMU ``name`` ("vehicle" or "platform") for its step at ``tick``.

        Returns None, ``"error"`` (raise the FmuStepError the FmuSlave raises for Error),
        ``"discard"`` (as for Discard: roll back, retry) or ``"nan"`` (replace the outputs by NaN).
        Each configured fault fires once, at the first call with ``tick`` at or after its time.
        ``attempt`` > 0 marks a retry of the same step: it is ``"discard"`` again while
        ``attempt < discard_attempts``, else None.
        """
        events = self._fmu_events.get(name)
        if events is None:
            raise ValueError(f"fmu_fault: expected 'vehicle' or 'platform', found {name!r}")
        if attempt > 0:
            if self._discarding.get(name) == tick and attempt < self._discard_attempts[name]:
                return "discard"
            return None
        i = self._fmu_next[name]
        if i >= len(events) or events[i][0] > tick:
            return None
        self._fmu_next[name] = i + 1
        kind = events[i][1]
        self._counts[f"{name}_{kind}"] += 1
        if kind == "discard":
            self._discarding[name] = tick
        return kind

    def force_offset_N(self, tick: int) -> float:
        """The offset (N) of the reported leg forces of :attr:`force_offset_legs` read in ``tick``
        (0 outside the bursts); each tick with an offset counts once (``platform_force``)."""
        if not self._force_windows or not any(a <= tick < b for a, b in self._force_windows):
            return 0.0
        if tick != self._force_tick:
            self._force_tick = tick
            self._counts["platform_force"] += 1
        return self._force_offset

    def cueing_fault(self, tick: int) -> str | None:
        """The fault of the cueing step at ``tick``: None, ``"exception"``, ``"overrun"``,
        ``"qp_infeasible"`` or ``"qp_status"`` (see :data:`QP_FAULT_STATUS`).

        Each configured fault fires once, at the first cueing step at or after its time.
        """
        i = self._cue_next
        ev = self._cue_events
        if i >= len(ev) or ev[i][0] > tick:
            return None
        self._cue_next = i + 1
        kind = ev[i][1]
        self._counts[f"cueing_{kind}"] += 1
        return kind

    @property
    def operator_scheduled(self) -> bool:
        """Operator commands are scheduled (``[faults.operator]``)."""
        return bool(self._operator_events)

    def operator_requests(self, tick: int) -> list[str]:
        """The operator's commands due at ``tick`` (each once, at the first call at or after its
        time, in :class:`OperatorCommands` order); counted as ``operator_<request>``."""
        ev, i = self._operator_events, self._operator_next
        out = []
        while i < len(ev) and ev[i][0] <= tick:
            out.append(ev[i][1])
            self._counts[f"operator_{ev[i][1]}"] += 1
            i += 1
        self._operator_next = i
        return out

    # -- reporting ------------------------------------------------------------------------------

    def counts(self) -> dict[str, int]:
        """Injected faults per kind (:data:`KINDS`; link kinds count frames, others events)."""
        return dict(self._counts)

    def summary(self) -> dict[str, Any]:
        """The ``faults`` entry of summary.json: the seed and the injected counts per kind."""
        return {"seed": self.seed, "injected": self.counts()}


def _copy(m: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame,
                       data=bytes(m.data) if data is None else bytes(data), dlc=m.dlc, is_fd=m.is_fd,
                       bitrate_switch=m.bitrate_switch, channel=m.channel)
