"""The platform FMU's rigid-body model (``model = 1``) against independent references.

* statics by virtual work, solved here with numerical derivatives of our own leg lengths and of the
  centre of mass's height (not with the FMU's or hil.platform.dynamics' Jacobian);
* dynamics against MuJoCo's inverse dynamics of a free body (``mj_inverse``): the wrench the legs
  must apply for the FMU's own pose trajectory, mapped to leg forces with a Jacobian built here;
* the power balance and the conservation of energy with the drives off (safe torque off);
* a leg drive's small-step response against its closed-loop transfer function (python-control);
* the config checks of ``[payload]`` and ``[actuator]`` (one-line errors naming file and key).

The FMU is driven through fmpy's FMU2Slave, built as ``tests/conftest.py`` builds it.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
from pathlib import Path

import control
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import REPO_ROOT
from hil.errors import ConfigError
from hil.platform.kinematics import DEFAULT_PLATFORM, euler_rate_matrix, inverse_kinematics, load_platform
from hostile import examples

mujoco = pytest.importorskip("mujoco", reason="the MuJoCo oracle needs the test extra (pip install -e .[test])")

CFG = load_platform(model="rigid_body")
PAY, ACT = CFG.payload, CFG.actuator
G = CFG.gravity_mps2
H = 0.001
POSE = ["pos_x_m", "pos_y_m", "pos_z_m", "roll_rad", "pitch_rad", "yaw_rad"]
RATE = ["vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps", "yaw_rate_radps"]
ACC = ["acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "roll_acc_radps2", "pitch_acc_radps2", "yaw_acc_radps2"]
OMEGA = [f"head_angular_velocity_{a}_radps" for a in "xyz"]
LEN = [f"leg{i}_len_m" for i in range(1, 7)]
VEL = [f"leg{i}_vel_mps" for i in range(1, 7)]
FORCE = [f"leg{i}_force_N" for i in range(1, 7)]
TORQUE = [f"motor{i}_torque_Nm" for i in range(1, 7)]
SAT = [f"leg{i}_saturated" for i in range(1, 7)]
SETPOINTS = [f"leg{i}_len_setpoint_m" for i in range(1, 7)]
RECORD = POSE + RATE + ACC + OMEGA + LEN + VEL + FORCE


@pytest.fixture(scope="module")
def unzipped(platform_fmu):
    d = extract(str(platform_fmu), tempfile.mkdtemp(prefix="hil_spd_"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


class Rig:
    """One FMU instance of the rigid-body model: parameters at instantiation, 1 ms integer ticks."""

    def __init__(self, unzipped: str, log: list[str] | None = None, **parameters):
        md = read_model_description(unzipped)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        types = {v.name: v.type for v in md.modelVariables}
        self.log = [] if log is None else log
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: self.log.append(msg.decode()))
        self._cb.allocateMemory = defaultCallbacks.allocateMemory
        self._cb.freeMemory = defaultCallbacks.freeMemory
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="spd")
        self.fmu.instantiate(callbacks=self._cb)
        self.tick = 0
        try:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            for name, value in {"model": 1, **parameters}.items():
                if types[name] in ("Integer", "Int32"):
                    self.fmu.setInteger([self.vr[name]], [int(value)])
                elif types[name] == "Boolean":
                    self.fmu.setBoolean([self.vr[name]], [bool(value)])
                else:
                    self.fmu.setReal([self.vr[name]], [float(value)])
            self.fmu.exitInitializationMode()
        except Exception:
            self.fmu.freeInstance()
            raise
        self._rec = [self.vr[n] for n in RECORD]

    def get(self, names) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def flags(self, names) -> list[bool]:
        return list(self.fmu.getBoolean([self.vr[n] for n in names]))

    def set_bool(self, name: str, value: bool) -> None:
        self.fmu.setBoolean([self.vr[name]], [value])

    def run(self, legs: np.ndarray) -> dict[str, np.ndarray]:
        """Step once per row of ``legs`` (setpoints, m); the recorded outputs after each step."""
        out = np.empty((len(legs), len(RECORD)))
        sp = [self.vr[n] for n in SETPOINTS]
        for k, row in enumerate(legs):
            self.fmu.setReal(sp, [float(v) for v in row])
            self.fmu.doStep(self.tick * H, H)
            self.tick += 1
            out[k] = self.fmu.getReal(self._rec)
        return {n: out[:, j] for j, n in enumerate(RECORD)}

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def _payload_parameters(mass_kg, com_m, inertia) -> dict[str, float]:
    return {"payload_mass_kg": mass_kg, "payload_com_x_m": com_m[0], "payload_com_y_m": com_m[1],
            "payload_com_z_m": com_m[2], "payload_inertia_xx_kgm2": inertia[0][0],
            "payload_inertia_yy_kgm2": inertia[1][1], "payload_inertia_zz_kgm2": inertia[2][2],
            "payload_inertia_xy_kgm2": inertia[0][1], "payload_inertia_xz_kgm2": inertia[0][2],
            "payload_inertia_yz_kgm2": inertia[1][2]}


# ---- independent geometry (from the documented joint layout, not from the FMU) ----------------

def _joints():
    """Base joints (I) and platform joints (S) from the platform file's radii and angles."""
    a, b = CFG.base_joint_angles_rad, CFG.platform_joint_angles_rad
    base = CFG.base_radius_m * np.column_stack([np.cos(a), np.sin(a), np.zeros(6)])
    plat = CFG.platform_radius_m * np.column_stack([np.cos(b), np.sin(b), np.zeros(6)])
    return base, plat


