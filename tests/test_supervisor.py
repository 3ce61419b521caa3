"""hil.bench.supervisor on its own: the Discard policy on a stand-in FMU, the safe stop and the
operator stop, with no bench around them."""

from __future__ import annotations

import pytest

from hil.bench.state import BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.errors import FmuStepError


class Discard(FmuStepError):
    discard = True


class FakeSlave:
    """An FMU stand-in: integrates x' = 1; steps listed in ``discards`` return Discard (after
    advancing, as a real FMU may), the state can be saved and restored."""

    can_get_set_state = True

    def __init__(self, discards=(), error_at=None):
        self.x, self.discards, self.error_at, self.calls, self.freed = 0.0, list(discards), error_at, [], 0

    def do_step(self, t_s, h):
        self.calls.append((t_s, h))
        self.x += h
        if self.error_at == len(self.calls):
            raise FmuStepError("Error")
        if len(self.calls) in self.discards:
            raise Discard(f"Discard in the step from t = {t_s}")

    def get_state(self):
        return self.x

    def set_state(self, x):
        self.x = x

    def free_state(self, x):
        self.freed += 1


def test_a_discard_is_rolled_back_and_retried_as_two_half_steps():
    sup, fmu = SafetySupervisor(BenchState(), snapshots=True), FakeSlave(discards=[1])
    sup.step_fmu(fmu, "vehicle", 0.0, 0.001)
    assert fmu.calls == [(0.0, 0.001), (0.0, 0.0005), (0.0005, 0.0005)]
    assert fmu.x == pytest.approx(0.001)             # the discarded step was rolled back
    assert sup.fmu_retries["vehicle"] == 1 and fmu.freed == 1


def test_a_second_discard_in_the_retry_ends_the_run():
    sup = SafetySupervisor(BenchState(), snapshots=True)
    with pytest.raises(FmuStepError, match="Discard again in the retry"):
        sup.step_fmu(FakeSlave(discards=[1, 2]), "platform", 0.0, 0.001)


def test_without_a_snapshot_a_discard_that_advanced_the_fmu_is_not_retried():
    """Retrying on a state the FMU already advanced would silently double the step."""
    sup = SafetySupervisor(BenchState(), snapshots=False)
    with pytest.raises(Discard):
        sup.step_fmu(FakeSlave(discards=[1]), "vehicle", 0.0, 0.001)
    assert sup.fmu_retries["vehicle"] == 0


def test_an_error_propagates_at_once():
    sup, fmu = SafetySupervisor(BenchState(), snapshots=True), FakeSlave(error_at=1)
    with pytest.raises(FmuStepError, match="Error"):
        sup.step_fmu(fmu, "vehicle", 0.0, 0.001)
    assert len(fmu.calls) == 1 and fmu.freed == 1


def test_safe_stop_freezes_the_stream_parks_and_ends_when_parked():
    state = BenchState()
    state.pose_cmd, state.sp_to, state.legs_sp = [0.1] * 6, [0.2] * 6, [1.25] * 6
    sup, stops = SafetySupervisor(state), []
    sup.request_stop = lambda reason, failed=False: stops.append((reason, failed))
    sup.begin_safe_stop(100, 0.1, "vehicle FMU failed: boom")
    sup.begin_safe_stop(101, 0.101, "again")                 # once only
    assert state.commands == ["park"] and state.sp_to == [0.1] * 6 and state.legs_to == [1.25] * 6
    state.sample(0.5)                                        # the stream stays where it was
    assert state.pose_cmd == [0.1] * 6 and state.legs_sp == [1.25] * 6
    sup.watch(0.5, "parking")
    assert stops == []
    sup.watch(0.6, "parked")
    assert stops == [("vehicle FMU failed: boom; platform parked at t = 0.600 s", True)]


def test_safe_stop_times_out_naming_the_node_state():
    sup, stops = SafetySupervisor(BenchState()), []
    sup.request_stop = lambda reason, failed=False: stops.append((reason, failed))
    sup.begin_safe_stop(0, 0.0, "cueing failed")
    sup.watch(SafetySupervisor.SAFE_STOP_TIMEOUT_S + 0.01, "engaged")
    assert "did NOT report parked" in stops[0][0] and "engaged" in stops[0][0] and stops[0][1]


@pytest.mark.parametrize("command, end_state", [("park", "parked"), ("estop", "fault")])
def test_operator_stop_sends_the_command_and_completes(command, end_state):
    state, stops = BenchState(), []
    sup = SafetySupervisor(state)
    sup.request_stop = lambda reason, failed=False: stops.append((reason, failed))
    sup.operator_stop(command, 5, 0.005)
    assert state.commands == [command] and sup.stopping
    sup.watch(1.0, end_state)
    assert stops == [(f"operator {command} from the live console; platform {end_state} at t = 1.000 s", False)]
