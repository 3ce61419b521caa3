"""CAN logs: python-can's writers, chosen by file suffix (``.blf``, ``.asc``, ``.csv``, ``.log``, ...).

A :class:`CanLink` hands every frame it sends or receives to the writer's public
``on_message_received`` (``is_rx`` False for sent frames); :func:`open_log` opens the writer and
names the file in the error when it cannot.
"""

from __future__ import annotations

from pathlib import Path

import can
from can.util import channel2int

from hil.errors import ConfigError

__all__ = ["BlfLog", "open_log"]

#: A BLF object header stores the channel as an unsigned 16-bit number, one more than python-can's
#: 0-based channel: the largest channel a BLF file can hold.
BLF_MAX_CHANNEL = 0xFFFF - 1


class BlfLog(can.Listener):
    """python-can's ``BLFWriter`` for channel names a BLF file cannot number.

    The writer numbers a frame's channel by the digits that end its name (``vcan3`` is channel 3)
    and packs that into 16 bits, so a frame whose channel name ends in a larger number (a channel
    named ``rig-20261224``, or ``hil-7f3a123456``) made it raise ``struct.error`` mid-run. Such a
    frame is written on the writer's default channel (1 in the file, 0 as python-can reads it back),
    as are frames of a name without digits (``hil``, the bench's default); every other frame as
    python-can numbers it. Each channel name is checked once.
    """

    def __init__(self, writer: can.Listener):
        self.writer = writer
        self._fits: dict = {None: True}

    def on_message_received(self, msg: can.Message) -> None:
        channel = msg.channel
        fits = self._fits.get(channel)
        if fits is None:
            number = channel2int(channel)
            fits = self._fits[channel] = number is None or 0 <= number <= BLF_MAX_CHANNEL
        if not fits:
            msg.channel = None              # the writer's default channel
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        self.writer.stop()


def open_log(log_path: str | Path, *, realtime: bool = False) -> can.Listener:
    """A python-can writer for ``log_path`` (format from the suffix), ready for frames.

    ``.mf4`` is written by :class:`hil.can.mdf_log.MdfCanLog` (an ASAM MDF4 bus-logging file that
    asammdf's ``extract_bus_logging`` decodes with the DBC); every other suffix by ``can.Logger``.

    ``realtime``: a BLF log is written uncompressed in 16 KiB containers (python-can's
    ``BLFWriter(compression_level=0, max_container_size=...)``): its default zlib-compresses a
    128 KiB container in the caller's thread every ~1.2 s of a 1 kHz link, milliseconds inside one
    tick. The file is about 3x larger; any BLF reader reads it. A BLF log is a :class:`BlfLog`
    (a channel name ending in a number beyond 16 bits is logged on the default channel).

    Raises
    ------
    ConfigError
        The suffix names no python-can writer, or the file cannot be created.
    """
    if Path(log_path).suffix.lower() == ".mf4":
        from hil.can.mdf_log import MdfCanLog     # asammdf's bus-logging layout, sim-time stamps
        return MdfCanLog(log_path)
    blf = Path(log_path).suffix.lower() == ".blf"
    kwargs = {"compression_level": 0, "max_container_size": 16 * 1024} if realtime and blf else {}
    try:
        writer = can.Logger(str(log_path), **kwargs)
        return BlfLog(writer) if blf else writer
    except ValueError as exc:
        raise ConfigError(f"no python-can writer for the suffix {Path(log_path).suffix!r}: {exc}",
                          file=str(log_path)) from None
    except OSError as exc:
        raise ConfigError(f"cannot open the CAN log: {exc}", file=str(log_path)) from None
