"""The CAN log as an ASAM MDF4 bus-logging file (``can.mf4``, ``[link] log_format = "mf4"``).

:class:`MdfCanLog` is a python-can :class:`can.Listener` that writes the ASAM MDF 4.1
bus-logging layout: one ``CAN_DataFrame`` channel group (:data:`CAN_DATAFRAME_DTYPE`, the record
python-can's ``MF4Writer`` and Vector tools write) from a bus source, with the DBC attached, so
asammdf's ``MDF.extract_bus_logging``, CANape and Vector tools decode it.

Why not python-can's ``MF4Writer`` itself: it extends the file once per frame (about 80 µs a
frame measured here, 0.4 ms of a 1 ms tick at five frames per tick) and stores timestamps
relative to the wall clock at opening, while the bench stamps frames with simulation time.
:class:`MdfCanLog` appends each frame to lists (O(1), about a microsecond) and writes all records
in one ``MDF.append`` at :meth:`MdfCanLog.stop`, timestamps in seconds from the run start.

:func:`decode_can_mf4` reads such a file back through asammdf's bus-logging API.
"""

from __future__ import annotations

import hashlib
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import can
import numpy as np
from can.util import len2dlc

from hil.errors import HilError

__all__ = ["EPOCH_THRESHOLD_S", "CAN_DATAFRAME_DTYPE", "CanLogError", "MdfCanLog", "decode_can_mf4",
           "default_dbc"]

#: Timestamps below this (s) are sim time since the run start, above it epoch seconds.
EPOCH_THRESHOLD_S = 1e8


class CanLogError(HilError):
    """The MDF4 CAN log cannot be written or read (the message names the file)."""


def default_dbc() -> Path:
    """The bench's DBC, ``hil/data/hil.dbc``."""
    return Path(__file__).resolve().parents[1] / "data" / "hil.dbc"


#: The ASAM MDF 4.1 bus-logging record of a CAN data frame (the ``CAN_DataFrame`` channel group:
#: the layout python-can's ``MF4Writer`` and Vector tools write, classic and FD frames).
CAN_DATAFRAME_DTYPE = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
    ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(64,)u1"),
    ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
    ("CAN_DataFrame.ESI", "<u1"),
])


