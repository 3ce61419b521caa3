"""The CAN link: DBC-encoded frames with an E2E counter and CRC, a python-can bus wrapper, bus load.

The DBC (``hil/data/hil.dbc``) is the contract. Every frame is classic CAN, 8 bytes, little-endian,
protected AUTOSAR E2E profile-1 style::

    byte 0        CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over
                  [E2E_DataID low byte, E2E_DataID high byte, byte 1, ..., byte 7]
    byte 1 bits 0-3   alive counter, +1 mod 16 per frame of that message
    bytes 2..7        payload (leg offsets: int16, 1e-5 m = 0.01 mm per bit, from the neutral legs)

(Strict AUTOSAR profile 1 chains the library CRC so that its effective start value is 0x00; this
link uses the plain SAE J1850 parameters instead, whose published check value is
``crc8_sae_j1850(b"123456789") == 0x4B``.)

Data flow on the bench side::

    legs_m (6,) --LinkSender.setpoint_frames--> [LegSetpoint123, LegSetpoint456] --CanLink.send--> bus
    bus --CanLink.drain--> [can.Message] --LinkCodec.decode--> Decoded(values, counter, crc_ok)

Fast paths. cantools and the DBC stay the source of truth: every layout below is read from the
cantools ``Message``/``Signal`` objects once, when :class:`LinkCodec` loads the DBC, and checked
against it (``tests/test_link.py`` compares them bit for bit with cantools ``encode``/``decode``).
The leg frames use one ``struct`` layout, the other frames a :class:`CompiledFrame` (shift and mask
per signal); ``LinkCodec(..., fast=False)`` encodes and decodes everything with cantools instead.
:class:`FastVirtualBus` is python-can's virtual bus with a cheaper per-receiver copy, and a
:class:`CanLink` logging to ``.blf`` appends classic data frames to python-can's ``BLFWriter``
buffer in one ``struct`` call (byte-identical file; other formats and frames use the writer's own
``on_message_received``).

Bus load counts every data frame on the wire once (frames this endpoint sent plus frames it
received) at its worst-case length with bit stuffing, see :func:`frame_bits`.
"""

from __future__ import annotations

import math
import queue
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence

import can
import cantools
from can.interfaces.virtual import VirtualBus
import numpy as np

from hil.errors import ConfigError, HilError

#: The DBC shipped in the package.
DBC_PATH = Path(__file__).resolve().parent.parent / "data" / "hil.dbc"

#: Mode requests of the ``Command`` frame (DBC value table of ``Request``).
REQUESTS = ("none", "engage", "park", "estop", "reset")
#: Node states of the ``PlatformStatus`` frame (DBC value table of ``State``).
STATES = ("off", "parked", "engaging", "engaged", "parking", "fault")
#: Latched faults, in the order of the ``Fault_*`` bits of ``PlatformStatus``.
FAULTS = ("crc", "counter", "watchdog", "limit", "estop")
_FAULT_SET = frozenset(FAULTS)
_FAULT_SIGNALS = tuple((f, "Fault_" + f.capitalize()) for f in FAULTS)


class LinkEncodeError(HilError, ValueError):
    """A value cannot be encoded into its DBC signal (out of range, unknown name, wrong shape)."""


# ---------------------------------------------------------------------------------------------
# CRC-8 SAE J1850
# ---------------------------------------------------------------------------------------------

def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: 256-entry lookup table of the MSB-first CRC-8 with polynomial 0x1D.
CRC8_TABLE = _crc8_table(0x1D)


def crc8_register(data: bytes | Iterable[int], register: int = 0xFF) -> int:
    """Run the CRC-8 (poly 0x1D) shift register over ``data`` from ``register`` (no xor-out)."""
    table = CRC8_TABLE
    for b in data:
        register = table[register ^ b]
    return register


def crc8_sae_j1850(data: bytes | Iterable[int]) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (check 0x4B)."""
    return crc8_register(data, 0xFF) ^ 0xFF


def e2e_crc(data_id: int, data: bytes) -> int:
    """The E2E CRC of an 8-byte frame: CRC-8 SAE J1850 over the data id (lo, hi) and ``data[1:]``."""
    return crc8_register(data[1:], crc8_register((data_id & 0xFF, (data_id >> 8) & 0xFF))) ^ 0xFF


# ---------------------------------------------------------------------------------------------
# Frame length on the wire
# ---------------------------------------------------------------------------------------------

def frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case length of a classic CAN data frame on the wire, bits (incl. interframe space).

    With ``g`` = 34 bits (11-bit id) or 54 (29-bit id) of stuffable header and CRC, and ``n`` data
    bytes, the frame is ``g + 8n`` stuffed bits, at most ``floor((g + 8n - 1) / 4)`` stuff bits,
    plus 13 unstuffed bits (CRC delimiter, ACK slot and delimiter, 7 EOF, 3 interframe space)::

        bits = g + 8n + 13 + floor((g + 8n - 1) / 4)     (Davis et al., Real-Time Syst. 35, 2007)

    An 8-byte standard frame is 135 bits (135 µs at 1 Mbit/s).
    """
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN frame: expected 0..8 data bytes, found {n_bytes}")
    g = 54 if extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def fd_frame_time_s(n_bytes: int, bitrate: float, data_bitrate: float, *, extended: bool = False,
                    brs: bool = True) -> float:
    """Worst-case time of a CAN FD data frame on the wire, s (an upper-bound approximation).

    Arbitration phase at ``bitrate``: SOF, id, RRS/SRR, IDE, FDF, res, BRS (17 bits, 36 with a 29-bit
    id) with dynamic stuffing, then after the data phase 13 bits (CRC and ACK delimiters, ACK, EOF,
    interframe space). Data phase at ``data_bitrate`` (if ``brs``): ESI, DLC, data with worst-case
    dynamic stuffing, the 4-bit stuff count and the CRC-17 (≤ 16 bytes) or CRC-21 with one fixed
    stuff bit per 4 bits.
    """
    arb = 36 if extended else 17
    dyn = 5 + 8 * n_bytes
    stuff_total = (arb + dyn - 1) // 4
    stuff_arb = arb // 4
    crc = 17 if n_bytes <= 16 else 21
    fixed = 4 + crc + math.ceil((4 + crc) / 4)
    data_bits = dyn + (stuff_total - stuff_arb) + fixed
    rate = data_bitrate if brs else bitrate
    return (arb + stuff_arb + 13) / bitrate + data_bits / rate


