"""Real-time process set-up (hil.cosim.realtime): refused requests fall back, printed once, undone."""

from __future__ import annotations

import os

import pytest

from hil.cosim import realtime


def test_a_refused_request_is_printed_once_and_the_run_goes_on(monkeypatch, capsys):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "_PRINTED", set())
    grants = [realtime.claim(None, fifo_priority=10, lock_memory=False, who="test loop") for _ in range(3)]
    err = capsys.readouterr().err
    assert err.count("SCHED_FIFO priority 10") == 1 and "not granted" in err and "test loop" in err
    for g in grants:
        assert "sched_fifo" not in g.applied and len(g.fallbacks) == 1
        g.restore()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")
def test_pinning_is_restored_and_cores_split_between_loop_and_worker():
    before = os.sched_getaffinity(0)
    g = realtime.claim(min(before), fifo_priority=None, lock_memory=False)
    assert os.sched_getaffinity(0) == {min(before)}
    g.restore()
    g.restore()                                   # idempotent
    assert os.sched_getaffinity(0) == before
    loop, worker = realtime.split_cores()
    if len(before) >= 2:
        assert loop != worker and {loop, worker} <= before
    else:
        assert loop is worker is None