BASE, PLAT = _joints()
H0 = CFG.neutral_height_m
L0 = float(np.linalg.norm(PLAT[0] - [0, 0, H0] - BASE[0]))


def _R(roll, pitch, yaw):
    """S -> I rotation: the transpose of L = Rx(roll) Ry(pitch) Rz(yaw) (docs/conventions.md)."""
    cx, sx, cy, sy, cz, sz = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cx, sx], [0, -sx, cx]])
    ry = np.array([[cy, 0, -sy], [0, 1, 0], [sy, 0, cy]])
    rz = np.array([[cz, sz, 0], [-sz, cz, 0], [0, 0, 1]])
    return (rx @ ry @ rz).T


def _legs(pose) -> np.ndarray:
    o = np.asarray(pose[:3]) - [0, 0, H0]
    return np.linalg.norm(o + PLAT @ _R(*pose[3:]).T - BASE, axis=1)


def _jacobian_twist(pose) -> np.ndarray:
    """Rows [u_i, p_i x (R^T u_i)]: leg rates from (velocity of S's origin in I, angular velocity in S)."""
    R = _R(*pose[3:])
    v = np.asarray(pose[:3]) - [0, 0, H0] + PLAT @ R.T - BASE
    u = v / np.linalg.norm(v, axis=1)[:, None]
    return np.hstack([u, np.cross(PLAT, u @ R)])


def _virtual_work_forces(mass, com, pose=np.zeros(6), g=G) -> np.ndarray:
    """Static leg forces by virtual work in pose coordinates: sum f_i dl_i = dV, V = -m g z_com,
    with central differences of our own leg lengths and centre-of-mass height."""
    eps = 1e-6
    Jn, dV = np.empty((6, 6)), np.empty(6)
    for k in range(6):
        dp = np.zeros(6)
        dp[k] = eps
        Jn[:, k] = (_legs(pose + dp) - _legs(pose - dp)) / (2 * eps)
        zc = [(np.asarray(q[:3]) - [0, 0, H0] + _R(*q[3:]) @ com)[2] for q in (pose + dp, pose - dp)]
        dV[k] = -mass * g * (zc[0] - zc[1]) / (2 * eps)
    return np.linalg.solve(Jn.T, dV)


# ---- statics ----------------------------------------------------------------------------------

def test_neutral_centred_payload_each_leg_carries_mgL_over_6h(unzipped):
    """1.962 N per kg per leg on the default geometry (L = 1.2003 m, h = 1.0 m)."""
    assert G * L0 / (6 * H0) == pytest.approx(1.9625, abs=5e-4)
    rig = Rig(unzipped)
    try:
        expected = PAY.mass_kg * G * L0 / (6 * H0)
        np.testing.assert_allclose(rig.get(FORCE), expected, rtol=1e-12)
        rec = rig.run(np.tile(CFG.neutral_leg_len_m, (500, 1)))      # the drives hold it
        np.testing.assert_allclose(np.column_stack([rec[n] for n in FORCE]), expected, rtol=1e-9)
        np.testing.assert_allclose(np.column_stack([rec[n] for n in POSE]), 0.0, atol=1e-12)
    finally:
        rig.close()


def test_the_drives_start_settled_on_a_geometry_of_other_neutral_legs(unzipped):
    """The setpoint inputs' start values are the default geometry's neutral legs; on a platform
    whose neutral legs are longer (joint plane 1.1 m apart) the drives must still start settled,
    at the statics, not see a 10 cm setpoint step at their first step (which pushed the payload
    at 4x the heave acceleration limit on the bench)."""
    rig = Rig(unzipped, neutral_height_m=1.1)
    try:
        legs = rig.get(LEN)
        assert np.all(legs > L0 + 0.05)
        expected = PAY.mass_kg * G * legs / (6 * 1.1)
        np.testing.assert_allclose(rig.get(FORCE), expected, rtol=1e-12)
        rec = rig.run(np.tile(legs, (200, 1)))
        np.testing.assert_allclose(np.column_stack([rec[n] for n in FORCE]), np.tile(expected, (200, 1)), rtol=1e-9)
        np.testing.assert_allclose(np.column_stack([rec[n] for n in POSE]), 0.0, atol=1e-12)
    finally:
        rig.close()


@settings(max_examples=examples(4, 25), deadline=None)
@given(mass=st.floats(100.0, 1500.0), cx=st.floats(-0.3, 0.3), cy=st.floats(-0.3, 0.3),
       cz=st.floats(-0.8, 0.0), heave=st.floats(-0.12, 0.12))
def test_pure_heave_sum_of_leg_forces_is_mgL_over_h_for_any_centre_of_mass(unzipped, mass, cx, cy, cz, heave):
    """At rest at a pure-heave pose every leg has the vertical component h/L: sum f = m g L / h."""
    rig = Rig(unzipped, **_payload_parameters(mass, (cx, cy, cz), [[200, 0, 0], [0, 300, 0], [0, 0, 350]]))
    try:
        legs = _legs(np.array([0, 0, heave, 0, 0, 0]))
        rec = rig.run(np.tile(legs, (3000, 1)))
        f = np.array([rec[n][-1] for n in FORCE])
        z = rec["pos_z_m"][-1]
        h = H0 - z                                     # z down: heave up is z < 0
        L = float(np.mean([rec[n][-1] for n in LEN]))
        assert abs(z - heave) < 1e-6
        assert f.sum() == pytest.approx(mass * G * L / h, rel=1e-6)
    finally:
        rig.close()


