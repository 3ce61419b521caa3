"""The python-can side of the link: a bus endpoint with error counting, draining and bus load.

:class:`CanLink` opens any python-can interface through ``can.Bus`` (default: the in-process
``virtual`` bus, python-can's own ``VirtualBus``), sends and drains frames, logs them to a
python-can writer (:mod:`hil.can.log`) and counts the wire time of every data frame it sent or
received at its worst-case length with bit stuffing (:func:`frame_bits`, :func:`fd_frame_time_s`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import can

from hil.can.log import open_log
from hil.errors import ConfigError, HilError, OutputError

__all__ = ["frame_bits", "fd_frame_time_s", "LinkStats", "CanLink"]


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
    sender's sim time; after :meth:`use_wall_clock` (a real-time run) every frame sent or received
    is stamped with the wall time it actually went or came, as a bus logger would record it.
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
                bus = can.Bus(interface=interface, channel=channel, bitrate=self.bitrate, **opts)
            except Exception as exc:    # every driver's own errors (a bad URL of the remote interface: InvalidURL)
                raise ConfigError(f"cannot open CAN interface {interface!r} channel {channel!r}: "
                                  f"{type(exc).__name__}: {exc}", key="link.interface") from None
        self.bus = bus
        self._writer: can.Listener | None = None
        self._log = None
        self.log_path = None
        self._wire: dict[tuple[int, bool, bool, bool], tuple[float, int]] = {}
        self._closed = False
        self._wall_origin: float | None = None
        if log_path is not None:
            self.start_log(log_path)

    def use_wall_clock(self, origin_s: float | None) -> None:
        """Stamp frames with ``time.perf_counter() - origin_s`` (s since the run's start, monotonic)
        instead of the sim time passed to :meth:`send` / :meth:`drain`; None: back to sim time."""
        self._wall_origin = origin_s

    def start_log(self, log_path: str | Path, *, realtime: bool = False) -> None:
        """Log every frame sent or received from now on (python-can writer chosen by suffix;
        ``realtime``: one that never does milliseconds of work in a call, :func:`open_log`)."""
        if self._writer is not None:
            self._writer.stop()
        self._writer = open_log(log_path, realtime=realtime)
        self._log = self._writer.on_message_received
        self.log_path = Path(log_path)

    def frame_time_s(self, msg: can.Message) -> float:
        """Worst-case wire time of ``msg``, s (classic: :func:`frame_bits` / bitrate)."""
        return self._wire_of(msg)[0]

    def _wire_of(self, msg: can.Message) -> tuple[float, int]:
        """(wire time s, nominal bits) of a frame like ``msg``, computed once per kind."""
        key = (len(msg.data), msg.is_extended_id, msg.is_fd, msg.bitrate_switch)
        wire = self._wire.get(key)
        if wire is None:
            if msg.is_fd:
                t = fd_frame_time_s(len(msg.data), self.bitrate, self.data_bitrate,
                                    extended=msg.is_extended_id, brs=msg.bitrate_switch)
            else:
                t = frame_bits(min(len(msg.data), 8), extended=msg.is_extended_id) / self.bitrate
            wire = self._wire[key] = (t, int(round(t * self.bitrate)))   # nominal bits for FD
        return wire

    def _account(self, msg: can.Message) -> None:
        t, bits = self._wire_of(msg)
        stats = self.stats
        stats.wire_time_s += t
        stats.bits_on_wire += bits

    def send(self, msg: can.Message, t_s: float | None = None) -> bool:
        """Send one frame (timestamped ``t_s`` if given); a ``can.CanError`` is counted, not raised."""
        if self._wall_origin is not None:
            msg.timestamp = time.perf_counter() - self._wall_origin
        elif t_s is not None:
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
            self._write_log(msg)
        return True

    def _write_log(self, msg: can.Message) -> None:
        """One frame into the log; a write that fails (disk full) is an :class:`OutputError` naming the log."""
        try:
            self._log(msg)
        except OSError as exc:
            self._log = None                # (the frames after it are not logged; the run ends on the error)
            raise OutputError(self.log_path, exc, "CAN log") from None

    def send_all(self, msgs: Iterable[can.Message], t_s: float | None = None) -> int:
        """Send frames in order; the number sent."""
        n = 0
        send = self.send
        for m in msgs:
            n += send(m, t_s)
        return n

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
        if self._wall_origin is not None:
            msg.timestamp = time.perf_counter() - self._wall_origin
        elif t_s is not None:
            msg.timestamp = t_s
        if self._log is not None:
            self._write_log(msg)
        stats = self.stats
        if msg.is_error_frame or msg.is_remote_frame:
            stats.frames_rejected += 1
            return False
        stats.frames_received += 1
        self._account(msg)
        if self.accept_ids is not None and msg.arbitration_id not in self.accept_ids:
            stats.frames_rejected += 1
            return False
        return True

    def recv_until(self, frame_id: int, timeout_s: float, t_s: float | None = None) -> list[can.Message]:
        """Every accepted frame up to and including the first one with ``frame_id`` (blocking).

        Used by a lock-stepped bench waiting for a remote node's feedback. Raises
        :class:`hil.errors.HilError` when ``frame_id`` has not arrived within ``timeout_s`` (wall time).
        """
        out = self.drain(t_s)
        if any(m.arbitration_id == frame_id for m in out):
            return out
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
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
                try:
                    self._writer.stop()
                except OSError as exc:
                    raise OutputError(self.log_path, exc, "CAN log") from None
        finally:
            if self._own_bus:
                self.bus.shutdown()

    def __enter__(self) -> "CanLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
