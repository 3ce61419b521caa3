"""The MPC's felt rotation: the canal model feels rotation cue plus tilt rate, and wherever the
vehicle feels no rotation the platform's total rate stays below the threshold (checked on the
exact, nonlinear perception model of :mod:`hil.perception`, independent of the MPC's linear plant)."""

import math

import numpy as np
import pytest

from hil.analysis.evaluation import evaluate
from hil.cueing.mpc import create
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import from_profiles, manoeuvre

#: Slow tier (MPC drives on the exact perception model): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

SMALL_GRID = ((10, 0.01), (5, 0.05), (6, 0.2))      # 1.55 s, fast for tests
DT = 0.01


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def _cornering(dt_s: float = DT):
    """Sustained cornering: 3 s straight, a 5 s left turn at 0.3 rad/s with lateral
    acceleration ~4 m/s^2 (roll towards the outside), 2 s straight."""
    t = np.arange(0.0, 10.0, dt_s)
    on = np.clip((t - 1.0) / 1.0, 0, 1) - np.clip((t - 6.0) / 1.0, 0, 1)
    return from_profiles("cornering", t, accel_x_mps2=np.zeros_like(t), yaw_rate_radps=0.3 * on,
                         v0_mps=13.0)


def test_felt_roll_rate_never_exceeds_the_vehicles_or_the_threshold(platform):
    man = _cornering()
    thr = math.radians(3.0)
    ev_new = evaluate(create({"grid": SMALL_GRID}, platform, DT), man, platform)
    felt_p = ev_new.felt["platform_omega"][:, 0]
    felt_v = ev_new.felt["vehicle_omega"][:, 0]
    excess = np.abs(felt_p) - np.maximum(np.abs(felt_v), thr)
    assert excess.max() <= math.radians(0.5)
    assert ev_new.metrics["limit_violations"] == 0
    # and against the previous plant (canals blind to the tilt rate, no felt-rate bound): fewer
    # false cues on the rotation channels
    ev_old = evaluate(create({"grid": SMALL_GRID, "felt_rate_max_radps": [0.45, 0.45, 0.45],
                              "dead_zone_reference": False, "tilt_rate_max_radps": math.radians(2.3),
                              "q_rate": [3000.0, 3000.0, 20.0]}, platform, DT), man, platform)

    def rot_false(ev):
        fc = ev.metrics["false_cues"]["per_channel"]
        return sum(fc[c]["above_threshold"] + fc[c]["opposite_sign"] for c in ("felt_omega_x", "felt_omega_y"))
    assert rot_false(ev_new) <= rot_false(ev_old)


def test_total_rate_below_the_bound_where_the_vehicle_feels_no_rotation(platform):
    """Sustained braking: after the pitch onset the vehicle feels no rotation, so the pitch tilt
    that renders the braking force keeps the total pitch rate under the felt-rate bound."""
    mpc = create({"grid": SMALL_GRID}, platform, DT)
    man = manoeuvre("braking", DT)
    bound = np.asarray(mpc.params.felt_rate_max_radps)
    tilt, quiet = 0.0, 0
    for k in range(len(man)):
        sp = mpc.step(man.motion(k))
        used = mpc.last_rate_bound_radps
        assert np.all(np.abs(sp.rate[3:]) <= used + 1e-6)
        quiet += bool(used[1] <= bound[1] + 2e-6)
        tilt = min(tilt, mpc.x[16])
    assert quiet > 0.5 * len(man)             # the bound was the felt-rate bound most of the time
    assert tilt < -math.radians(2.0)          # tilt coordination is still used (nose down)


def _sub_threshold_yaw(dt_s: float = DT):
    """The vehicle yaws to and fro at 2 deg/s (under the 2.6 deg/s canal threshold) at rest: the
    score counts the felt error of such motion against the threshold, the dead zone hides it."""
    from hil.scenario.manoeuvres import Manoeuvre
    t = np.arange(0.0, 8.0, dt_s)
    n = len(t)
    w = np.zeros((n, 3))
    w[:, 2] = math.radians(2.0) * np.sin(2 * math.pi * 0.4 * t)
    f = np.tile([0.0, 0.0, -9.81], (n, 1))
    return Manoeuvre("sub_threshold_yaw", t, f, w, np.full((n, 3), np.nan), np.full((n, 2), np.nan))