def test_off_centre_payload_matches_virtual_work_statics(unzipped):
    heavy = load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform/payload_heavy_offcentre.toml")
    p = heavy.payload
    expected = _virtual_work_forces(p.mass_kg, p.com_m)
    assert np.ptp(expected) > 3000.0                  # off-centre: the legs share the load unevenly
    rig = Rig(unzipped, **p.fmu_parameters())
    try:
        np.testing.assert_allclose(rig.get(FORCE), expected, rtol=1e-7)
        rec = rig.run(np.tile(CFG.neutral_leg_len_m, (500, 1)))
        np.testing.assert_allclose([rec[n][-1] for n in FORCE], expected, rtol=1e-7)
    finally:
        rig.close()
    # and the validation's statics (hil.platform.dynamics) at a tilted pose
    from hil.platform.dynamics import static_leg_forces

    pose = np.array([0.05, -0.03, -0.04, 0.06, -0.08, 0.1])
    np.testing.assert_allclose(static_leg_forces(heavy, p, pose), _virtual_work_forces(p.mass_kg, p.com_m, pose),
                               rtol=1e-7)


# ---- dynamics against MuJoCo ------------------------------------------------------------------

def _mujoco_body(mass, com, inertia, g=G):
    xml = f"""<mujoco><option gravity="0 0 {g}"/>
      <worldbody><body name="platform"><freejoint/>
        <inertial pos="{com[0]} {com[1]} {com[2]}" mass="{mass}"
                  fullinertia="{inertia[0][0]} {inertia[1][1]} {inertia[2][2]} {inertia[0][1]} {inertia[0][2]} {inertia[1][2]}"/>
      </body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def _mujoco_wrenches(rec, mass, com, inertia, g=G):
    """MuJoCo's inverse dynamics of the free body along the FMU's trajectory: the wrench about S's
    origin (force in I, moment in S) and the twist (velocity of S's origin in I, angular velocity in S)."""
    model, data = _mujoco_body(mass, com, inertia, g)
    n = len(rec["pos_x_m"])
    W, V = np.empty((n, 6)), np.empty((n, 6))
    eps = 1e-6
    for k in range(n):
        pose = np.array([rec[c][k] for c in POSE])
        rate = np.array([rec[c][k] for c in RATE])
        acc = np.array([rec[c][k] for c in ACC])
        eta, deta = pose[3:], rate[3:]
        E = euler_rate_matrix(eta[0], eta[1])
        dE = np.zeros((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = eps
            dE += (euler_rate_matrix(*(eta + d)[:2]) - euler_rate_matrix(*(eta - d)[:2])) / (2 * eps) * deta[j]
        omega = E @ deta
        domega = E @ acc[3:] + dE @ deta
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, _R(*eta).flatten())
        data.qpos[:] = [pose[0], pose[1], pose[2] - H0, *quat]
        data.qvel[:] = [*rate[:3], *omega]
        data.qacc[:] = [*acc[:3], *domega]
        mujoco.mj_inverse(model, data)
        W[k] = data.qfrc_inverse
        V[k] = data.qvel
    return W, V


def _sine_poses(seconds: float) -> np.ndarray:
    """Poses of sines in every DOF (0.3-1.1 Hz, within the envelope), one per FMU step."""
    t = np.arange(1, int(round(seconds / H)) + 1) * H
    amp = np.array([0.08, 0.07, 0.05, math.radians(6), math.radians(7), math.radians(8)])
    freq = np.array([0.5, 0.7, 1.1, 0.9, 0.6, 0.3])
    ramp = (0.5 - 0.5 * np.cos(np.pi * np.minimum(t / 1.0, 1.0)))[:, None]   # a smooth start
    return ramp * amp * np.sin(2 * np.pi * freq * t[:, None])


def _sines(seconds: float) -> np.ndarray:
    """Leg setpoints of :func:`_sine_poses`."""
    return np.array([inverse_kinematics(CFG, p) for p in _sine_poses(seconds)])


def _trace_setpoints() -> np.ndarray:
    """The leg commands of a recorded bench run (golden double lane change, MPC), at 1 kHz."""
    import csv

    with open(REPO_ROOT / "tests/golden/double_lane_change_mpc.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in rows])
    tk = np.arange(1, int(t[-1] / H) + 1) * H
    return np.column_stack([np.interp(tk, t, [float(r[f"leg{i}_len_cmd_m"]) for r in rows]) for i in range(1, 7)])


@pytest.mark.parametrize("trajectory, payload", [("sines", "default"), ("sines", "payload_heavy_offcentre.toml"),
                                                 ("bench_trace", "payload_heavy_offcentre.toml")])
def test_leg_forces_match_mujoco_inverse_dynamics(unzipped, trajectory, payload):
    """The FMU's leg forces on the platform equal J^-T of MuJoCo's free-body inverse dynamics
    (within 1 % RMS) along the FMU's own motion (every 4th ms), and sum f_i l'_i equals wrench . twist."""
    pc = CFG if payload == "default" else load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform" / payload)
    p = pc.payload
    legs = _sines(3.0) if trajectory == "sines" else _trace_setpoints()
    rig = Rig(unzipped, **p.fmu_parameters())
    try:
        rec = {k: v[::4] for k, v in rig.run(legs).items()}
    finally:
        rig.close()
    W, V = _mujoco_wrenches(rec, p.mass_kg, p.com_m, p.inertia_kgm2)
    f_fmu = np.column_stack([rec[n] for n in FORCE])
    f_ref = np.array([np.linalg.solve(_jacobian_twist([rec[c][k] for c in POSE]).T, W[k]) for k in range(len(W))])
    dyn = f_ref - f_ref.mean(axis=0)                   # the part of the forces that the motion makes
    assert np.sqrt(np.mean(dyn ** 2)) > 20.0           # the trajectory excites the dynamics
    err = np.sqrt(np.mean((f_fmu - f_ref) ** 2)) / np.sqrt(np.mean(f_ref ** 2))
    assert err < 1e-6          # the issue asks for 1 % RMS; the two implementations agree to round-off
    power_legs = np.sum(f_fmu * np.column_stack([rec[n] for n in VEL]), axis=1)
    power_body = np.sum(W * V, axis=1)
    scale = np.sum(np.abs(f_fmu) * np.abs(np.column_stack([rec[n] for n in VEL])), axis=1) + 1e-9
    assert np.max(np.abs(power_legs - power_body) / scale.max()) < 1e-6


# ---- the Python inverse dynamics (hil.platform.dynamics.force_map) ---------------------------

def test_inverse_dynamics_at_rest_is_the_statics():
    """No rate, no acceleration: the leg forces are the Jacobian-transpose statics (and the motor
    forces add the legs' own weight), at neutral and tilted, default and heavy off-centre payload."""
    from hil.platform.dynamics import force_map, inverse_dynamics, static_drive_forces, static_leg_forces

    heavy = load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform/payload_heavy_offcentre.toml")
    for pc in (CFG, heavy):
        np.testing.assert_allclose(inverse_dynamics(pc, np.zeros(6), np.zeros(6), np.zeros(6))[1],
                                   static_drive_forces(pc, pc.payload, pc.actuator), rtol=1e-12)
        pose = np.array([0.05, -0.03, -0.04, 0.06, -0.08, 0.1])
        fm = force_map(pc, pose, np.zeros(6))
        np.testing.assert_allclose(fm.leg_f0_N, static_leg_forces(pc, pc.payload, pose), rtol=1e-12)
        np.testing.assert_allclose(fm.leg_forces(np.zeros(6)), _virtual_work_forces(pc.payload.mass_kg,
                                                                                    pc.payload.com_m, pose), rtol=1e-7)
    with pytest.raises(ValueError, match="payload"):
        force_map(dataclasses.replace(CFG, actuator=None), np.zeros(6), np.zeros(6))


def _recorded_run(unzipped, pc, seconds: float):
    """The FMU on the sines: every output of RECORD and the motor torques, each ms."""
    rig = Rig(unzipped, **pc.payload.fmu_parameters())
    rec = {n: [] for n in RECORD + TORQUE}
    try:
        for row in _sines(seconds):
            r = rig.run(row[None, :])
            for n in RECORD:
                rec[n].append(r[n][0])
            for n, v in zip(TORQUE, rig.get(TORQUE)):
                rec[n].append(v)
    finally:
        rig.close()
    return {n: np.array(v) for n, v in rec.items()}


@pytest.mark.parametrize("payload", ["default", "payload_heavy_offcentre.toml"])
def test_inverse_dynamics_matches_mujoco_and_the_fmus_own_forces(unzipped, payload):
    """Along the FMU's own motion (sines in every DOF, its recorded pose, Euler rates and Euler
    accelerations): the leg forces of ``inverse_dynamics`` equal J^-T of MuJoCo's free-body inverse
    dynamics, and the leg forces and motor forces G_r tau the FMU recorded, within 1e-6 RMS of the
    forces (the issue asks 1 %; the three agree to round-off)."""
    from hil.platform.dynamics import inverse_dynamics

    pc = CFG if payload == "default" else load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform" / payload)
    rec = {k: v[::5] for k, v in _recorded_run(unzipped, pc, 2.0).items()}
    n = len(rec["pos_x_m"])
    leg, drive = np.empty((n, 6)), np.empty((n, 6))
    for k in range(n):
        leg[k], drive[k] = inverse_dynamics(pc, [rec[c][k] for c in POSE], [rec[c][k] for c in RATE],
                                            [rec[c][k] for c in ACC])
    p = pc.payload
    W, _ = _mujoco_wrenches(rec, p.mass_kg, p.com_m, p.inertia_kgm2)
    f_ref = np.array([np.linalg.solve(_jacobian_twist([rec[c][k] for c in POSE]).T, W[k]) for k in range(n)])
    f_fmu = np.column_stack([rec[c] for c in FORCE])
    drive_fmu = np.column_stack([rec[c] for c in TORQUE]) * ACT.screw_radpm
    assert np.sqrt(np.mean((f_ref - f_ref.mean(axis=0)) ** 2)) > 20.0     # the motion excites the dynamics
    assert np.sqrt(np.mean((drive_fmu - f_fmu) ** 2)) > 100.0            # the cylinders' own part is there

    def rms(a, b):
        return np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2))

    assert rms(leg, f_ref) < 1e-6
    assert rms(leg, f_fmu) < 1e-6
    assert rms(drive, drive_fmu) < 1e-6


def test_force_map_is_the_linearisation_in_the_acceleration():
    """``f0 + A a`` is the inverse dynamics at every acceleration (affine in it), and A is the
    derivative of the forces: the reflected mass on the leg's own acceleration plus the body's."""
    from hil.platform.dynamics import force_map, inverse_dynamics

    heavy = load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform/payload_heavy_offcentre.toml")
    pose, rate = np.array([0.04, -0.02, -0.03, 0.05, -0.04, 0.08]), np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.4])
    fm = force_map(heavy, pose, rate)
    rng = np.random.default_rng(3)
    for a in rng.normal(size=(4, 6)) * [3, 3, 3, 5, 5, 5]:
        leg, drive = inverse_dynamics(heavy, pose, rate, a)
        np.testing.assert_allclose(drive, fm.drive_forces(a), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(leg, fm.leg_forces(a), rtol=1e-12, atol=1e-9)
    from hil.platform.kinematics import leg_jacobian

    m_a = ACT.reflected_mass_kg + ACT.leg_moving_mass_kg
    np.testing.assert_allclose(fm.drive_A - fm.leg_A, m_a * leg_jacobian(heavy, pose), rtol=1e-9, atol=1e-9)


def test_energy_is_conserved_with_the_drives_off_and_no_friction(unzipped):
    """Safe torque off while moving, friction off, no gravity: the body and the actuators' axial
    inertia coast; their kinetic energy (MuJoCo's for the body) stays constant over 10 s."""
    rig = Rig(unzipped, viscous_friction_Nspm=0.0, coulomb_friction_N=0.0, gravity_mps2=0.0)
    try:
        t = np.arange(1, 1001) * H
        poses = np.column_stack([0.002 * np.sin(2 * np.pi * 0.5 * t), 0.0015 * np.sin(2 * np.pi * 0.4 * t),
                                 -0.002 * np.sin(2 * np.pi * 0.3 * t), 0.003 * np.sin(2 * np.pi * 0.6 * t),
                                 0.0025 * np.sin(2 * np.pi * 0.45 * t), 0.003 * np.sin(2 * np.pi * 0.35 * t)])
        rig.run(np.array([inverse_kinematics(CFG, p) for p in poses]))
        rig.set_bool("torque_off", True)
        rec = rig.run(np.tile(CFG.neutral_leg_len_m, (10_000, 1)))
        assert np.all(rig.get(TORQUE) == 0.0)
    finally:
        rig.close()
    model, data = _mujoco_body(PAY.mass_kg, PAY.com_m, PAY.inertia_kgm2, 0.0)
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    m_axial = ACT.reflected_mass_kg + ACT.leg_moving_mass_kg
    energy, body = [], []
    for k in range(0, 10_000, 250):
        eta = [rec[c][k] for c in POSE[3:]]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, _R(*eta).flatten())
        data.qpos[:] = [rec["pos_x_m"][k], rec["pos_y_m"][k], rec["pos_z_m"][k] - H0, *quat]
        data.qvel[:] = [rec["vel_x_mps"][k], rec["vel_y_mps"][k], rec["vel_z_mps"][k], *[rec[c][k] for c in OMEGA]]
        mujoco.mj_forward(model, data)
        body.append(data.energy[1])
        energy.append(data.energy[1] + 0.5 * m_axial * sum(rec[n][k] ** 2 for n in VEL))
    energy = np.array(energy)
    assert energy[0] > 1e-3                            # it does move
    assert np.ptp(body) / energy[0] > 1e-3             # the body and the actuators exchange energy
    assert np.ptp(energy) / energy[0] < 1e-9


