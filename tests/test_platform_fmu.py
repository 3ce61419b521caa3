"""The Stewart-platform FMU (fmus/stewart_platform) against hil.platform.kinematics and the leg limits.

The FMU is driven through fmpy's low-level FMU2Slave (one instance per module, rewound with FMU
state), so these tests check the C model itself, not the bench's slave wrapper.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import (FMU2Slave, defaultCallbacks, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)
from fmpy.validation import validate_fmu
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.fmi.build import ensure_fmu
from hil.platform.kinematics import DEFAULT_PLATFORM, head_motion, in_workspace, inverse_kinematics, load_platform

CFG = load_platform()
G = CFG.gravity_mps2
TOL = 1e-9
POSE = ["pos_x_m", "pos_y_m", "pos_z_m", "roll_rad", "pitch_rad", "yaw_rad"]
RATE = ["vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps", "yaw_rate_radps"]
ACC = ["acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "roll_acc_radps2", "pitch_acc_radps2", "yaw_acc_radps2"]
LEN = [f"leg{i}_len_m" for i in range(1, 7)]
VEL = [f"leg{i}_vel_mps" for i in range(1, 7)]
LACC = [f"leg{i}_acc_mps2" for i in range(1, 7)]
HEAD = [f"head_specific_force_{a}_mps2" for a in "xyz"] + [f"head_angular_velocity_{a}_radps" for a in "xyz"]
SETPOINTS = [f"leg{i}_len_setpoint_m" for i in range(1, 7)]


@pytest.fixture(scope="module")
def fmu_file(platform_fmu) -> Path:
    return platform_fmu


@pytest.fixture(scope="module")
def unzipped(fmu_file):
    d = extract(str(fmu_file), tempfile.mkdtemp(prefix="hil_sp_"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Platform:
    """One FMU instance: parameters at instantiation, integer-tick stepping, named I/O."""

    def __init__(self, unzipped: str, parameters: dict[str, float] | None = None,
                 log: list[str] | None = None):
        md = read_model_description(unzipped)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.ints = {v.name for v in md.modelVariables if v.type in ("Integer", "Int32")}
        self.log = [] if log is None else log
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, cat, msg: self.log.append(msg.decode()))
        self._cb.allocateMemory = defaultCallbacks.allocateMemory
        self._cb.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="sp")
        self.fmu.instantiate(callbacks=self._cb)
        try:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            for name, value in (parameters or {}).items():
                if name in self.ints:
                    self.fmu.setInteger([self.vr[name]], [int(value)])
                else:
                    self.fmu.setReal([self.vr[name]], [value])
            self.fmu.exitInitializationMode()
        except Exception:
            self.fmu.freeInstance()
            raise
        self.tick = 0
        self.h = 0.0

    def set_legs(self, legs) -> None:
        self.fmu.setReal([self.vr[n] for n in SETPOINTS], [float(v) for v in legs])

    def step(self, h_s: float, n: int = 1) -> None:
        for _ in range(n):
            self.fmu.doStep(self.tick * h_s, h_s)        # t = k*h from the integer tick
            self.tick += 1

    def get(self, names) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def get_int(self, name) -> int:
        return self.fmu.getInteger([self.vr[name]])[0]

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def platform(unzipped):
    p = Platform(unzipped)
    neutral = p.fmu.getFMUstate()
    p.rewind = lambda: (p.fmu.setFMUstate(neutral), setattr(p, "tick", 0))
    yield p
    p.fmu.freeFMUstate(neutral)
    p.close()


def _settle(p: Platform, legs, seconds: float = 2.0, h_s: float = 0.01) -> None:
    p.set_legs(legs)
    p.step(h_s, int(round(seconds / h_s)))


# ---- static checks and a plain simulation ----------------------------------------------------

def test_validate_fmu_reports_no_problems(fmu_file):
    assert validate_fmu(str(fmu_file)) == []


def test_fmi3_build_validates():
    assert validate_fmu(str(ensure_fmu("stewart_platform", fmi_version=3))) == []


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_simulate_one_leg_step_settles_on_forward_kinematics(fmi_version):
    """fmpy's own simulate_fmu, FMI 2 and 3: leg 1 commanded to 1.3 m; the pose is FK of the legs."""
    from hil.platform.kinematics import forward_kinematics
    r = simulate_fmu(str(ensure_fmu("stewart_platform", fmi_version=fmi_version)), stop_time=2.0,
                     step_size=0.001, output_interval=0.01, start_values={"leg1_len_setpoint_m": 1.3})
    legs = CFG.neutral_leg_len_m.copy()
    legs[0] = 1.3
    np.testing.assert_allclose([r[n][-1] for n in LEN], legs, atol=TOL)
    np.testing.assert_allclose([r[n][-1] for n in POSE], forward_kinematics(CFG, legs), atol=TOL)
    assert r["leg1_vel_mps"].max() == pytest.approx(CFG.vel_max_mps, abs=TOL)   # 0.1 m step: saturates