def test_dead_zone_share_pulls_sub_threshold_rotation_towards_the_vehicle(platform):
    man = _sub_threshold_yaw()

    def yaw_error(**kw):
        ev = evaluate(create({"grid": SMALL_GRID, **kw}, platform, DT), man, platform)
        assert ev.metrics["limit_violations"] == 0
        return ev.metrics["score_channels"]["felt_omega_z"], ev
    free, _ = yaw_error(dead_zone_share=1.0)        # a sub-threshold plan costs nothing: no cue
    blended, ev = yaw_error(dead_zone_share=0.9)
    off, _ = yaw_error(dead_zone_reference=False)
    assert free > 0.3                 # once planned, sub-threshold yaw (and its error) stays
    assert blended < 0.3 * free       # the blend tracks the vehicle's yaw (0.52 -> 0.08 here)
    assert off <= blended + 1e-9
    # the felt yaw rate still never passes the bound where the vehicle feels no rotation
    assert np.max(np.abs(ev.felt["platform_omega"][:, 2])) <= math.radians(2.6)


def test_dead_zone_share_zero_is_the_vehicle_reference(platform):
    man = manoeuvre("braking", DT)
    a = evaluate(create({"grid": SMALL_GRID, "dead_zone_share": 0.0}, platform, DT), man, platform)
    b = evaluate(create({"grid": SMALL_GRID, "dead_zone_reference": False}, platform, DT), man, platform)
    np.testing.assert_array_equal(a.poses, b.poses)


def _s_curve(dt_s: float = DT):
    """A left bend at 0.2 rad/s for 4 s straight into a right bend (14 m/s): the roll tilt of the
    first bend must reverse, and a tilt reversal at the sub-threshold rate limit is *felt* above
    threshold (the canal is a high-pass: a rate step from -2.7 to +2.7 deg/s is felt near 5)."""
    t = np.arange(0.0, 14.0, dt_s)
    ramp = lambda a, b: np.clip((t - a) / 0.8, 0, 1) - np.clip((t - b) / 0.8, 0, 1)   # noqa: E731
    yaw = 0.2 * ramp(1.0, 5.0) - 0.2 * ramp(5.8, 9.8)
    return from_profiles("s_curve", t, accel_x_mps2=np.zeros_like(t), yaw_rate_radps=yaw, v0_mps=14.0)


def test_felt_rate_bound_holds_through_a_tilt_reversal(platform):
    """Where the vehicle's felt roll or yaw rate (linear canal model, the score's) is below the
    threshold, the platform's felt rate stays below it too with ``felt_bound``; without it the
    tilt reversal and the yaw wash-back are felt (false cues)."""
    from hil.analysis.evaluation import linear_felt_signals

    man = _s_curve()
    thr = {0: math.radians(3.0), 2: math.radians(2.6)}
    false_s = {}
    for bound in (True, False):
        ev = evaluate(create({"grid": SMALL_GRID, "felt_bound": bound, "reference": "oracle"}, platform, DT),
                      man, platform)
        assert ev.metrics["limit_violations"] == 0
        lin = linear_felt_signals(ev.vehicle_f_mps2, ev.vehicle_omega_radps, ev.platform_f_mps2,
                                  ev.platform_omega_radps, DT)
        false_s[bound] = 0.0
        for ax, th in thr.items():
            v, p = lin["vehicle_omega"][:, ax], lin["platform_omega"][:, ax]
            quiet = np.abs(v) < th
            false_s[bound] += float(np.sum(quiet & (np.abs(p) > th))) * DT
            if bound:
                assert np.abs(p[quiet]).max() <= th, ax
    assert false_s[True] == 0.0
    assert false_s[False] > 1.0