# ---- the leg drive against its transfer function ----------------------------------------------

def test_leg_drive_small_step_matches_its_closed_loop_transfer_function(unzipped):
    """A 0.05 mm step on leg 1 with a negligible payload (the legs decouple), no friction, no
    gravity, the feedback loops alone (no acceleration feed-forward, an unfiltered velocity
    feed-forward): the FMU's leg length follows T = L/(1+L), L = P K_v (s + K_p), with
    P = 1/(m_a s^2), K_v = m_v w_v (1 + w_i/s) w_c/(s + w_c) (docs/models.md "Cascade drive")."""
    step = 5e-5
    rig = Rig(unzipped, viscous_friction_Nspm=0.0, coulomb_friction_N=0.0, gravity_mps2=0.0,
              acceleration_feedforward=0.0, reference_filter_hz=1e4,
              **_payload_parameters(1e-3, (0.0, 0.0, 0.0), [[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, 1e-6]]))
    try:
        legs = np.tile(CFG.neutral_leg_len_m, (300, 1))
        legs[:, 0] += step
        n = len(legs)
        lens, sat = np.empty(n), False
        for k in range(n):
            rec = rig.run(legs[k:k + 1])
            lens[k] = rec["leg1_len_m"][0]
            sat |= any(rig.flags(SAT))
    finally:
        rig.close()
    assert not sat                                     # the linear regime the transfer function describes
    m_a = ACT.reflected_mass_kg + ACT.leg_moving_mass_kg
    m_v = m_a + ACT.tuning_payload_mass_kg * (L0 / H0) ** 2 / 6
    wv, wi = 2 * np.pi * ACT.velocity_loop_bandwidth_hz, 2 * np.pi * ACT.velocity_loop_integral_hz
    wc, kp = 2 * np.pi * ACT.current_loop_bandwidth_hz, 2 * np.pi * ACT.position_loop_bandwidth_hz
    s = control.tf("s")
    loop = (1 / (m_a * s ** 2)) * m_v * wv * (1 + wi / s) * (wc / (s + wc)) * (s + kp)
    closed = control.feedback(loop, 1)
    t = np.linspace(0.0, n * H, 20 * n + 1)
    ref = step * np.clip(t / H, 0.0, 1.0)              # the drive interpolates the new setpoint over one step
    resp = control.forced_response(closed, T=t, U=ref).outputs
    expected = np.interp(np.arange(1, n + 1) * H, t, resp)
    actual = lens - CFG.neutral_leg_len_m[0]
    assert np.max(np.abs(actual - expected)) < 0.03 * step
    assert actual.max() > 1.02 * step                  # the loop overshoots as its transfer function says
    assert abs(actual[-1] - step) < 0.01 * step