def test_parameter_start_values_equal_the_platform_file(fmu_file):
    md = read_model_description(str(fmu_file))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    expected = CFG.fmu_parameters()
    assert set(starts) == set(expected)
    for name, value in expected.items():
        assert starts[name] == pytest.approx(value, rel=1e-15, abs=1e-15), name
    setpoint_starts = [float(v.start) for v in md.modelVariables if v.name in SETPOINTS]
    np.testing.assert_allclose(setpoint_starts, CFG.neutral_leg_len_m, rtol=0, atol=1e-15)


def test_variables_toml_start_values_equal_the_platform_file():
    """The FMU's source, fmus/stewart_platform/variables.toml: every parameter's start value is the
    platform file's (PlatformConfig.fmu_parameters()) and the leg setpoints start at the neutral legs,
    so an FMU run with its own defaults is the shipped platform (no build needed to see a drift)."""
    from hil import REPO_ROOT
    from hil.fmi.build import load_model_spec
    spec = load_model_spec(REPO_ROOT / "fmus" / "stewart_platform")
    starts = {v.name: v.start for v in spec.variables if v.causality == "parameter"}
    expected = CFG.fmu_parameters()
    assert set(starts) == set(expected)
    drift = {n: (starts[n], v) for n, v in expected.items() if starts[n] != pytest.approx(v, rel=1e-15, abs=1e-15)}
    assert not drift, f"variables.toml start != platform file (start, file): {drift}"
    setpoints = {v.name: v.start for v in spec.variables if v.name in SETPOINTS}
    np.testing.assert_allclose([setpoints[n] for n in SETPOINTS], CFG.neutral_leg_len_m, rtol=0, atol=1e-15)


def test_simulate_10_s_at_rest_stays_neutral(fmu_file):
    r = simulate_fmu(str(fmu_file), stop_time=10.0, step_size=0.001, output_interval=0.01)
    assert r["time"][-1] == pytest.approx(10.0)
    for i, name in enumerate(LEN):
        np.testing.assert_allclose(r[name], CFG.neutral_leg_len_m[i], rtol=0, atol=1e-12)
    for name in POSE + RATE:
        np.testing.assert_allclose(r[name], 0.0, atol=1e-12)
    np.testing.assert_allclose(r["head_specific_force_z_mps2"], -G, atol=1e-12)
    assert np.all(r["limit_flags"] == 0)


# ---- kinematics: FMU forward kinematics vs hil.platform.kinematics inverse kinematics -----------------

def _pose_strategy(frac: float):
    lo, hi = CFG.pos_min * frac, CFG.pos_max * frac
    return st.tuples(*[st.floats(float(a), float(b)) for a, b in zip(lo, hi)]).map(np.array).filter(
        lambda p: in_workspace(CFG, p))


@settings(max_examples=15, deadline=None, derandomize=True)
@given(_pose_strategy(1.0))
def test_fmu_pose_from_python_inverse_kinematics(platform, pose):
    platform.rewind()
    legs = inverse_kinematics(CFG, pose)
    _settle(platform, legs)
    np.testing.assert_allclose(platform.get(LEN), legs, rtol=0, atol=TOL)
    np.testing.assert_allclose(platform.get(POSE), pose, rtol=0, atol=TOL)
    np.testing.assert_allclose(platform.get(RATE), 0.0, atol=TOL)
    assert platform.get_int("limit_flags") & 8 == 0


def test_parameters_from_another_geometry_file(unzipped, tmp_path):
    """The FMU takes its geometry from PlatformConfig.fmu_parameters(), not from its defaults."""
    text = DEFAULT_PLATFORM.read_text().replace("platform_radius_m = 0.6", "platform_radius_m = 0.65")
    text = text.replace("neutral_height_m = 1.0 ", "neutral_height_m = 1.05 ")
    (tmp_path / "p.toml").write_text(text)
    cfg = load_platform(tmp_path / "p.toml")
    assert cfg.neutral_height_m == 1.05
    p = Platform(unzipped, cfg.fmu_parameters())
    try:
        np.testing.assert_allclose(p.get(LEN), cfg.neutral_leg_len_m, atol=1e-15)
        pose = np.array([0.05, -0.04, -0.06, 0.08, -0.1, 0.12])
        _settle(p, inverse_kinematics(cfg, pose))
        np.testing.assert_allclose(p.get(POSE), pose, atol=TOL)
    finally:
        p.close()


