"""Signal traces as ASAM MDF4 (``.mf4``) files, written and read with asammdf.

The file layout :func:`write_trace_mf4` writes, and :func:`read_trace_mf4` reads back::

    trace.mf4
      header comment   <HDcomment><TX>hil trace</TX><common_properties>
                         <e name="config_hash">...</e>          <- the run's metadata, strings
                         <tree name="versions"><e name="hil">..</e>...</tree>   <- nested dicts
                       </common_properties></HDcomment>
      channel group 0  master channel "time" [s]  +  one float64 channel per signal, with its unit

This is the standard ``HDcomment`` XML of ASAM MDF 4.1 (what CANape and asammdf's GUI show as
the file's properties), written through asammdf's public ``MDF.header.comment``. Samples are
float64, so a value reads back bit-identical (``repr``-written CSV floats and these agree
exactly). The first returned column is always ``time_s``, as in
:func:`hil.analysis.recording.read_trace`.

Foreign files (several channel groups at different rates, e.g. from CANape) are read too:
signals of the group with the most samples keep their samples; those of other groups are
linearly interpolated onto that group's time base (asammdf's ``Signal.interp``), and a note says
so in :attr:`MdfTrace.notes`. Non-numeric channels (byte arrays, strings, bus-logging
structures) are skipped.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from hil.analysis.recording import TraceError
from hil.trace_schema import TIME, unit

__all__ = ["MdfTrace", "write_trace_mf4", "read_trace_mf4", "read_mf4_metadata", "is_mf4"]

#: Name of the master (time) channel inside the file; ``time_s`` outside it.
MASTER_NAME = "time"
_DESCRIPTION = "hil trace"


class MdfTrace(NamedTuple):
    """What :func:`read_trace_mf4` returns when ``with_metadata=True``."""

    names: list[str]
    units: list[str]
    data: np.ndarray
    metadata: dict[str, Any]
    notes: list[str]
    #: True when the header says the file was written by :func:`write_trace_mf4`.
    written_by_hil: bool = False


def is_mf4(path: str | os.PathLike) -> bool:
    """True when ``path`` ends in ``.mf4`` or ``.mdf`` (any case)."""
    return Path(path).suffix.lower() in (".mf4", ".mdf")


def _xml_props(parent: ET.Element, props: Mapping[str, Any], where: str) -> None:
    for key, value in props.items():
        if not isinstance(key, str) or not key:
            raise TraceError(f"{where}: metadata keys must be non-empty strings, found {key!r}")
        if isinstance(value, Mapping):
            _xml_props(ET.SubElement(parent, "tree", name=key), value, f"{where}.{key}")
        else:
            ET.SubElement(parent, "e", name=key).text = "" if value is None else str(value)


def _header_comment(metadata: Mapping[str, Any], where: str) -> str:
    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = _DESCRIPTION
    _xml_props(ET.SubElement(root, "common_properties"), metadata, where)
    return ET.tostring(root, encoding="unicode")


def _parse_props(elem: ET.Element) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for child in elem:
        name = child.attrib.get("name")
        if name is None:
            continue
        if child.tag == "e":
            out[name] = child.text or ""
        elif child.tag in ("tree", "list", "elist"):
            out[name] = _parse_props(child)
    return out


def write_trace_mf4(path: str | os.PathLike, names: Sequence[str], units: Sequence[str], data: np.ndarray,
                    metadata: Mapping[str, Any] | None = None, *, overwrite: bool = False) -> Path:
    """Write a trace as an MDF 4.10 file.

    Parameters
    ----------
    path : str or PathLike
        The ``.mf4`` file to write (its folder must exist).
    names : sequence of str
        Column names; ``names[0]`` is the time column (``time_s``), written as the master channel.
    units : sequence of str
        One unit per column (``"s"`` for time, ``"1"`` if dimensionless).
    data : ndarray, shape (n_rows, len(names))
        The samples, time first (s), strictly increasing time.
    metadata : mapping, optional
        Run metadata for the file header (config hash, versions, scenario ...): str keys; values
        are written as strings, nested mappings as ``<tree>`` elements.
    overwrite : bool
        Replace an existing file; otherwise an existing file raises :class:`TraceError`.

    Returns
    -------
    Path

    Raises
    ------
    TraceError
        Shapes or names disagree (naming what differs), the time column is not strictly
        increasing, the file exists, or it cannot be written.
    """
    from asammdf import MDF, Signal

    path = Path(path)
    names, units = list(names), list(units)
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != len(names) or len(units) != len(names):
        raise TraceError(f"{path}: expected data of shape (n, {len(names)}) and {len(names)} units for the "
                         f"{len(names)} names, found data {data.shape} and {len(units)} units")
    if not names or names[0] != TIME:
        raise TraceError(f"{path}: expected the first column {TIME!r}, found {names[:1]!r}")
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise TraceError(f"{path}: duplicate column name {dup!r}")
    t = data[:, 0]
    if t.size > 1 and (not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0)):
        raise TraceError(f"{path}: {TIME} is not finite and strictly increasing")
    if path.exists() and not overwrite:
        raise TraceError(f"{path}: exists already; choose another run folder or pass overwrite=True")
    mdf = MDF(version="4.10")
    try:
        mdf.header.comment = _header_comment(dict(metadata or {}), f"{path}: metadata")
        signals = [Signal(samples=np.ascontiguousarray(data[:, j]), timestamps=t, name=n, unit=u)
                   for j, (n, u) in enumerate(zip(names, units)) if j > 0]
        if signals:
            mdf.append(signals, comment=_DESCRIPTION, common_timebase=True)
        try:
            mdf.save(path, overwrite=True)
        except OSError as exc:
            raise TraceError(f"{path}: cannot write the trace: {exc}") from None
    finally:
        mdf.close()
    return path


def read_mf4_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The header's ``common_properties`` as a (nested) dict of strings ({} when there are none)."""
    return read_trace_mf4(path, with_metadata=True).metadata


