"""Micro-benchmark: what the live console costs the 1 kHz loop per tick.

The loop's side of :mod:`hil.live.snapshot`: ``LiveSnapshot.record(row)`` once per recorded row
(76 columns, the bench's trace), ``set_status`` with a few values, and ``CommandInbox`` checked
empty. Measured alone, then again while a reader thread calls ``read()`` at 10 Hz (the page's
rate) and at 100 Hz (ten times it), because the reader competes for the GIL.

Run: ``python tools/bench_live_snapshot.py [--ticks N]``. Prints µs per call (median of 5
repeats) for a row given as a NumPy array (the recorder's preallocated block) and as a list
of Python floats.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import numpy as np

from hil.live.snapshot import CommandInbox, LiveSnapshot


def per_tick_us(ticks: int, row, snap: LiveSnapshot, inbox: CommandInbox) -> float:
    record, status = snap.record, snap.set_status
    t0 = time.perf_counter()
    for k in range(ticks):
        record(row)
        status(frames_sent=k, deadline_misses=0)
        if inbox:
            inbox.drain()
    return (time.perf_counter() - t0) / ticks * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    args = ap.parse_args()
    names = ["time_s"] + [f"s{i}" for i in range(75)]
    arr = np.linspace(0.0, 1.0, len(names))
    lst = arr.tolist()
    for reader_hz in (0, 10, 100):
        snap, inbox = LiveSnapshot(names, 2048), CommandInbox()
        stop = threading.Event()

        def reader():
            while not stop.wait(1.0 / reader_hz):
                snap.read()
        th = threading.Thread(target=reader, daemon=True) if reader_hz else None
        if th:
            th.start()
        for label, row in (("ndarray row", arr), ("list row", lst)):
            runs = [per_tick_us(args.ticks, row, snap, inbox) for _ in range(5)]
            print(f"reader {reader_hz:>3} Hz  {label:<12} record+status+inbox: "
                  f"median {statistics.median(runs):.2f} us/tick (min {min(runs):.2f}, max {max(runs):.2f})")
        stop.set()
        if th:
            th.join()
    snap = LiveSnapshot(names, 2048)
    for _ in range(2048):
        snap.record(arr)
    t0 = time.perf_counter()
    for _ in range(200):
        snap.read()
    print(f"page thread: read() of 2048 rows x {len(names)}: {(time.perf_counter() - t0) / 200 * 1e6:.0f} us")
    # the page's whole 10 Hz update (runs in the server thread; it holds the GIL meanwhile)
    from bokeh.document import Document

    from hil.analysis.recording import read_trace
    from hil.live.page import LivePage
    from hil.platform.kinematics import load_platform
    from pathlib import Path

    gnames, gunits, gdata = read_trace(Path(__file__).resolve().parents[1] / "tests/golden/double_lane_change_mpc.csv")
    snap = LiveSnapshot(gnames, 2048, gunits)
    for r in gdata:
        snap.record(r)
    page = LivePage(load_platform(), snapshot=snap)
    page.build(Document())
    t0 = time.perf_counter()
    for _ in range(50):
        page.update()
    dt = (time.perf_counter() - t0) / 50
    print(f"page thread: one page update {dt * 1e3:.2f} ms, i.e. {dt * 10 * 100:.1f} % of a core at 10 Hz")

if __name__ == "__main__":
    main()