def test_static_pitch_gives_seed_eq_2_28(platform):
    """Held pitch θ (nose up): f_D = (g sinθ, 0, -g cosθ); roll φ adds f_y = -g cosθ sinφ."""
    platform.rewind()
    theta, phi = math.radians(12.0), math.radians(-8.0)
    _settle(platform, inverse_kinematics(CFG, [0, 0, 0, 0, theta, 0]))
    np.testing.assert_allclose(platform.get(HEAD), [G * math.sin(theta), 0, -G * math.cos(theta), 0, 0, 0],
                               atol=TOL)
    _settle(platform, inverse_kinematics(CFG, [0, 0, 0, phi, theta, 0]))
    np.testing.assert_allclose(platform.get(HEAD)[:3], [G * math.sin(theta), -G * math.cos(theta) * math.sin(phi),
                                                        -G * math.cos(theta) * math.cos(phi)], atol=TOL)


def test_head_motion_in_motion_matches_python(platform):
    """While moving, the FMU's head outputs equal hil.platform.kinematics.head_motion of its own pose,
    pose rate and pose acceleration, and the pose rate equals J^-1 times the leg velocities."""
    from hil.platform.kinematics import leg_jacobian
    platform.rewind()
    platform.set_legs(inverse_kinematics(CFG, [0.1, -0.08, -0.05, 0.1, 0.15, -0.2]))
    for _ in range(12):
        platform.step(0.001, 17)
        pose, rate, acc = platform.get(POSE), platform.get(RATE), platform.get(ACC)
        f, w = head_motion(CFG, pose, rate, acc)
        np.testing.assert_allclose(platform.get(HEAD), np.concatenate([f, w]), atol=1e-9)
        np.testing.assert_allclose(leg_jacobian(CFG, pose) @ rate, platform.get(VEL), atol=1e-9)
        np.testing.assert_allclose(inverse_kinematics(CFG, pose), platform.get(LEN), atol=1e-11)
    assert np.max(np.abs(rate)) > 0.05          # it was really moving


def test_pose_acceleration_is_the_derivative_of_the_pose_rate(platform):
    """FMU pose acceleration vs a central difference of its pose rate at 1 ms steps (smooth motion)."""
    platform.rewind()
    platform.set_legs(inverse_kinematics(CFG, [0.001, -0.001, -0.001, 0.001, 0.002, -0.002]))
    rates, accs = [], []
    for _ in range(60):
        platform.step(0.001)
        rates.append(platform.get(RATE))
        accs.append(platform.get(ACC))
    rates, accs = np.array(rates), np.array(accs)
    fd = (rates[2:] - rates[:-2]) / 0.002
    scale = np.max(np.abs(accs))
    assert scale > 0.1
    assert platform.get_int("limit_flags") == 0      # no limit: smooth servo response
    np.testing.assert_allclose(accs[1:-1], fd, atol=0.03 * scale)


# ---- limits ------------------------------------------------------------------------------------

def _check_limits(p: Platform) -> None:
    lens, vels, accs = p.get(LEN), p.get(VEL), p.get(LACC)
    assert np.all(lens >= CFG.len_min_m - TOL) and np.all(lens <= CFG.len_max_m + TOL), lens
    assert np.all(np.abs(vels) <= CFG.vel_max_mps + TOL), vels
    assert np.all(np.abs(accs) <= CFG.acc_max_mps2 + TOL), accs
    assert np.all(np.isfinite(p.get(POSE + RATE + HEAD)))


_leg_value = st.one_of(st.floats(-3.0, 5.0), st.sampled_from([CFG.len_min_m, CFG.len_max_m, 0.0, 1e6, -1e6]))
_segment = st.tuples(st.lists(_leg_value, min_size=6, max_size=6), st.integers(1, 120))


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(_segment, min_size=1, max_size=6))
def test_wild_setpoints_never_leave_leg_limits(platform, segments):
    platform.rewind()
    for legs, steps in segments:
        platform.set_legs(legs)
        for _ in range(steps):
            platform.step(0.001)
            _check_limits(platform)