def _bang_bang_poses(a_x: float, a_yaw: float, segment_s: float) -> np.ndarray:
    """Poses (one per FMU step) of a surge and yaw manoeuvre whose accelerations step between
    +a, -a and +a (segments of segment_s, 2 segment_s, segment_s): out and back to rest, the
    acceleration steps a cueing period's targets give the setpoint stream."""
    n = int(round(segment_s / H))
    acc = np.concatenate([np.ones(n), -np.ones(2 * n), np.ones(n), np.zeros(n)])
    poses = np.zeros((len(acc), 6))
    for col, a in ((0, a_x), (5, a_yaw)):
        v = np.cumsum(a * acc) * H
        poses[:, col] = np.cumsum(v) * H
    return poses


def test_the_acceleration_feed_forward_follows_acceleration_steps(unzipped):
    """Steps of the commanded acceleration (surge 3 m/s^2 with yaw 60 deg/s^2, default payload,
    gravity and friction on): the model-based feed-forward (J^-T M J^-1 l'' + m_a l'' with the
    tuning payload, plus the friction at the setpoint's velocity) gives the legs the forces the
    steps need at once, so the platform's surge acceleration (its mean over 20 ms, as the
    bench's 100 Hz trace sees it) overshoots the commanded one far less than with the
    feedback loops alone, which first have to build a tracking error."""
    poses = _bang_bang_poses(3.0, math.radians(60.0), 0.25)
    legs = np.array([inverse_kinematics(CFG, p) for p in poses])
    peak = {}
    for ff in (0.0, 1.0):
        rig = Rig(unzipped, acceleration_feedforward=ff)
        try:
            rec = rig.run(legs)
        finally:
            rig.close()
        v = np.asarray(rec["vel_x_mps"])[::10]
        a = np.gradient(v, 10 * H)
        peak[ff] = float(np.max(np.abs(a)))
    assert peak[1.0] < 1.01 * 3.0                       # (measured 1.001)
    assert peak[1.0] - 3.0 < 0.1 * (peak[0.0] - 3.0)    # (1.17 with the loops alone)