class MdfCanLog(can.Listener):
    """Log CAN data frames to an MDF4 bus-logging file, written at :meth:`stop`.

    Parameters
    ----------
    path : str or PathLike
        The ``.mf4`` file to write.
    dbc : str or PathLike, optional
        Attached to the file for decoding; default :func:`default_dbc`.
    start_time : datetime, optional
        The file header's start time (default: now); frame timestamps are seconds from it.

    Each :meth:`on_message_received` appends four values to lists (O(1), 0.3 µs measured); the
    records are built and written once, at :meth:`stop`. Remote and error frames are counted in
    :attr:`skipped`, not logged (the bench sends neither).
    """

    def __init__(self, path: str | os.PathLike, dbc: str | os.PathLike | None = None, *,
                 start_time: datetime | None = None):
        self.path = Path(path)
        self.dbc = Path(dbc) if dbc is not None else default_dbc()
        if not self.dbc.is_file():
            raise CanLogError(f"{self.path}: DBC to attach not found: {self.dbc}")
        if self.path.exists():
            raise CanLogError(f"{self.path}: exists already; choose another run folder")
        self.start_time = start_time or datetime.now(timezone.utc)
        self._t: list[float] = []
        self._id: list[int] = []
        self._flags: list[int] = []          # bit 0 extended id, bit 1 tx, bit 2 FD, bit 3 BRS, bit 4 ESI
        self._data: list[bytes] = []
        self._origin_s: float | None = None
        self.skipped = 0
        self._stopped = False

    @property
    def frames(self) -> int:
        """Data frames logged so far."""
        return len(self._t)

    def on_message_received(self, msg: can.Message) -> None:
        """Append one frame. A timestamp below :data:`EPOCH_THRESHOLD_S` is sim time (s since the
        run start) and kept; an epoch timestamp is taken relative to the first one logged."""
        if msg.is_remote_frame or msg.is_error_frame:
            self.skipped += 1
            return
        ts = msg.timestamp or 0.0
        if ts >= EPOCH_THRESHOLD_S:
            if self._origin_s is None:
                self._origin_s = ts
            ts -= self._origin_s
        self._t.append(ts)
        self._id.append(msg.arbitration_id)
        self._flags.append(msg.is_extended_id | (not msg.is_rx) << 1 | msg.is_fd << 2
                           | msg.bitrate_switch << 3 | msg.error_state_indicator << 4)
        self._data.append(bytes(msg.data))

    def records(self) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps_s, records)`` of the frames logged so far (records of
        :data:`CAN_DATAFRAME_DTYPE`)."""
        n = len(self._t)
        rec = np.zeros(n, dtype=CAN_DATAFRAME_DTYPE)
        flags = np.asarray(self._flags, dtype=np.uint8)
        rec["CAN_DataFrame.ID"] = self._id
        rec["CAN_DataFrame.IDE"] = flags & 1
        rec["CAN_DataFrame.Dir"] = (flags >> 1) & 1
        rec["CAN_DataFrame.EDL"] = (flags >> 2) & 1
        rec["CAN_DataFrame.BRS"] = (flags >> 3) & 1
        rec["CAN_DataFrame.ESI"] = (flags >> 4) & 1
        lengths = np.fromiter((len(d) for d in self._data), dtype=np.uint8, count=n)
        rec["CAN_DataFrame.DataLength"] = lengths
        rec["CAN_DataFrame.DLC"] = [len2dlc(int(k)) for k in lengths] if lengths.size and lengths.max() > 8 \
            else lengths
        raw = rec["CAN_DataFrame.DataBytes"]
        for i, d in enumerate(self._data):
            raw[i, :len(d)] = np.frombuffer(d, dtype=np.uint8)
        return np.asarray(self._t, dtype=np.float64), rec

    def stop(self) -> None:
        """Write the file (idempotent): one ``CAN_DataFrame`` channel group, the DBC attached."""
        if self._stopped:
            return
        self._stopped = True
        from asammdf import MDF, Signal, Source

        t, rec = self.records()
        order = np.argsort(t, kind="stable")
        data = self.dbc.read_bytes()
        mdf = MDF(version="4.10")
        try:
            mdf.header.start_time = self.start_time
            mdf.append(Signal(name="CAN_DataFrame", samples=rec[order], timestamps=t[order],
                              attachment=(data, self.dbc.name, hashlib.md5(data).digest()),
                              source=Source("CAN", "CAN", "hil bench CAN log", Source.SOURCE_BUS,
                                            Source.BUS_TYPE_CAN)))
            try:
                mdf.save(self.path, overwrite=True)
            except OSError as exc:
                raise CanLogError(f"{self.path}: cannot write the CAN log: {exc}") from None
        finally:
            mdf.close()


def decode_can_mf4(path: str | os.PathLike, dbc: str | os.PathLike | None = None) -> dict[str, Any]:
    """Decode an MDF4 CAN log with asammdf's ``MDF.extract_bus_logging``.

    Parameters
    ----------
    path : str or PathLike
    dbc : str or PathLike, optional
        Default :func:`default_dbc`.

    Returns
    -------
    dict
        ``"Message.Signal" -> (timestamps_s, values)`` (NumPy arrays; timestamps from the run
        start for a bench log), for every DBC signal of every frame found.
    """
    from asammdf import MDF

    path = Path(path)
    dbc = Path(dbc) if dbc is not None else default_dbc()
    if not path.is_file():
        raise CanLogError(f"{path}: CAN log not found")
    try:
        mdf = MDF(path)
    except Exception as exc:  # asammdf raises many kinds on a non-MDF file
        raise CanLogError(f"{path}: not a readable MDF file: {exc}") from None
    try:
        decoded = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        out: dict[str, Any] = {}
        try:
            for sig in decoded.iter_channels():
                # asammdf names a decoded signal by itself and "Message.Signal" among its display names
                key = next((n for n, kind in sig.display_names.items() if kind == "message"), sig.name)
                out.setdefault(key, (np.asarray(sig.timestamps), np.asarray(sig.samples)))
        finally:
            decoded.close()
    finally:
        mdf.close()
    return out