def test_full_stroke_step_uses_the_limits_without_overshoot(platform):
    """A step from one stroke end to a setpoint far beyond the other: the leg runs at vel_max,
    accelerates and brakes at acc_max, and stops exactly at len_max without passing it."""
    platform.rewind()
    _settle(platform, np.full(6, 0.0))                  # clamped to len_min
    np.testing.assert_allclose(platform.get(LEN), CFG.len_min_m, atol=TOL)
    assert platform.get_int("limit_flags") & 1
    platform.set_legs(np.full(6, 3.0))
    peak_v, peak_a, top, flags = 0.0, 0.0, 0.0, 0
    for _ in range(1500):
        platform.step(0.001)
        _check_limits(platform)
        peak_v = max(peak_v, platform.get(VEL).max())
        peak_a = max(peak_a, np.abs(platform.get(LACC)).max())
        top = max(top, platform.get(LEN).max())
        flags |= platform.get_int("limit_flags")
    assert peak_v == pytest.approx(CFG.vel_max_mps, abs=TOL)
    assert peak_a == pytest.approx(CFG.acc_max_mps2, abs=TOL)
    assert top == pytest.approx(CFG.len_max_m, abs=TOL)
    assert flags & 7 == 7
    np.testing.assert_allclose(platform.get(VEL), 0.0, atol=TOL)


def test_braking_starts_in_time_for_the_stroke_end(platform):
    """Legs running at vel_max towards the end stop by braking at acc_max over v²/(2a) ≈ 15 mm."""
    platform.rewind()
    _settle(platform, np.full(6, CFG.len_min_m))
    platform.set_legs(np.full(6, 10.0))
    braking_started_at = None
    for _ in range(1500):
        platform.step(0.001)
        v, a, l = platform.get(VEL)[0], platform.get(LACC)[0], platform.get(LEN)[0]
        if braking_started_at is None and a < -0.5 * CFG.acc_max_mps2 and v > 0.5 * CFG.vel_max_mps:
            braking_started_at = l
    d = CFG.len_max_m - braking_started_at
    assert d == pytest.approx(CFG.vel_max_mps ** 2 / (2 * CFG.acc_max_mps2), abs=0.002)


def test_nan_setpoint_is_an_error_naming_the_input(unzipped):
    p = Platform(unzipped)
    try:
        with pytest.raises(Exception):
            p.fmu.setReal([p.vr["leg3_len_setpoint_m"]], [float("nan")])
        assert any("leg3_len_setpoint_m" in m for m in p.log), p.log
    finally:
        p.fmu.freeInstance()


# ---- step sizes --------------------------------------------------------------------------------

def _run(p: Platform, h_s: float, schedule, dt_out: float = 0.01) -> np.ndarray:
    p.rewind()
    out = []
    per = int(round(dt_out / h_s))
    for legs, n_out in schedule:
        p.set_legs(legs)
        for _ in range(n_out):
            p.step(h_s, per)
            out.append(p.get(POSE + RATE + LEN + VEL + HEAD))
    return np.array(out)


SCHEDULE = [(inverse_kinematics(CFG, [0.1, 0, -0.05, 0, 0.1, 0]), 30),
            (np.array([1.0, 1.4, 1.2, 1.05, 1.3, 1.25]), 25),
            (inverse_kinematics(CFG, [-0.1, 0.1, 0.05, 0.15, -0.1, 0.2]), 40)]


def test_1_ms_and_10_ms_steps_agree(platform):
    a = _run(platform, 0.001, SCHEDULE)
    b = _run(platform, 0.01, SCHEDULE)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def test_other_internal_step_agrees_closely(platform):
    """0.4 ms steps (0.2 ms sub-steps) vs 10 ms steps (0.25 ms sub-steps): same motion."""
    a = _run(platform, 0.0004, SCHEDULE[:1])
    b = _run(platform, 0.01, SCHEDULE[:1])
    np.testing.assert_allclose(a[:, :6], b[:, :6], atol=1e-4)     # pose, m and rad
    np.testing.assert_allclose(a[:, 12:18], b[:, 12:18], atol=1e-4)  # legs, m


# ---- bad parameters ---------------------------------------------------------------------------

@pytest.mark.parametrize("parameters, message", [
    ({"base_radius_m": -1.0}, "base_radius_m"),
    ({"leg_len_max_m": 0.9}, "leg_len_max_m"),
    ({"servo_damping": 0.0}, "servo_damping"),
    ({"leg_acc_max_mps2": 0.0}, "leg_acc_max_mps2"),
    ({"servo_bandwidth_hz": 1000.0}, "servo_bandwidth_hz"),
    ({"platform_joint_angle_2_rad": 20.0}, "platform_joint_angle_2_rad"),
    ({"neutral_height_m": 1.5}, "cannot reach neutral: leg 1"),
    ({f"platform_joint_angle_{i}_rad": CFG.base_joint_angles_rad[i - 1] for i in range(1, 7)}, "singular"),
])
def test_bad_parameters_fail_initialisation_naming_them(unzipped, parameters, message):
    log: list[str] = []
    with pytest.raises(Exception) as exc:
        Platform(unzipped, parameters, log=log)
    assert "ExitInitializationMode" in str(exc.value)
    assert any(message in m for m in log), log

