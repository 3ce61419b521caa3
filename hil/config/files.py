"""Reading the text files a user hands the bench: one decoder, one set of bounds.

Every text input the command line reads (bench configs, ``--params``, platform geometry,
scenarios, suites, tuning files, FMU build configs, ``hil regress`` tolerances, ``--units`` and
``--map``, telemetry and foreign-trace CSVs) is read here, so a bad file is always the same kind
of one-line :class:`~hil.errors.ConfigError` naming the file, what was expected and what was found:

* **size**, checked with ``stat`` before a byte is read and again while reading (a file that
  grows, a pipe): at most :data:`MAX_TOML_BYTES` for a TOML file, :data:`MAX_CSV_BYTES` for a CSV;
* **encoding**: UTF-8 (ASCII is UTF-8); a leading byte-order mark (``EF BB BF``, which
  spreadsheet programs write) is dropped; a byte that is not UTF-8 is reported with its byte
  offset in the file and its line;
* **line length** (CSV, read line by line, never the whole file at once): at most
  :data:`MAX_LINE_BYTES` a line, which is also the longest field the ``csv`` module accepts
  (``csv.field_size_limit()``): a longer field is reported as a long line before ``csv`` sees it.

>>> import tempfile, os
>>> with tempfile.NamedTemporaryFile("wb", suffix=".csv", delete=False) as fh:
...     _ = fh.write(b"\\xef\\xbb\\xbftime_s,x_m\\n0.0,1.5\\n")
>>> [(n, csv_fields(line, n, fh.name)) for n, line in iter_lines(fh.name, what="CSV")]
[(1, ['time_s', 'x_m']), (2, ['0.0', '1.5'])]
>>> os.unlink(fh.name)
"""

from __future__ import annotations

import csv
import os
import tomllib
from pathlib import Path
from typing import Any, Iterator

from hil.errors import ConfigError, OutputError

__all__ = ["MAX_TOML_BYTES", "MAX_CSV_BYTES", "MAX_LINE_BYTES", "read_text", "read_toml", "iter_lines",
           "csv_fields", "write_text"]

#: Largest TOML file read, bytes (16 MiB): the shipped configs, scenarios and suites are a few kB;
#: a larger one is not a hand-written parameter file.
MAX_TOML_BYTES = 16 * 1024 * 1024
#: Largest CSV file read, bytes (512 MiB): two hours of 1 kHz telemetry at ~70 bytes a row (the
#: seven required columns to six digits); a longer recording is cut or resampled before a run
#: (``run.duration_s`` is at most 10 h, and the replay is resampled onto the tick grid anyway).
MAX_CSV_BYTES = 512 * 1024 * 1024
#: Longest CSV line, bytes (128 KiB = ``csv.field_size_limit()``): ~5 000 columns of 25 characters;
#: a field can be no longer than its line, so ``csv``'s own field limit is never the one that trips.
MAX_LINE_BYTES = 128 * 1024

_BOM = b"\xef\xbb\xbf"


def _size_error(path: Path, what: str, limit: int, found: str) -> ConfigError:
    return ConfigError(f"{what} too large: expected at most {limit} bytes ({limit / 2**20:g} MiB), "
                       f"found {found}", file=str(path))


