"""MPC: the score's normalisation in the cost (``score_force_weights``): a force channel the drive
has not excited above its threshold is weighted ``q_force_unexcited``, an excited one ``q_force``."""

import numpy as np
import pytest

from hil.cueing.base import VehicleMotion
from hil.cueing.mpc import MpcParams, create
from hil.errors import ConfigError
from hil.platform.kinematics import load_platform

G = 9.81
SMALL_GRID = ((10, 0.01), (5, 0.05), (6, 0.2))      # 1.55 s, fast for tests


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def _force_weights(mpc) -> list[float]:
    """The tracking weight of each group's force channel in the QP it solves now (x, y, z order
    of the groups: longitudinal, lateral, heave and yaw)."""
    out = []
    for sub in mpc.subproblems:
        (j,) = np.flatnonzero(sub.group.outputs >= 3)
        out.append(float(sub.qp.q[j]))
    return out


@pytest.mark.slow
def test_only_the_channel_the_vehicle_excites_gets_the_light_force_weight(platform):
    mpc = create({"grid": SMALL_GRID, "hot_start": False, "score_force_weights": True, "q_force": [1.0, 2.0, 3.0],
                  "q_force_unexcited": [100.0, 200.0, 300.0]}, platform, 0.01)
    assert _force_weights(mpc) == [100.0, 200.0, 300.0]          # before the drive: nothing excited
    at_rest = VehicleMotion(np.array([0.0, 0.0, -G]), np.zeros(3))
    for _ in range(20):
        mpc.step(at_rest)
    assert _force_weights(mpc) == [100.0, 200.0, 300.0]
    turn = VehicleMotion(np.array([0.0, 3.0, -G]), np.zeros(3))   # a sustained 3 m/s^2 lateral force
    for _ in range(50):
        sp = mpc.step(turn)
        assert sp.status == "ok"
    assert _force_weights(mpc) == [100.0, 2.0, 300.0]
    mpc.reset()
    assert _force_weights(mpc) == [100.0, 200.0, 300.0]


def test_the_decay_reference_keeps_the_fixed_weights_by_default(platform):
    mpc = create({"grid": SMALL_GRID, "hot_start": False, "q_force": [1.0, 2.0, 3.0]}, platform, 0.01)
    turn = VehicleMotion(np.array([0.0, 3.0, -G]), np.zeros(3))
    for _ in range(5):
        mpc.step(turn)
    assert _force_weights(mpc) == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("params, on", [({"reference": "oracle"}, False), ({"reference": "road"}, False),
                                        ({"reference": "decay"}, False), ({"reference": "hold"}, False),
                                        ({"reference": "oracle", "score_force_weights": True}, True),
                                        ({"reference": "decay", "score_force_weights": True}, True)])
def test_it_is_an_option_off_by_default_for_every_reference(params, on):
    assert MpcParams.from_dict(params).uses_score_force_weights is on


@pytest.mark.parametrize("params, key", [({"excited_ratio": 0.0}, "excited_ratio"),
                                         ({"q_force_unexcited": [1.0, -1.0, 1.0]}, "q_force_unexcited[1]")])
def test_bad_weight_parameters_name_the_key(platform, params, key):
    with pytest.raises(ConfigError) as exc:
        create({"grid": SMALL_GRID, **params}, platform, 0.01)
    assert key in str(exc.value)
