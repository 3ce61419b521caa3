"""The shared-memory block between the bench's loop and its cueing worker (:mod:`hil.bench.cueing_process`).

One :class:`multiprocessing.shared_memory.SharedMemory` block of float64 words, laid out by a
:class:`BlockLayout` and read and written through a :class:`PlanBlock` (both sides of every slot
here, so the layout has one definition):

* word 0 counts the control messages the loop has sent on the connection (the worker reads them
  when the count moved, on any wake-up);
* ``slots`` request slots: the head :data:`REQUEST_HEAD` (sequence word, motion kind, motion
  words, preview samples, injected-status bytes), then the motion (room for ``motion_words``:
  the vehicle output vector :data:`~hil.signals.VEHICLE_OUT` or a :class:`~hil.motion.VehicleMotion`)
  and the preview (:data:`MOTION_WORDS` per sample, or a
  :class:`~hil.scenario.road_preview.RoadState` in its first words);
* ``slots`` plan slots laid out by :data:`PLAN_FIELDS` (sequence word, kind, IK clamped, solve
  time, text flag, pose, legs);
* ``slots`` byte fields for an injected solver status (a ``piqp.PIQP_*`` name).

Request ``n`` and its plan use slot ``n % slots``; ``slots`` must exceed the requests in flight.

Sequence protocol (one writer and one reader per slot): the writer sets the slot's sequence word
to 0, writes the words, then sets it to ``n + 1``; the reader takes the slot only if the word read
before the words and again after them is ``n + 1``. CPython makes each store as the code says, and
x86-64 keeps stores (and loads) in program order, so a reader that sees ``n + 1`` sees the words
written before it, and a slot being rewritten under it shows 0 or a later number.

Every float crosses as the float64 it is, so the worker steps on bit for bit the inputs the
loop's inline cueing would (tested).
"""

from __future__ import annotations

import platform
from dataclasses import dataclass

import numpy as np

from hil.motion import (MOTION_FIELDS, MOTION_WORDS, PreviewWords, motion_from_words,  # noqa: F401 (re-exported)
                        motion_words, preview_words)
from hil.scenario.road_preview import ROAD_STATE_WORDS, RoadState

assert ROAD_STATE_WORDS <= MOTION_WORDS                  # a road state fits a preview sample's room

#: The lock-free slot protocol relies on x86-64's store and load order (module docstring); on
#: other machines the bench runs the cueing inline (``cueing.process = "auto"``) and refuses
#: ``"worker"`` with a clear error (:func:`hil.bench.builder.cueing_process`).
ORDERED_STORES = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686", "x86")

__all__ = ["ORDERED_STORES", "MOTION_FIELDS", "MOTION_WORDS", "KINDS", "motion_words", "motion_from_words", "BlockLayout", "PlanBlock",
           "SKIPPED", "PLAN_FIELDS", "REQUEST_HEAD"]

#: A plan's kinds (:class:`hil.bench.cueing_process.Plan`), by their code in the block.
KINDS = ("ok", "overrun", "fallback", "exception")
_KIND_CODE = {k: float(i) for i, k in enumerate(KINDS)}



def _fields(*widths: tuple[str, int]) -> tuple[dict[str, slice], int]:
    """Consecutive named fields of a slot (name, words) -> each one's slice, and the slot's words."""
    out, a = {}, 0
    for name, n in widths:
        out[name] = slice(a, a + n)
        a += n
    return out, a


#: A request slot's head, word by word, the one definition of its layout (the motion's
#: ``motion_words`` and the preview's room follow it): the sequence word, the motion kind (0: the
#: vehicle output vector, 1: a VehicleMotion), the motion's words, the preview samples (-1: none,
#: -2: a RoadState) and the injected status's bytes.
REQUEST_HEAD, _REQ_HEAD = _fields(("seq", 1), ("kind", 1), ("motion_words", 1), ("preview_samples", 1),
                                  ("inject_bytes", 1))
_REQ_SEQ = REQUEST_HEAD["seq"].start
#: A plan slot, word by word, the one definition of its layout: the sequence word, the kind (index
#: in :data:`KINDS`), IK clamped, solve time (s), text (the status and message came on the
#: connection), the pose (6) and the legs (6). :meth:`PlanBlock.put_plan` and
#: :meth:`PlanBlock.get_plan` write and read through these slices.
PLAN_FIELDS, _PLAN_WORDS = _fields(("seq", 1), ("kind", 1), ("ik_clamped", 1), ("solve_time_s", 1),
                                   ("text", 1), ("pose", 6), ("legs_m", 6))
_INJECT_BYTES = 128
_ZEROS6 = (0.0,) * 6
#: :meth:`PlanBlock.get_request` of a request overwritten by a later one before the worker read it.
SKIPPED = "skipped"


@dataclass(frozen=True)
class BlockLayout:
    """The block's size: ``slots`` of each kind, room for ``motion_words`` motion words and
    ``preview_samples`` preview samples per request (picklable: the worker gets it at spawn)."""

    slots: int
    motion_words: int
    preview_samples: int

    @property
    def request_words(self) -> int:
        return _REQ_HEAD + self.motion_words + self.preview_samples * MOTION_WORDS

    @property
    def size(self) -> int:
        """Bytes of the block."""
        return 8 * (1 + self.slots * (self.request_words + _PLAN_WORDS)) + self.slots * _INJECT_BYTES