def read_trace_mf4(path: str | os.PathLike, *, with_metadata: bool = False):
    """Read an MDF4 trace (ours or a foreign one).

    Parameters
    ----------
    path : str or PathLike
    with_metadata : bool
        Also return the header metadata and notes (an :class:`MdfTrace`).

    Returns
    -------
    names, units, data
        As :func:`hil.analysis.recording.read_trace`: ``names[0] == "time_s"``, ``units[0] ==
        "s"``, ``data`` float64 of shape (n_rows, len(names)). With ``with_metadata`` an
        :class:`MdfTrace`.

    Raises
    ------
    TraceError
        The file is missing, not MDF, or holds no numeric channel (the file named).
    """
    from asammdf import MDF

    path = Path(path)
    if not path.is_file():
        raise TraceError(f"{path}: trace file not found")
    try:
        mdf = MDF(path)
    except Exception as exc:  # asammdf raises many kinds on a non-MDF file
        raise TraceError(f"{path}: not a readable MDF file: {exc}") from None
    notes: list[str] = []
    try:
        metadata: dict[str, Any] = {}
        ours = False
        comment = mdf.header.comment or ""
        if comment.lstrip().startswith("<"):
            try:
                root = ET.fromstring(comment.replace(' xmlns="http://www.asam.net/mdf/v4"', ""))
                props = root.find(".//common_properties")
                metadata = _parse_props(props) if props is not None else {}
                tx = root.find("TX")
                ours = tx is not None and (tx.text or "").strip() == _DESCRIPTION
            except ET.ParseError:
                notes.append(f"{path}: header comment is not valid XML; metadata ignored")
        by_group: dict[int, list[Any]] = {}
        for sig in mdf.iter_channels(skip_master=True):
            s = np.asarray(sig.samples)
            if s.ndim != 1 or s.dtype.kind not in "fiub" or sig.timestamps.size != s.size:
                continue
            by_group.setdefault(sig.group_index, []).append(sig)
        groups = list(by_group.values())
    finally:
        mdf.close()
    if not groups:
        raise TraceError(f"{path}: no numeric channels in the MDF file")
    base = max(groups, key=lambda g: g[0].timestamps.size)
    t = np.asarray(base[0].timestamps, dtype=np.float64)
    names, units, cols = [TIME], [unit(TIME)], [t]
    for group in [base] + [g for g in groups if g is not base]:
        same = group[0].timestamps.size == t.size and np.array_equal(group[0].timestamps, t)
        for sig in group:
            if sig.name in names or sig.name == MASTER_NAME:
                notes.append(f"{path}: channel {sig.name!r} appears again in another group; kept the first")
                continue
            if not same:
                sig = sig.interp(t, integer_interpolation_mode=0, float_interpolation_mode=1)
            names.append(sig.name)
            units.append(sig.unit or "1")
            cols.append(np.asarray(sig.samples, dtype=np.float64))
        if not same:
            notes.append(f"{path}: {len(group)} channels of another group interpolated onto the time base "
                         f"of the largest group")
    data = np.column_stack(cols)
    if with_metadata:
        return MdfTrace(names, units, data, metadata, notes, ours)
    return names, units, data