def _open_checked(path: Path, what: str, max_bytes: int):
    """``path`` opened for binary reading after its size was checked with ``stat``."""
    try:
        size = path.stat().st_size
        if path.is_dir():
            raise ConfigError(f"expected a {what}, found a folder", file=str(path))
        if size > max_bytes:
            raise _size_error(path, what, max_bytes, f"{size} bytes")
        return path.open("rb")
    except FileNotFoundError:
        raise ConfigError("file not found", file=str(path)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None


def _decode(data: bytes, path: Path, *, offset: int = 0, line: int = 1, what: str = "file") -> str:
    """``data`` (the bytes of ``path`` from byte ``offset``, which is on line ``line``) as text."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        at = offset + exc.start
        ln = line + data.count(b"\n", 0, exc.start)
        raise ConfigError(f"line {ln}: byte {at} (0x{data[exc.start]:02x}) is not UTF-8 text; expected a "
                          f"UTF-8 (or ASCII) {what}", file=str(path)) from None


def read_text(path: str | os.PathLike, *, what: str = "file", max_bytes: int = MAX_TOML_BYTES) -> str:
    """The whole of a small text file ``path`` as a string (UTF-8, a leading BOM dropped).

    Raises :class:`ConfigError` naming the file when it is missing, unreadable, larger than
    ``max_bytes`` (checked before reading) or not UTF-8 (the byte offset and line named).
    """
    path = Path(path)
    with _open_checked(path, what, max_bytes) as fh:
        try:
            data = fh.read(max_bytes + 1)
        except OSError as exc:
            raise ConfigError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None
    if len(data) > max_bytes:
        raise _size_error(path, what, max_bytes, "more while reading")
    skip = len(_BOM) if data.startswith(_BOM) else 0
    return _decode(data[skip:], path, offset=skip, what=what)


def read_toml(path: str | os.PathLike, *, max_bytes: int = MAX_TOML_BYTES) -> dict[str, Any]:
    """A TOML file read with :func:`read_text` and parsed; any failure is one :class:`ConfigError`
    naming the file (``malformed TOML: ... (at line L, column C)``)."""
    path = Path(path)
    text = read_text(path, what="TOML file", max_bytes=max_bytes)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML: {exc}", file=str(path)) from None
    except RecursionError:
        raise ConfigError("malformed TOML: arrays or tables nested too deeply", file=str(path)) from None
    except ValueError as exc:   # an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise ConfigError(f"malformed TOML: {exc}", file=str(path)) from None


def iter_lines(path: str | os.PathLike, *, what: str = "CSV file", max_bytes: int = MAX_CSV_BYTES,
               max_line_bytes: int = MAX_LINE_BYTES) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of every line of ``path`` (1-based; ``\\n`` or ``\\r\\n`` removed).

    The file's size is checked with ``stat`` before reading, then it is read one bounded line at a
    time (never the whole file at once); a BOM at the start is dropped. A file over ``max_bytes``,
    a line over ``max_line_bytes`` or bytes that are not UTF-8 raise :class:`ConfigError` naming
    the file, the limit or the byte offset, and the line.
    """
    path = Path(path)
    with _open_checked(path, what, max_bytes) as fh:
        offset, lineno = 0, 0
        while True:
            try:
                raw = fh.readline(max_line_bytes + 2)         # the longest line and its "\r\n"
            except OSError as exc:
                raise ConfigError(f"cannot read: {exc.strerror or exc}", file=str(path)) from None
            if not raw:
                return
            lineno += 1
            start = offset
            offset += len(raw)
            if offset > max_bytes:
                raise _size_error(path, what, max_bytes, "more while reading")
            raw = raw.removesuffix(b"\n").removesuffix(b"\r")
            if len(raw) > max_line_bytes:
                raise ConfigError(f"line {lineno}: line too long: expected at most {max_line_bytes} bytes "
                                  f"a line, found more", file=str(path))
            if lineno == 1 and raw.startswith(_BOM):
                raw, start = raw[len(_BOM):], start + len(_BOM)
            yield lineno, _decode(raw, path, offset=start, line=lineno, what=what)


def csv_fields(text: str, lineno: int, path: str | os.PathLike) -> list[str]:
    """The fields of one CSV line (quoted fields allowed, a record does not span lines)."""
    try:
        return next(csv.reader([text], strict=True), [])
    except csv.Error as exc:
        raise ConfigError(f"line {lineno}: malformed CSV: {exc}", file=str(path)) from None


def write_text(path: str | os.PathLike, text: str, *, what: str = "file") -> Path:
    """Write ``text`` (UTF-8) to ``path``; an ``OSError`` (disk full, no permission, no such folder)
    is an :class:`OutputError` naming the path, which the write's own error often does not."""
    path = Path(path)
    try:
        with path.open("w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as exc:
        raise OutputError(path, exc, what) from None
    return path