def _reference(legs: np.ndarray) -> np.ndarray:
    """The drives' reference: the leg setpoints through the first-order reference filter
    (``reference_filter_hz``, docs/models.md "Cascade drive"), from rest at neutral."""
    a = 1.0 - math.exp(-2.0 * math.pi * ACT.reference_filter_hz * H)
    r, out = np.array(CFG.neutral_leg_len_m, float), np.empty_like(legs)
    for k, sp in enumerate(legs):
        r = r + (sp - r) * a
        out[k] = r
    return out


def test_a_heavier_payload_degrades_the_tracking(unzipped):
    """The drives keep their feedback tuning for the default payload (the feed-forward knows the
    payload's mass properties): with the heavy payload the legs lag their reference more, with
    the light one less."""
    legs = _sines(3.0)
    errors = {}
    for name in ("payload_light.toml", None, "payload_heavy_offcentre.toml"):
        pc = CFG if name is None else load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform" / name)
        rig = Rig(unzipped, **pc.payload.fmu_parameters())
        try:
            rec = rig.run(legs)
        finally:
            rig.close()
        errors[name] = np.sqrt(np.mean((np.column_stack([rec[n] for n in LEN]) - _reference(legs)) ** 2))
    assert errors["payload_light.toml"] < errors[None] < errors["payload_heavy_offcentre.toml"]


def test_torque_saturates_and_recovers_without_windup(unzipped):
    """A 10 mm heave step: the drives saturate at the peak torque, flag it, and then settle on
    the setpoint without the overshoot of a wound-up integrator."""
    rig = Rig(unzipped)
    try:
        legs = np.tile(_legs(np.array([0, 0, -0.01, 0, 0, 0])), (1500, 1))
        saturated, torque, z = False, [], []
        for k in range(20):
            z.extend(rig.run(legs[k:k + 1])["pos_z_m"])
            saturated |= any(rig.flags(SAT))
            torque.extend(rig.get(TORQUE))
        rec = rig.run(legs[20:])
    finally:
        rig.close()
    assert saturated and np.max(np.abs(torque)) == pytest.approx(ACT.motor_torque_peak_Nm, rel=0.05)
    z = np.concatenate([z, rec["pos_z_m"]])
    assert abs(z[-1] + 0.01) < 1e-5
    assert z.min() > -0.01 - 0.003                     # overshoot below 30 %