# ---------------------------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------------------------

class CompiledFrame:
    """One DBC message compiled into shift-and-mask integer packing, read from cantools once.

    Only messages whose signals are all little-endian integers with scale 1 and offset 0, inside
    the frame and inside their bit width (``Command``, ``PlatformStatus``), qualify:
    :meth:`compile` returns None for any other message (it then stays with cantools). :meth:`pack`
    checks the values as cantools' ``encode(..., strict=True)`` does (every signal present, a number
    or a choice name, the DBC minimum/maximum unless the raw value is in the value table) and gives
    the same bytes.
    """

    __slots__ = ("name", "frame_id", "length", "fields")

    def __init__(self, name: str, frame_id: int, length: int, fields: tuple):
        self.name = name
        self.frame_id = frame_id
        self.length = length
        #: (signal name, shift, mask, minimum, maximum, minimum and maximum with cantools' tolerance,
        #: choices {raw: name}, names {name: raw})
        self.fields = fields

    @classmethod
    def compile(cls, msg) -> "CompiledFrame | None":
        """The compiled layout of a cantools ``Message``, or None if it does not qualify."""
        if msg.length > 8 or msg.is_multiplexed() or getattr(msg, "is_container", False):
            return None
        fields = []
        for sig in msg.signals:
            if (sig.byte_order != "little_endian" or sig.is_float or sig.scale != 1 or sig.offset != 0
                    or sig.start + sig.length > 8 * msg.length or sig.multiplexer_ids):
                return None
            lo_raw, hi_raw = ((-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed
                              else (0, (1 << sig.length) - 1))
            lo = sig.minimum if sig.minimum is not None else lo_raw
            hi = sig.maximum if sig.maximum is not None else hi_raw
            choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
            if lo < lo_raw or hi > hi_raw or any(not lo_raw <= k <= hi_raw for k in choices):
                return None
            # cantools' strict check allows |scale|*1e-6 (here 1e-6) beyond minimum/maximum
            fields.append((sig.name, sig.start, (1 << sig.length) - 1, lo, hi, lo - 1e-6, hi + 1e-6, choices,
                           {v: k for k, v in choices.items()}))
        return cls(msg.name, msg.frame_id, msg.length, tuple(fields))

    def pack(self, values: dict) -> bytearray:
        """The frame bytes for ``values`` (signal name -> number or choice name); LinkEncodeError
        where cantools' strict encode raises."""
        word = 0
        for name, shift, mask, lo, hi, lo_t, hi_t, choices, by_name in self.fields:
            try:
                v = values[name]
            except KeyError:
                raise LinkEncodeError(f"{self.name}: the signal {name} is missing") from None
            if type(v) is int:               # the common case: an int in range, or a listed raw value
                if lo_t <= v <= hi_t or v in choices:
                    word |= (v & mask) << shift
                    continue
                raise LinkEncodeError(f'{self.name}: expected signal "{name}" in {lo}..{hi}, found {v!r}')
            if isinstance(v, str):
                raw = by_name.get(v)
                if raw is None:
                    raise LinkEncodeError(f'{self.name}: invalid value for signal "{name}": "{v}"')
            elif isinstance(v, (int, float)):      # bool, float, numpy scalars
                if not math.isfinite(v):
                    raise LinkEncodeError(f'{self.name}: signal "{name}" is not finite: {v!r}')
                raw = round(v)                      # cantools: round() for integer signals
                if raw not in choices and not (lo_t <= v <= hi_t):
                    raise LinkEncodeError(f'{self.name}: expected signal "{name}" in {lo}..{hi}, found {v!r}')
            else:
                raise LinkEncodeError(f"{self.name}.{name}: expected a number, found {v!r}")
            word |= (raw & mask) << shift
        return bytearray(word.to_bytes(self.length, "little"))


class Decoded(NamedTuple):
    """A decoded frame: physical ``values`` (choices as names) and its E2E validity."""

    name: str
    frame_id: int
    values: dict
    counter: int
    crc_ok: bool
    length_ok: bool

    @property
    def ok(self) -> bool:
        """Length and CRC are right (the counter check is the receiver's, it is stateful)."""
        return self.crc_ok and self.length_ok


_LEG_LAYOUT = struct.Struct("<BBhhh")     # CRC, counter byte, three int16 leg offsets
_new_message = can.Message.__new__


def _data_frame(frame_id: int, data: bytearray) -> can.Message:
    """``can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, dlc=len(data))``,
    every other field at its python-can default, without the keyword-argument call (~0.4 µs)."""
    m = _new_message(can.Message)
    m.timestamp = 0.0
    m.arbitration_id = frame_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = data
    m.dlc = len(data)
    return m


class LinkCodec:
    """Encoder/decoder of the link's frames, built once from the DBC.

    Parameters
    ----------
    neutral_leg_len_m : array_like (6,) or float
        Neutral leg lengths, m; setpoint and feedback frames carry the offsets from them.
    dbc_path : path, optional
        The DBC (default: the packaged ``hil/data/hil.dbc``).
    fast : bool
        Use the compiled fast paths (default). False encodes and decodes every frame with cantools
        (``strict=True``), the reference the fast paths are tested against.

    Notes
    -----
    Leg frames (the 1 kHz hot path) use a ``struct`` fast path derived from the DBC and checked
    against it at load (CRC 0|8, Counter 8|4, three signed little-endian 16-bit signals at bits 16,
    32, 48, no offset); the range check uses the DBC minimum/maximum as cantools' ``strict=True``
    does, and ``tests/test_link.py`` checks the fast path is byte-identical to cantools. ``Command``
    and ``PlatformStatus`` are packed by a :class:`CompiledFrame` built from the DBC (also tested
    byte for byte against cantools); a message that does not fit either layout uses cantools.
    :meth:`decode` (any frame, with value names) always uses cantools.
    """

    SETPOINT = ("LegSetpoint123", "LegSetpoint456")
    FEEDBACK = ("LegFeedback123", "LegFeedback456")

    def __init__(self, neutral_leg_len_m: Sequence[float] | float = 1.2, dbc_path: str | Path | None = None,
                 *, fast: bool = True):
        path = Path(dbc_path) if dbc_path is not None else DBC_PATH
        self.fast = bool(fast)
        try:
            self.db = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError:
            raise ConfigError("DBC file not found", file=str(path)) from None
        except Exception as exc:  # cantools raises several parser error types
            raise ConfigError(f"cannot parse DBC: {exc}", file=str(path)) from None
        neutral = np.broadcast_to(np.asarray(neutral_leg_len_m, dtype=float), (6,))
        if not np.all(np.isfinite(neutral)):
            raise ConfigError(f"neutral_leg_len_m: expected 6 finite lengths, found {neutral}")
        self.neutral_leg_len_m = tuple(float(x) for x in neutral)
        self.by_name = {m.name: m for m in self.db.messages}
        self.by_id = {m.frame_id: m for m in self.db.messages}
        needed = ("Command", "PlatformStatus") + self.SETPOINT + self.FEEDBACK
        for name in needed:
            if name not in self.by_name:
                raise ConfigError(f"message {name} missing from the DBC", file=str(path))
        self.data_id = {}
        for m in self.db.messages:
            attr = m.dbc.attributes.get("E2E_DataID") if m.dbc is not None else None
            if attr is None:
                raise ConfigError(f"message {m.name}: no E2E_DataID attribute", file=str(path))
            self.data_id[m.frame_id] = int(attr.value)
        # CRC register after the two data-id bytes, per frame id (saves two table steps per frame)
        self._crc_seed = {fid: crc8_register((d & 0xFF, d >> 8)) for fid, d in self.data_id.items()}
        self._leg = {}
        for group in (self.SETPOINT, self.FEEDBACK):
            for half, name in enumerate(group):
                self._leg[name] = self._leg_layout(self.by_name[name], str(path)) + (half,)
        self._leg_by_id = {v[0]: v for v in self._leg.values()}
        self._compiled = {}
        if self.fast:
            for m in self.db.messages:
                if m.name not in self._leg:
                    c = CompiledFrame.compile(m)
                    if c is not None:
                        self._compiled[m.name] = c
        self.setpoint_ids = tuple(self.by_name[n].frame_id for n in self.SETPOINT)
        self.feedback_ids = tuple(self.by_name[n].frame_id for n in self.FEEDBACK)
        self.command_id = self.by_name["Command"].frame_id
        self.status_id = self.by_name["PlatformStatus"].frame_id

    @staticmethod
    def _leg_layout(msg, file: str) -> tuple:
        sigs = msg.signals
        ok = (msg.length == 8 and len(sigs) == 5 and not msg.is_extended_frame
              and (sigs[0].name, sigs[0].start, sigs[0].length) == ("CRC", 0, 8)
              and (sigs[1].name, sigs[1].start, sigs[1].length) == ("Counter", 8, 4))
        legs = sigs[2:]
        ok = ok and all(s.start == 16 * (i + 1) and s.length == 16 and s.is_signed
                        and s.byte_order == "little_endian" and s.offset == 0 and s.unit == "m"
                        for i, s in enumerate(legs))
        ok = ok and len({s.scale for s in legs}) == 1
        if not ok:
            raise ConfigError(f"message {msg.name}: expected CRC 0|8, Counter 8|4 and three signed "
                              "little-endian 16-bit leg signals in m at bits 16, 32, 48", file=file)
        # cantools' strict range check allows |scale|*1e-6 beyond the DBC minimum/maximum
        tol = abs(float(legs[0].scale)) * 1e-6
        return (msg.frame_id, float(legs[0].scale), float(legs[0].minimum) - tol, float(legs[0].maximum) + tol,
                tuple(s.name for s in legs))

    # -- E2E ----------------------------------------------------------------------------------

    def crc(self, frame_id: int, data: bytes) -> int:
        """The E2E CRC that byte 0 of an 8-byte frame with ``frame_id`` must carry."""
        reg = self._crc_seed[frame_id]
        table = CRC8_TABLE
        for b in data[1:]:
            reg = table[reg ^ b]
        return reg ^ 0xFF

    def crc_ok(self, frame_id: int, data: bytes) -> bool:
        """True if ``data`` is 8 bytes and its byte 0 is the E2E CRC."""
        return len(data) == 8 and data[0] == self.crc(frame_id, data)

    def _seal(self, frame_id: int, body: bytearray) -> can.Message:
        body[0] = self.crc(frame_id, body)
        return _data_frame(frame_id, body)

    # -- legs (fast path) -----------------------------------------------------------------------

    def _encode_legs(self, names: tuple[str, str], legs_m, counter: int) -> list[can.Message]:
        if len(legs_m) != 6:
            raise LinkEncodeError(f"expected 6 leg lengths, found {len(legs_m)}")
        counter = int(counter) & 0x0F
        if not self.fast:
            return self._encode_legs_cantools(names, legs_m, counter)
        out = []
        neutral = self.neutral_leg_len_m
        table = CRC8_TABLE
        pack = _LEG_LAYOUT.pack
        for k, name in enumerate(names):
            fid, scale, lo, hi, sig_names, _ = self._leg[name]
            i = 3 * k
            v0 = float(legs_m[i]) - neutral[i]
            v1 = float(legs_m[i + 1]) - neutral[i + 1]
            v2 = float(legs_m[i + 2]) - neutral[i + 2]
            if not (lo <= v0 <= hi and lo <= v1 <= hi and lo <= v2 <= hi):   # also rejects NaN
                for j, value in enumerate((v0, v1, v2)):
                    if not lo <= value <= hi:
                        raise LinkEncodeError(f"{name}.{sig_names[j]}: leg {i + j + 1} = {float(legs_m[i + j])!r} m "
                                              f"is {value!r} m from neutral, expected {lo:.5f}..{hi:.5f} m")
            body = pack(0, counter, round(v0 / scale), round(v1 / scale), round(v2 / scale))
            reg = self._crc_seed[fid]
            for b in body[1:]:
                reg = table[reg ^ b]
            data = bytearray(body)
            data[0] = reg ^ 0xFF
            out.append(_data_frame(fid, data))
        return out

    def _encode_legs_cantools(self, names: tuple[str, str], legs_m, counter: int) -> list[can.Message]:
        """The reference path: cantools ``encode(strict=True)`` of the offsets from neutral."""
        out = []
        neutral = self.neutral_leg_len_m
        for k, name in enumerate(names):
            sig_names = self._leg[name][4]
            values = {s: float(legs_m[3 * k + j]) - neutral[3 * k + j] for j, s in enumerate(sig_names)}
            out.append(self._encode_cantools(name, values, counter))
        return out

    def encode_setpoint(self, legs_m: Sequence[float], counter: int) -> list[can.Message]:
        """Two setpoint frames (legs 1-3, legs 4-6) with the same alive ``counter``.

        Parameters
        ----------
        legs_m : array_like (6,)
            Commanded leg lengths, m.
        counter : int
            Alive counter 0..15 (taken mod 16).

        Raises
        ------
        LinkEncodeError
            A leg is more than the DBC range (±0.32767 m) from neutral, or not finite.
        """
        return self._encode_legs(self.SETPOINT, legs_m, counter)

    def encode_feedback(self, legs_m: Sequence[float], counter: int) -> list[can.Message]:
        """Two feedback frames with the leg lengths ``legs_m`` (6,), m; see :meth:`encode_setpoint`."""
        return self._encode_legs(self.FEEDBACK, legs_m, counter)

    def unpack_legs(self, msg: can.Message) -> tuple[int, tuple[float, float, float], int, bool]:
        """Fast decode of a leg frame: ``(half, leg_len_m (3,), counter, crc_ok)``.

        ``half`` is 0 for legs 1-3, 1 for legs 4-6. The caller checks the id is a leg frame and the
        length is 8.
        """
        fid, scale, _, _, sig_names, half = self._leg_by_id[msg.arbitration_id]
        data = msg.data
        if not self.fast:
            values = self.by_id[fid].decode(bytes(data), decode_choices=False)
            n = self.neutral_leg_len_m
            base = 3 * half
            legs = tuple(n[base + j] + values[sig_names[j]] for j in range(3))
            return half, legs, data[1] & 0x0F, data[0] == self.crc(fid, data)
        crc, b1, r0, r1, r2 = _LEG_LAYOUT.unpack_from(data)
        n = self.neutral_leg_len_m
        base = 3 * half
        legs = (n[base] + r0 * scale, n[base + 1] + r1 * scale, n[base + 2] + r2 * scale)
        return half, legs, b1 & 0x0F, crc == self.crc(fid, data)

    def leg_lengths(self, frame_id: int, data: bytes) -> tuple[int, tuple[float, float, float]]:
        """``(half, leg_len_m (3,))`` of the leg frame ``frame_id`` with 8-byte ``data``, no CRC
        check (the platform node has checked it already); see :meth:`unpack_legs`."""
        fid, scale, _, _, sig_names, half = self._leg_by_id[frame_id]
        n = self.neutral_leg_len_m
        base = 3 * half
        if not self.fast:
            values = self.by_id[fid].decode(bytes(data), decode_choices=False)
            return half, tuple(n[base + j] + values[sig_names[j]] for j in range(3))
        _, _, r0, r1, r2 = _LEG_LAYOUT.unpack_from(data)
        return half, (n[base] + r0 * scale, n[base + 1] + r1 * scale, n[base + 2] + r2 * scale)

    # -- other frames (cantools, strict) ----------------------------------------------------------

    def _encode_cantools(self, name: str, values: dict, counter: int) -> can.Message:
        msg = self.by_name[name]
        try:
            data = bytearray(msg.encode(dict(values, CRC=0, Counter=int(counter) & 0x0F), strict=True))
        except Exception as exc:  # cantools EncodeError, KeyError for a missing signal
            raise LinkEncodeError(f"{name}: {exc}") from None
        return self._seal(msg.frame_id, data)

    def _encode_frame(self, name: str, values: dict, counter: int) -> can.Message:
        """Encode a non-leg frame: its :class:`CompiledFrame` if it has one, else cantools."""
        compiled = self._compiled.get(name)
        if compiled is None:
            return self._encode_cantools(name, values, counter)
        values = dict(values)
        values["CRC"] = 0
        values["Counter"] = int(counter) & 0x0F
        data = compiled.pack(values)
        return self._seal(compiled.frame_id, data)

    def encode_command(self, request: str | int, counter: int) -> can.Message:
        """A ``Command`` frame with ``request`` (one of :data:`REQUESTS` or its number)."""
        if isinstance(request, str):
            if request not in REQUESTS:
                raise LinkEncodeError(f"Command.Request: expected one of {', '.join(REQUESTS)}, found {request!r}")
            request = REQUESTS.index(request)
        return self._encode_frame("Command", {"Request": int(request)}, counter)

    def encode_status(self, state: str, faults: Iterable[str], rejected_crc: int, rejected_counter: int,
                      rejected_other: int, clamped: int, warn_clamped: bool, counter: int) -> can.Message:
        """A ``PlatformStatus`` frame; counts are sent as their low 8 bits (mod 256)."""
        if state not in STATES:
            raise LinkEncodeError(f"PlatformStatus.State: expected one of {', '.join(STATES)}, found {state!r}")
        faults = set(faults)
        if faults and not faults <= _FAULT_SET:
            raise LinkEncodeError(f"PlatformStatus: unknown faults {sorted(faults - _FAULT_SET)}, expected {FAULTS}")
        values = {"State": STATES.index(state), "Warn_Clamped": int(bool(warn_clamped)),
                  "RejectedCrc": rejected_crc & 0xFF, "RejectedCounter": rejected_counter & 0xFF,
                  "RejectedOther": rejected_other & 0xFF, "ClampedSetpoints": clamped & 0xFF}
        for f, signal in _FAULT_SIGNALS:
            values[signal] = int(f in faults)
        return self._encode_frame("PlatformStatus", values, counter)

    def decode(self, msg: can.Message) -> Decoded | None:
        """Decode any frame of the DBC; None for an id the DBC does not know.

        ``values`` holds the DBC's physical values (leg frames: offsets from neutral in m; enums as
        their names); it is empty if the length is wrong. :meth:`unpack_legs` gives leg lengths.
        """
        m = self.by_id.get(msg.arbitration_id)
        if m is None or msg.is_extended_id:
            return None
        data = bytes(msg.data)
        if len(data) != m.length:
            return Decoded(m.name, m.frame_id, {}, -1, False, False)
        values = m.decode(data, decode_choices=True)
        return Decoded(m.name, m.frame_id, values, data[1] & 0x0F, data[0] == self.crc(m.frame_id, data), True)


# ---------------------------------------------------------------------------------------------
# Sender side: alive counters and the setpoint schedule
# ---------------------------------------------------------------------------------------------

class LinkSender:
    """The bench's side of the protocol: its own alive counters and the setpoint frame rate.

    Parameters
    ----------
    codec : LinkCodec
    base_dt_s : float
        The master's base step, s.
    setpoint_rate_hz : float
        Setpoint frame-pair rate, Hz; ``1 / (rate * base_dt_s)`` must be a whole number of ticks.
    """

    def __init__(self, codec: LinkCodec, *, base_dt_s: float = 0.001, setpoint_rate_hz: float = 1000.0):
        if not (base_dt_s > 0 and setpoint_rate_hz > 0):
            raise ConfigError(f"expected base_dt_s > 0 and setpoint_rate_hz > 0, found {base_dt_s}, "
                              f"{setpoint_rate_hz}", key="link.setpoint_rate_hz")
        ticks = 1.0 / (setpoint_rate_hz * base_dt_s)
        if ticks < 1 - 1e-9 or abs(ticks - round(ticks)) > 1e-6:
            raise ConfigError(f"expected a rate whose period is a whole number of {base_dt_s} s ticks, "
                              f"found {setpoint_rate_hz} Hz ({ticks:g} ticks)", key="link.setpoint_rate_hz")
        self.codec = codec
        self.period_ticks = int(round(ticks))
        self.setpoint_counter = 0
        self.command_counter = 0

    def setpoint_frames(self, tick: int, legs_m: Sequence[float]) -> list[can.Message]:
        """The two setpoint frames if a setpoint is due at ``tick``, else ``[]``."""
        if tick % self.period_ticks:
            return []
        frames = self.codec.encode_setpoint(legs_m, self.setpoint_counter)
        self.setpoint_counter = (self.setpoint_counter + 1) & 0x0F
        return frames

    def command_frame(self, request: str) -> can.Message:
        """A ``Command`` frame with the next command counter."""
        frame = self.codec.encode_command(request, self.command_counter)
        self.command_counter = (self.command_counter + 1) & 0x0F
        return frame


# ---------------------------------------------------------------------------------------------
# The bus
# ---------------------------------------------------------------------------------------------

@dataclass
class LinkStats:
    """Counts of one :class:`CanLink` endpoint (bits: every frame on the wire counted once)."""

    frames_sent: int = 0
    frames_received: int = 0
    frames_rejected: int = 0
    send_errors: int = 0
    bits_on_wire: int = 0
    wire_time_s: float = 0.0

    def bus_load(self, elapsed_s: float) -> float:
        """Fraction of ``elapsed_s`` (sim time) the bus was busy with the frames counted here."""
        return self.wire_time_s / elapsed_s if elapsed_s > 0 else 0.0

    def to_dict(self, elapsed_s: float) -> dict:
        return {"frames_sent": self.frames_sent, "frames_received": self.frames_received,
                "frames_rejected": self.frames_rejected, "send_errors": self.send_errors,
                "bits_on_wire": self.bits_on_wire, "bus_load": self.bus_load(elapsed_s)}


def _copy_message(msg: can.Message) -> can.Message:
    """A shallow copy of a frame (``data`` shared), like ``copy.copy`` but without its dispatch."""
    m = _new_message(can.Message)
    m.timestamp = msg.timestamp
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = msg.channel
    m.dlc = msg.dlc
    m.data = msg.data
    m.is_fd = msg.is_fd
    m.is_rx = msg.is_rx
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    return m


class FastVirtualBus(VirtualBus):
    """python-can's in-process ``virtual`` bus without its per-receiver deep copy.

    Same channels, same semantics (a frame reaches every other bus on the channel, in order;
    bounded queues raise instead of blocking), but each receiver gets a shallow copy of the
    :class:`can.Message` (its ``data`` is shared: nobody in hil mutates a frame after sending) and
    ``recv(timeout=0)`` reads the queue directly: an empty queue answers None without raising
    ``queue.Empty``, and an unbounded one (whose putters never wait, so nobody needs its
    ``not_full`` notification) is popped without taking its lock; ``send`` appends to an unbounded
    ``queue.Queue`` under its mutex and notifies ``not_empty`` (what ``put_nowait`` does, inlined).
    About 5 µs less per frame sent and 1 µs per poll; it interoperates with plain ``VirtualBus``
    instances on the same channel (a blocked ``recv(timeout=...)`` there is woken as before).
    No receive filters.
    """

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        own = self.queue
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            m = _copy_message(msg)
            m.timestamp = timestamp
            m.channel = self.channel_id
            m.is_rx = bus_queue is not own
            if type(bus_queue) is queue.Queue and bus_queue.maxsize <= 0:
                with bus_queue.mutex:        # Queue.put_nowait of an unbounded queue, inlined
                    bus_queue.queue.append(m)
                    bus_queue.unfinished_tasks += 1
                    bus_queue.not_empty.notify()
                continue
            try:
                bus_queue.put_nowait(m)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if timeout == 0 and not self._filters:
            self._check_if_open()
            q = self.queue
            if not q.queue:                  # the deque: empty now (a racing put is seen next poll)
                return None
            if q.maxsize <= 0:
                try:
                    return q.queue.popleft()
                except IndexError:
                    return None
            try:
                return q.get_nowait()
            except queue.Empty:
                return None
        return super().recv(timeout)


def _fast_blf_logger(writer):
    """``on_message_received`` for a python-can ``BLFWriter`` that packs classic data frames in one
    ``struct`` call (the same bytes as the writer's own method); None for any other writer, or a
    python-can whose BLF internals are not the ones this was written against."""
    try:
        from can.io import blf
        if type(writer) is not blf.BLFWriter or blf.CAN_MSG_STRUCT.format != "<HBBL8s" \
                or blf.OBJ_HEADER_BASE_STRUCT.format != "<4sHHLL" or blf.OBJ_HEADER_V1_STRUCT.format != "<LHHQ":
            return None
        for name in ("_buffer", "_buffer_size", "object_count", "start_timestamp", "stop_timestamp",
                     "max_container_size", "channel", "_flush"):
            getattr(writer, name)
        header_size = blf.OBJ_HEADER_BASE_STRUCT.size + blf.OBJ_HEADER_V1_STRUCT.size
        obj_size = header_size + blf.CAN_MSG_STRUCT.size          # 16 data bytes: no padding
        obj_type, one_ns = blf.CAN_MESSAGE, blf.TIME_ONE_NANS
        ext, remote, tx = blf.CAN_MSG_EXT, blf.REMOTE_FLAG, blf.DIR
        channel2int = can.util.channel2int
    except (ImportError, AttributeError):
        return None
    if blf.CAN_MSG_STRUCT.size % 4:
        return None
    pack = struct.Struct("<4sHHLLLHHQHBBL8s").pack
    slow = writer.on_message_received
    channels: dict = {}

    def log(msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_fd:
            return slow(msg)
        ch = msg.channel
        try:
            channel = channels[ch]
        except (KeyError, TypeError):
            c = channel2int(ch)
            channel = writer.channel if c is None else c + 1
            try:
                channels[ch] = channel
            except TypeError:               # an unhashable channel: not cached
                pass
        arb_id = msg.arbitration_id | ext if msg.is_extended_id else msg.arbitration_id
        flags = remote if msg.is_remote_frame else 0
        if not msg.is_rx:
            flags |= tx
        timestamp = msg.timestamp
        if timestamp is None:
            timestamp = writer.stop_timestamp or time.time()
        if writer.start_timestamp is None:
            writer.start_timestamp = int(timestamp * 1000) / 1000
        writer.stop_timestamp = timestamp
        ts = int((timestamp - writer.start_timestamp) * 1e9)
        writer._buffer.append(pack(b"LOBJ", header_size, 1, obj_size, obj_type, one_ns, 0, 0,
                                   ts if ts > 0 else 0, channel, flags, msg.dlc, arb_id, bytes(msg.data)))
        writer._buffer_size += obj_size
        writer.object_count += 1
        if writer._buffer_size >= writer.max_container_size:
            writer._flush()

    return log


class CanLink:
    """A python-can bus with error counting, draining, bus-load accounting and optional logging.

    Parameters
    ----------
    interface, channel : str
        python-can interface and channel (default: the in-process ``virtual`` bus ``"hil"``).
    bitrate : int
        Nominal bit rate, bit/s.
    fd : bool
        CAN FD frames (then ``data_bitrate`` sets the data phase rate, default 4× ``bitrate``).
    log_path : path, optional
        Log every sent and received frame with a python-can writer chosen by suffix (.blf, .asc, ...).
    accept_ids : iterable of int, optional
        Received frames with other ids (and error/remote frames) are counted in ``frames_rejected``
        and not returned by :meth:`drain`.
    bus : can.BusABC, optional
        Use this bus instead of creating one (``interface``/``channel`` are then ignored).
    **kwargs
        Passed on to ``can.Bus``.

    Notes
    -----
    The virtual bus copies every frame into each receiver's queue (unbounded by default), so call
    :meth:`drain` every tick. On the virtual bus, timestamps are preserved, so frames carry the
    sender's sim time.
    """

    def __init__(self, interface: str = "virtual", channel: str = "hil", bitrate: int = 1_000_000,
                 fd: bool = False, *, data_bitrate: int | None = None, log_path: str | Path | None = None,
                 accept_ids: Iterable[int] | None = None, bus: can.BusABC | None = None, **kwargs):
        if bitrate <= 0:
            raise ConfigError(f"expected bitrate > 0 bit/s, found {bitrate}", key="link.bitrate")
        self.bitrate = int(bitrate)
        self.fd = bool(fd)
        self.data_bitrate = int(data_bitrate or 4 * bitrate)
        self.accept_ids = frozenset(accept_ids) if accept_ids is not None else None
        self.stats = LinkStats()
        self._own_bus = bus is None
        if bus is None:
            opts = dict(kwargs)
            if interface == "virtual":
                opts.setdefault("preserve_timestamps", True)
            if fd:
                opts["fd"] = True
                opts.setdefault("data_bitrate", self.data_bitrate)
            try:
                if interface == "virtual" and not fd and set(opts) <= {"preserve_timestamps"}:
                    bus = FastVirtualBus(channel=channel, **opts)
                else:
                    bus = can.Bus(interface=interface, channel=channel, bitrate=self.bitrate, **opts)
            except (can.CanError, ValueError, OSError, ImportError) as exc:
                raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}",
                                  key="link.interface") from None
        self.bus = bus
        self._writer = None
        self._log = None
        self.log_path = None
        self._time_cache: dict[tuple[int, bool, bool], tuple[float, int]] = {}
        self._closed = False
        if log_path is not None:
            self.start_log(log_path)

    def start_log(self, log_path: str | Path, *, fast: bool = True) -> None:
        """Log every frame sent or received from now on (python-can writer chosen by suffix).

        ``fast`` (default): a ``.blf`` writer gets its classic data frames packed by hil (the same
        file bytes, see :func:`_fast_blf_logger`); False always calls the writer's own
        ``on_message_received``."""
        if self._writer is not None:
            self._writer.stop()
        self._writer = can.Logger(str(log_path))
        self._log = (_fast_blf_logger(self._writer) if fast else None) or self._writer.on_message_received
        self.log_path = Path(log_path)

    def frame_time_s(self, msg: can.Message) -> float:
        """Worst-case wire time of ``msg``, s (classic: :func:`frame_bits` / bitrate)."""
        key = (len(msg.data), msg.is_extended_id, msg.is_fd)
        t = self._time_cache.get(key)
        if t is None:
            if msg.is_fd:
                t = fd_frame_time_s(len(msg.data), self.bitrate, self.data_bitrate,
                                    extended=msg.is_extended_id, brs=msg.bitrate_switch)
            else:
                t = frame_bits(min(len(msg.data), 8), extended=msg.is_extended_id) / self.bitrate
            self._time_cache[key] = t
        return t

    def _account(self, msg: can.Message) -> None:
        key = (len(msg.data), msg.is_extended_id, msg.is_fd)
        wire = self._time_cache.get(key)
        if wire is None:
            t = self.frame_time_s(msg)
            wire = self._time_cache[key] = (t, int(round(t * self.bitrate)))   # nominal bits for FD
        stats = self.stats
        stats.wire_time_s += wire[0]
        stats.bits_on_wire += wire[1]

    def send(self, msg: can.Message, t_s: float | None = None) -> bool:
        """Send one frame (timestamped ``t_s`` if given); a ``can.CanError`` is counted, not raised."""
        if t_s is not None:
            msg.timestamp = t_s
        if self.fd and not msg.is_fd:
            msg.is_fd = True
            msg.bitrate_switch = True
        try:
            self.bus.send(msg, 0)
        except can.CanError:
            self.stats.send_errors += 1
            return False
        self.stats.frames_sent += 1
        self._account(msg)
        if self._log is not None:
            msg.is_rx = False
            self._log(msg)
        return True

    def send_all(self, msgs: Iterable[can.Message], t_s: float | None = None) -> int:
        """Send frames in order; the number sent."""
        return sum(self.send(m, t_s) for m in msgs)

    def drain(self, t_s: float | None = None) -> list[can.Message]:
        """All frames pending now (``recv(timeout=0)`` until empty), accepted ones returned.

        ``t_s`` restamps received frames with sim time (for logs) when given.
        """
        out = []
        recv = self.bus.recv
        accept = self.accept_frame
        while True:
            try:
                msg = recv(0)
            except can.CanError:
                self.stats.frames_rejected += 1
                continue
            if msg is None:
                return out
            if accept(msg, t_s):
                out.append(msg)

    def accept_frame(self, msg: can.Message, t_s: float | None = None) -> bool:
        """Log and count a received frame; True if it is a data frame with an accepted id."""
        if t_s is not None:
            msg.timestamp = t_s
        if self._log is not None:
            self._log(msg)
        stats = self.stats
        if msg.is_error_frame or msg.is_remote_frame:
            stats.frames_rejected += 1
            return False
        stats.frames_received += 1
        self._account(msg)
        if self.accept_ids is not None and msg.arbitration_id not in self.accept_ids:
            self.stats.frames_rejected += 1
            return False
        return True

    def recv_until(self, frame_id: int, timeout_s: float, t_s: float | None = None) -> list[can.Message]:
        """Every accepted frame up to and including the first one with ``frame_id`` (blocking).

        Used by a lock-stepped bench waiting for a remote node's feedback. Raises
        :class:`hil.errors.HilError` when ``frame_id`` has not arrived within ``timeout_s`` (wall time).
        """
        import time as _time

        out = self.drain(t_s)
        if any(m.arbitration_id == frame_id for m in out):
            return out
        deadline = _time.monotonic() + timeout_s
        while True:
            remaining = deadline - _time.monotonic()
            if remaining <= 0:
                raise HilError(f"CAN {self.bus.channel_info}: no frame 0x{frame_id:X} within {timeout_s} s "
                               "(is the platform node running on this bus?)")
            try:
                msg = self.bus.recv(timeout=min(remaining, 0.1))
            except can.CanError:
                self.stats.frames_rejected += 1
                continue
            if msg is None or not self.accept_frame(msg, t_s):
                continue
            out.append(msg)
            if msg.arbitration_id == frame_id:
                out.extend(self.drain(t_s))
                return out

    def bus_load(self, elapsed_s: float) -> float:
        """Bus load over ``elapsed_s`` of sim time: wire time of all counted frames / elapsed."""
        return self.stats.bus_load(elapsed_s)

    def close(self) -> None:
        """Flush and close the log, shut the bus down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._writer is not None:
                self._writer.stop()
        finally:
            if self._own_bus:
                self.bus.shutdown()

    def __enter__(self) -> "CanLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