class PlanBlock:
    """Both sides' access to a block laid out by ``layout`` over ``buf`` (a ``SharedMemory.buf``).

    :meth:`release` drops the views (before the ``SharedMemory`` is closed)."""

    def __init__(self, layout: BlockLayout, buf):
        self.layout = layout
        s, rw = layout.slots, layout.request_words
        self._control = np.ndarray((1,), np.float64, buffer=buf)
        self._requests = np.ndarray((s, rw), np.float64, buffer=buf, offset=8)
        self._plans = np.ndarray((s, _PLAN_WORDS), np.float64, buffer=buf, offset=8 * (1 + s * rw))
        self._inject = np.ndarray((s, _INJECT_BYTES), np.uint8, buffer=buf, offset=8 * (1 + s * (rw + _PLAN_WORDS)))

    def release(self) -> None:
        self._control = self._requests = self._plans = self._inject = None

    # -- the control count (loop: writes, worker: reads) -----------------------------------------

    def announce_control(self) -> None:
        """One more control message is on the connection (call after sending it)."""
        self._control[0] += 1.0

    @property
    def controls(self) -> int:
        return int(self._control[0])

    # -- requests (loop: writes, worker: reads) ---------------------------------------------------

    def put_request(self, n: int, motion, preview=None, inject: str | None = None) -> None:
        """Request ``n``: ``motion`` (the vehicle output vector as a list, or a VehicleMotion),
        ``preview`` (a sequence of VehicleMotion, a RoadState, or None), ``inject`` (a solver status name)."""
        layout = self.layout
        slot = n % layout.slots
        row = self._requests[slot]
        row[_REQ_SEQ] = 0.0
        if isinstance(motion, list):
            kind, words = 0.0, motion
        else:
            kind, words = 1.0, motion_words(motion)
        m = len(words)
        if m > layout.motion_words:
            raise ValueError(f"cueing worker: a motion of {m} words, room for {layout.motion_words}")
        n_preview = -1
        if isinstance(preview, RoadState):
            if layout.preview_samples < 1:
                raise ValueError("cueing worker: a road state, no room for a preview")
            a = _REQ_HEAD + layout.motion_words
            row[a:a + ROAD_STATE_WORDS] = preview
            n_preview = -2
        elif preview is not None:
            n_preview = len(preview)
            if n_preview > layout.preview_samples:
                raise ValueError(f"cueing worker: a preview of {n_preview} samples, room for {layout.preview_samples}")
            if n_preview:
                a = _REQ_HEAD + layout.motion_words
                row[a:a + n_preview * MOTION_WORDS] = np.ravel(preview_words(preview))
        n_inject = 0
        if inject is not None:
            raw = str(inject).encode()
            n_inject = len(raw)
            if n_inject > _INJECT_BYTES:
                raise ValueError(f"cueing worker: an injected status of {n_inject} bytes, room for {_INJECT_BYTES}")
            self._inject[slot, :n_inject] = np.frombuffer(raw, np.uint8)
        head = REQUEST_HEAD
        row[head["kind"]], row[head["motion_words"]] = kind, m
        row[head["preview_samples"]], row[head["inject_bytes"]] = n_preview, n_inject
        row[_REQ_HEAD:_REQ_HEAD + m] = words
        row[_REQ_SEQ] = n + 1

    def get_request(self, n: int):
        """Request ``n`` as ``(motion, preview, inject)``; None if not written yet (or being
        written: its wake-up follows), :data:`SKIPPED` if a later request took its slot."""
        requests = self._requests
        slot = n % self.layout.slots
        seq = requests[slot, _REQ_SEQ]
        if seq < n + 1:
            return None
        if seq > n + 1:
            return SKIPPED
        row = requests[slot]
        words = row[:_REQ_HEAD + self.layout.motion_words].tolist()
        head = REQUEST_HEAD
        kind, m, n_preview, n_inject = (int(words[head[f].start]) for f in
                                        ("kind", "motion_words", "preview_samples", "inject_bytes"))
        a = _REQ_HEAD
        motion = words[a:a + m] if kind == 0 else motion_from_words(words[a:a + m])
        b = a + self.layout.motion_words
        if n_preview == -2:
            preview = RoadState(row[b:b + ROAD_STATE_WORDS].tolist())
        else:
            preview = None if n_preview < 0 else PreviewWords(                  # its motions built on access
                row[b:b + n_preview * MOTION_WORDS].reshape(n_preview, MOTION_WORDS).copy())
        inject = self._inject[slot, :n_inject].tobytes().decode() if n_inject else None
        if requests[slot, _REQ_SEQ] != n + 1:
            return SKIPPED                           # rewritten while read
        return motion, preview, inject

    # -- plans (worker: writes, loop: reads) ------------------------------------------------------

    def put_plan(self, n: int, kind: str, ik_clamped: bool, solve_time_s: float, text: bool, pose, legs_m) -> None:
        """Plan ``n``; empty ``pose``/``legs_m`` (a failed step) as zeros."""
        out, f = self._plans[n % self.layout.slots], PLAN_FIELDS
        out[f["seq"]] = 0.0
        out[f["kind"]], out[f["ik_clamped"]] = _KIND_CODE[kind], float(ik_clamped)
        out[f["solve_time_s"]], out[f["text"]] = solve_time_s, float(text)
        out[f["pose"]] = pose or _ZEROS6
        out[f["legs_m"]] = legs_m or _ZEROS6
        out[f["seq"]] = n + 1

    def get_plan(self, n: int):
        """Plan ``n`` as ``(kind, ik_clamped, solve_time_s, text, pose, legs_m)``, or None if it is
        not (completely) there."""
        row, f = self._plans[n % self.layout.slots], PLAN_FIELDS
        seq = f["seq"].start
        if row[seq] != n + 1:
            return None
        w = row.tolist()
        if row[seq] != n + 1:
            return None                              # rewritten while read
        return (KINDS[int(w[f["kind"].start])], bool(w[f["ik_clamped"].start]), w[f["solve_time_s"].start],
                bool(w[f["text"].start]), w[f["pose"]], w[f["legs_m"]])