# ---- configuration ----------------------------------------------------------------------------

def _payload_file(tmp_path: Path, mass="600.0", com="[0.0, 0.0, -0.45]",
                  inertia="[[162.5, 0.0, 0.0], [0.0, 250.0, 0.0], [0.0, 0.0, 312.5]]") -> Path:
    f = tmp_path / "payload.toml"
    f.write_text(f"[payload]\nmass_kg = {mass}\ncom_m = {com}\ninertia_kgm2 = {inertia}\n")
    return f


@pytest.mark.parametrize("kwargs, key, words", [
    ({"mass": "-5.0"}, "payload.mass_kg", "expected a mass in (0, 100000] kg, found -5.0"),
    ({"mass": "1e308"}, "payload.mass_kg", "expected a mass in (0, 100000] kg, found 1e+308"),
    ({"com": "[0.0, 0.0, -1e308]"}, "payload.com_m[2]", "expected a coordinate in [-10, 10] m, found -1e+308"),
    ({"inertia": "[[100.0, 5.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]]"}, "payload.inertia_kgm2", "symmetric"),
    ({"inertia": "[[100.0, 0.0, 0.0], [0.0, -100.0, 0.0], [0.0, 0.0, 100.0]]"}, "payload.inertia_kgm2",
     "positive-definite"),
    ({"inertia": "[[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 100.0]]"}, "payload.inertia_kgm2", "triangle"),
    ({"mass": "1e-9"}, "payload.inertia_kgm2", "radii of gyration sqrt(I / m) in [0.01, 10] m"),
    ({"inertia": "[[0.001, 0.0, 0.0], [0.0, 0.001, 0.0], [0.0, 0.0, 0.001]]"}, "payload.inertia_kgm2",
     "found 0.00129 to 0.00129 m for 600 kg"),
    ({"mass": "8000.0"}, "payload.mass_kg", "cannot hold this payload at neutral"),
    ({"mass": "2500.0", "com": "[0.5, 0.0, -0.5]"}, "payload.mass_kg", "cannot hold this payload at neutral"),
])
def test_bad_payload_is_a_one_line_error_naming_file_and_key(tmp_path, kwargs, key, words):
    f = _payload_file(tmp_path, **kwargs)
    with pytest.raises(ConfigError) as exc:
        load_platform(model="rigid_body", payload=f)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{f}: {key}: ") and words in msg


def test_kinematic_model_skips_the_hold_check_and_rigid_body_is_the_default(tmp_path):
    f = _payload_file(tmp_path, mass="8000.0")
    cfg = load_platform(payload=f)                      # kinematic: no actuators to hold it
    assert cfg.model == "kinematic" and cfg.fmu_parameters()["model"] == 0
    assert cfg.fmu_parameters()["payload_mass_kg"] == 8000.0
    from hil.config.bench import PlatformParams, load_bench_config

    assert PlatformParams().model == "rigid_body"
    assert load_bench_config(None).platform.model == "rigid_body"     # the built-in configs/default.toml


def test_bad_actuator_value_names_the_key(tmp_path):
    text = DEFAULT_PLATFORM.read_text().replace("motor_torque_peak_Nm = 37.8", "motor_torque_peak_Nm = 5.0")
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"p\.toml: actuator\.motor_torque_peak_Nm: expected >= motor_torque_cont_Nm"):
        load_platform(tmp_path / "p.toml")


@pytest.mark.parametrize("line, new, key", [
    ("coulomb_friction_N = 200.0", "coulomb_friction_N = 1e6", "coulomb_friction_N: expected < 0.5 of the peak leg force"),
    ("viscous_friction_Nspm = 400.0", "viscous_friction_Nspm = 2e4", "viscous_friction_Nspm: expected a viscous friction"),
    ("thermal_time_constant_s = 300.0", "thermal_time_constant_s = 1e-9", "thermal_time_constant_s: expected >= 1 s"),
])
def test_a_friction_or_thermal_constant_a_drive_cannot_have_is_refused(tmp_path, line, new, key):
    # a Coulomb friction of 1 MN (42x the peak force) ran, the trace's leg forces at 20x their limit
    text = DEFAULT_PLATFORM.read_text()
    assert line in text
    (tmp_path / "p.toml").write_text(text.replace(line, new))
    with pytest.raises(ConfigError, match=rf"p\.toml: actuator\.{key}"):
        load_platform(tmp_path / "p.toml")


def test_fmu_refuses_a_payload_its_drives_cannot_hold(unzipped):
    log: list[str] = []
    with pytest.raises(Exception):
        Rig(unzipped, log=log, payload_mass_kg=20000.0)
    assert any("cannot hold the payload at neutral: leg" in m and "motor_torque_peak_Nm" in m for m in log)


# ---- the bench writes the model and the payload into the FMU ---------------------------------

@pytest.mark.slow
def test_bench_config_selects_the_rigid_body_model_and_the_payload_file(tmp_path):
    """``[platform] model`` and ``payload`` reach the FMU (its initial leg forces are the heavy
    payload's statics), and a short bench run with them completes."""
    from hil.bench.bench import run_bench
    from hil.bench.builder import build
    from hil.config.bench import load_bench_config

    sets = ["run.duration_s=2.0", 'cueing.algorithm="washout"', 'platform.model="rigid_body"',
            'platform.payload="configs/platform/payload_heavy_offcentre.toml"', "run.report=false"]
    cfg = load_bench_config(None, sets)
    parts = build(cfg)
    try:
        assert parts.platform_cfg.model == "rigid_body" and parts.platform_cfg.payload.mass_kg == 1200.0
        forces = parts.platform.outputs(FORCE).get()
    finally:
        parts.close()
    p = parts.platform_cfg.payload
    np.testing.assert_allclose(forces, _virtual_work_forces(p.mass_kg, p.com_m), rtol=1e-7)
    run_dir, summary = run_bench(cfg, tmp_path / "run")
    assert summary["status"] == "completed", summary.get("reason")


