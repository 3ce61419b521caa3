"""Generated tables in the docs: one marked section per table, rewritten only by a tools/ command.

A generated section in a Markdown file looks like this::

    <!-- table:cueing-standard -->
    ...the table, the command that made it, the machine and the date...
    <!-- /table:cueing-standard -->

``tools/results.py`` and ``tools/performance.py`` measure, then call :func:`update_files` with the
new sections; every file given with ``--update`` that holds a marker of that name gets the new text
between its markers (the README holds the headline tables, ``docs/results.md`` and
``docs/performance.md`` all of them). Text outside the markers is never touched, and a marker with
no table of that name is left as it is. The machine and the date are part of each table, so a
number always says where and when it was measured.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
from pathlib import Path
from typing import Iterable, Mapping, Sequence

_BEGIN = "<!-- table:{name} -->"
_END = "<!-- /table:{name} -->"
_SECTION = re.compile(r"<!-- table:(?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)<!-- /table:(?P=name) -->", re.S)


def machine() -> str:
    """One line naming the machine this process runs on: cores, CPU model, memory, OS, Python."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return (f"{os.cpu_count()} × {cpu}{mem}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def stamp() -> str:
    """Today's date (UTC), for the line under a table."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")


def table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table; ``None`` cells are written as an en dash."""
    def cell(v: object) -> str:
        return "–" if v is None else str(v)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def provenance(command: str, extra: str = "") -> str:
    """The line under a generated table: the command, the machine, the date."""
    tail = f" {extra}" if extra else ""
    return f"`{command}` on {machine()}, {stamp()}.{tail}"


def sections_in(text: str) -> list[str]:
    """The names of the generated sections in a Markdown text, in order."""
    return [m.group("name") for m in _SECTION.finditer(text)]


def replace_sections(text: str, sections: Mapping[str, str]) -> tuple[str, list[str]]:
    """``text`` with each marked section whose name is in ``sections`` rewritten; and the names done."""
    done: list[str] = []

    def sub(m: re.Match) -> str:
        name = m.group("name")
        if name not in sections:
            return m.group(0)
        done.append(name)
        return f"{_BEGIN.format(name=name)}\n{sections[name].rstrip()}\n{_END.format(name=name)}"

    return _SECTION.sub(sub, text), done


def update_files(paths: Sequence[str | Path], sections: Mapping[str, str]) -> None:
    """Rewrite the named sections in every file of ``paths``; print what each file got."""
    for path in paths:
        p = Path(path)
        new, done = replace_sections(p.read_text(encoding="utf-8"), sections)
        p.write_text(new, encoding="utf-8")
        print(f"{p}: {', '.join(done) if done else 'no matching section'}")


def main(argv: Sequence[str] | None = None) -> int:
    """``python tools/doc_tables.py FILE ...``: list the generated sections of each file."""
    ap = argparse.ArgumentParser(description="List the generated table sections of Markdown files.")
    ap.add_argument("files", nargs="+")
    args = ap.parse_args(argv)
    for f in args.files:
        print(f"{f}: {', '.join(sections_in(Path(f).read_text(encoding='utf-8'))) or '(none)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
