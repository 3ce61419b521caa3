"""The exceptions of hil, one narrow tree::

    HilError                      base; the CLI prints it on one line and exits 2
     +-- ConfigError              a config/geometry/scenario file or key is wrong
     +-- OutputError              an output file or folder cannot be written (disk full, no permission)
     +-- FmuError                 an FMU is missing, unusable or does not fill its role
     |    +-- FmuStepError        an FMU returned Discard/Error or non-finite outputs during a run
     +-- BuildError               an FMU could not be built (compiler, cmake, sources)
     +-- KinematicsError          a pose/leg set is unreachable (outside the envelope, FK diverged)
     +-- CueingError              a cueing algorithm was given bad parameters or input
"""

from __future__ import annotations

import unicodedata


def one_line(text: object) -> str:
    """``text`` as one printable line: every control character or line break in it (a hostile
    file's header echoed in a message may hold ``\\r``, ``\\x0b`` or ``\\u2028``) written as its
    escape, the rest kept (``°``, ``µ``). The CLI prints every error through this.

    >>> one_line("a\\rb\\u2028c: 5 °C")
    'a\\\\rb\\\\u2028c: 5 °C'
    """
    out = []
    for ch in str(text):
        if ch == "\t" or (unicodedata.category(ch)[0] != "C" and ch not in "\u2028\u2029\x85"):
            out.append(ch)
        else:
            out.append(repr(ch)[1:-1])
    return "".join(out)


class HilError(Exception):
    """Base class of every error hil raises on purpose."""


class ConfigError(HilError, ValueError):
    """A configuration value is wrong.

    The message names the file, the key path, what was expected and what was found.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        self.detail = message
        where = ""
        if file and key:
            where = f"{file}: {key}: "
        elif file:
            where = f"{file}: "
        elif key:
            where = f"{key}: "
        super().__init__(where + message)

    def in_file(self, file: str | None) -> "ConfigError":
        """This error, located in ``file`` if it names no file yet (a part that checks a key of a
        config it did not read, such as the platform node, leaves the file to its caller)."""
        if self.file or not file:
            return self
        return ConfigError(self.detail, file=file, key=self.key)


class OutputError(HilError):
    """An output (a run folder, a report, a tuned-parameter file) cannot be written.

    The message names the path and the operating system's reason (``No space left on device``,
    ``Permission denied``); an ``OSError`` of a write often carries no file name of its own.
    """

    def __init__(self, path: object, exc: OSError, what: str = "file"):
        self.path = str(path)
        super().__init__(f"{path}: cannot write the {what}: {exc.strerror or exc}")


class FmuError(HilError):
    """An FMU cannot be used (missing, not an FMU, wrong kind, a role variable missing...)."""


class FmuStepError(FmuError):
    """An FMU failed during a step (Discard, Error, Fatal, or NaN outputs)."""


class BuildError(HilError):
    """An FMU could not be built."""


class KinematicsError(HilError, ValueError):
    """A pose or a set of leg lengths is outside what the platform can reach."""


class CueingError(HilError, ValueError):
    """A cueing algorithm got parameters or input it cannot work with."""