def test_bench_config_rejects_an_unknown_model():
    from hil.config.bench import load_bench_config

    with pytest.raises(ConfigError, match="platform.model"):
        load_bench_config(None, ['platform.model="dynamic"'])


def test_actuator_outputs_follow_the_cylinder_equations(unzipped):
    """Along a motion, at every output instant: the motor's force G_r tau drives the axial mass
    m_a = J_m (2 pi N / p)^2 + m_l, the friction and the leg's weight component and pushes the
    platform with the leg force; the electrical power is tau G_r l' / eta motoring, * eta
    regenerating; held at neutral the I2t load rises as (tau / tau_cont)^2 (1 - exp(-t / T))."""
    G_r = 2 * np.pi * ACT.gear_ratio / ACT.ballscrew_pitch_m
    m_a = ACT.rotor_inertia_kgm2 * G_r ** 2 + ACT.leg_moving_mass_kg
    POWER = [f"leg{i}_power_W" for i in range(1, 7)]
    LACC = [f"leg{i}_acc_mps2" for i in range(1, 7)]
    rig = Rig(unzipped)
    try:
        hold = rig.run(np.tile(CFG.neutral_leg_len_m, (1000, 1)))
        thermal = rig.get([f"leg{i}_thermal_load" for i in range(1, 7)])
        tau0 = rig.get(TORQUE)
        legs = _sines(1.5)
        tau, power, lacc, total = [], [], [], []
        rec = {n: [] for n in RECORD}
        for row in legs:
            r = rig.run(row[None, :])
            for n in RECORD:
                rec[n].append(r[n][0])
            tau.append(rig.get(TORQUE))
            power.append(rig.get(POWER))
            lacc.append(rig.get(LACC))
            total.append(rig.get(["power_total_W"])[0])
    finally:
        rig.close()
    np.testing.assert_allclose(thermal, (tau0 / ACT.motor_torque_cont_Nm) ** 2 * (1 - np.exp(-1.0 / ACT.thermal_time_constant_s)),
                               rtol=1e-9)
    assert np.all(np.column_stack([hold[n] for n in FORCE]) > 0)
    tau, power, lacc = np.array(tau), np.array(power), np.array(lacc)
    rec = {n: np.array(v) for n, v in rec.items()}
    vel = np.column_stack([rec[n] for n in VEL])
    f = np.column_stack([rec[n] for n in FORCE])
    u_z = np.array([_jacobian_twist([rec[c][k] for c in POSE])[:, 2] for k in range(len(legs))])
    friction = ACT.coulomb_friction_N * np.tanh(vel / ACT.friction_velocity_mps) + ACT.viscous_friction_Nspm * vel
    expected_f = G_r * tau - friction + ACT.leg_moving_mass_kg * G * u_z - m_a * lacc
    np.testing.assert_allclose(f, expected_f, rtol=0, atol=1e-6 * np.abs(G_r * tau).max())
    assert np.abs(m_a * lacc).max() > 500.0            # the reflected inertia is a large part of it
    pm = tau * G_r * vel
    np.testing.assert_allclose(power, np.where(pm >= 0, pm / ACT.drive_efficiency, pm * ACT.drive_efficiency),
                               rtol=1e-12, atol=1e-9)
    assert (power < 0).any() and (power > 0).any()     # motoring and regenerating
    np.testing.assert_allclose(total, power.sum(axis=1), rtol=1e-12, atol=1e-9)


def test_an_integer_beyond_a_float_is_a_one_line_error_naming_the_key(tmp_path):
    """A hostile platform file found it: an [actuator] integer too large for a float raised
    OverflowError (an internal error, exit 3) instead of a ConfigError."""
    text = (REPO_ROOT / "configs/platform/moog_6dof2000e.toml").read_text()
    f = tmp_path / "platform.toml"
    f.write_text(text.replace("gear_ratio = 1.0", "gear_ratio = " + "9" * 400, 1))
    with pytest.raises(ConfigError) as exc:
        load_platform(f, model="rigid_body")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{f}: actuator.gear_ratio: expected a finite number")


@pytest.mark.parametrize("key", sorted(__import__("hil.platform.dynamics", fromlist=["ACTUATOR_MAX"]).ACTUATOR_MAX))
def test_an_actuator_value_beyond_the_fmus_range_names_its_key(tmp_path, key):
    """Each [actuator] key at 1e308 (what the hostile-file property tries) is refused naming that
    key, before a derived quantity overflows (a rotor inertia of 1e308 named node.park_force_fraction)."""
    import re

    text = re.sub(rf"(?m)^{key} = \S+", f"{key} = 1e308", DEFAULT_PLATFORM.read_text())
    assert f"{key} = 1e308" in text
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_platform(tmp_path / "p.toml", model="rigid_body")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 'p.toml'}: actuator.{key}: ") and "1e+308" in msg
