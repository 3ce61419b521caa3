"""How many examples a hostile-input property test draws.

The fast tier (``pytest -m "not slow"``, a developer's loop) draws a bounded number of examples
so it stays quick; ``.ci/run`` sets ``HIL_FULL_PROPERTIES=1`` and every property runs in full.
"""

from __future__ import annotations

import os

#: True in ``.ci/run`` (and whenever ``HIL_FULL_PROPERTIES=1`` is set): properties run in full.
FULL = os.environ.get("HIL_FULL_PROPERTIES", "") not in ("", "0")


def examples(fast: int, full: int) -> int:
    """``max_examples`` for a property: ``fast`` in a developer's run, ``full`` in CI."""
    return full if FULL else fast
