"""CAN logs: python-can's writers, chosen by file suffix (``.blf``, ``.asc``, ``.csv``, ``.log``, ...).

A :class:`CanLink` hands every frame it sends or receives to the writer's public
``on_message_received`` (``is_rx`` False for sent frames); :func:`open_log` opens the writer and
names the file in the error when it cannot.
"""

from __future__ import annotations

from pathlib import Path

import can

from hil.errors import ConfigError

__all__ = ["open_log"]


def open_log(log_path: str | Path, *, realtime: bool = False) -> can.Listener:
    """A python-can writer for ``log_path`` (format from the suffix), ready for frames.

    ``.mf4`` is written by :class:`hil.can.mdf_log.MdfCanLog` (an ASAM MDF4 bus-logging file that
    asammdf's ``extract_bus_logging`` decodes with the DBC); every other suffix by ``can.Logger``.

    ``realtime``: a BLF log is written uncompressed in 16 KiB containers (python-can's
    ``BLFWriter(compression_level=0, max_container_size=...)``): its default zlib-compresses a
    128 KiB container in the caller's thread every ~1.2 s of a 1 kHz link, milliseconds inside one
    tick. The file is about 3x larger; any BLF reader reads it.

    Raises
    ------
    ConfigError
        The suffix names no python-can writer, or the file cannot be created.
    """
    if Path(log_path).suffix.lower() == ".mf4":
        from hil.can.mdf_log import MdfCanLog     # asammdf's bus-logging layout, sim-time stamps
        return MdfCanLog(log_path)
    kwargs = {}
    if realtime and Path(log_path).suffix.lower() == ".blf":
        kwargs = {"compression_level": 0, "max_container_size": 16 * 1024}
    try:
        return can.Logger(str(log_path), **kwargs)
    except ValueError as exc:
        raise ConfigError(f"no python-can writer for the suffix {Path(log_path).suffix!r}: {exc}",
                          file=str(log_path)) from None
    except OSError as exc:
        raise ConfigError(f"cannot open the CAN log: {exc}", file=str(log_path)) from None
