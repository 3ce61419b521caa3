"""Platform dynamics data: the payload (one rigid body) and the electric cylinders, and statics.

The platform FMU's rigid-body model (``fmus/stewart_platform``, ``model = 1``; equations in
``docs/models.md`` "Platform dynamics") needs the moving body's mass, centre of mass and inertia
and each leg's actuator data. They live in the platform file next to the geometry
(``[payload]``, ``[actuator]`` in ``configs/platform/moog_6dof2000e.toml``); a payload file
(``configs/platform/payload_*.toml``, one ``[payload]`` table) can replace the ``[payload]``.
This module reads and checks those tables and holds the pure functions the Python side needs
before a run: the static leg forces by virtual work, ``J^T f = -G``.

Conventions (``docs/conventions.md``): frames I (base, z down) and S (platform); the centre of
mass ``com_m`` is in S (z down, so a centre of mass above the joint plane has ``com_m[2] < 0``);
the inertia tensor is about the centre of mass in S axes (tensor elements: ``I[0][1] = -∫xy dm``).
A leg force is positive when the leg pushes the platform away from the base (compression).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from hil.errors import ConfigError

if TYPE_CHECKING:
    from hil.platform.kinematics import PlatformConfig

#: Platform model names of ``[platform] model`` -> the FMU's ``model`` parameter.
MODELS = {"kinematic": 0, "rigid_body": 1}


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _number(v: object, file: str, key: str) -> float:
    try:                                   # an int beyond a float's range is not finite either
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(float(v))
    except OverflowError:
        ok = False
    if not ok:
        shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
        raise ConfigError(f"expected a finite number, found {shown}", file=file, key=key)
    return float(v)


def _known(tab: dict, keys, file: str, table: str) -> None:
    from hil.config import near_miss

    for k in tab:
        if k not in keys:
            raise ConfigError(f"unknown key{near_miss(k, keys)}; known keys: {', '.join(keys)}",
                              file=file, key=f"{table}.{k}")
    for k in keys:
        if k not in tab:
            raise ConfigError("missing key", file=file, key=f"{table}.{k}")


@dataclass(frozen=True, eq=False)
class PayloadConfig:
    """The moving platform and its payload as one rigid body (SI units).

    Attributes
    ----------
    mass_kg : float
        Mass of the moving platform + payload.
    com_m : ndarray (3,)
        Centre of mass in S (platform frame, z down), m.
    inertia_kgm2 : ndarray (3, 3)
        Inertia tensor about the centre of mass, S axes, kg m^2 (symmetric, positive definite).
    source : str
        File the payload came from (for messages).
    """

    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray
    source: str = "<memory>"

    def fmu_parameters(self) -> dict[str, float]:
        """The platform FMU's ``payload_*`` parameters."""
        c, inertia = self.com_m, self.inertia_kgm2
        return {"payload_mass_kg": self.mass_kg, "payload_com_x_m": float(c[0]),
                "payload_com_y_m": float(c[1]), "payload_com_z_m": float(c[2]),
                "payload_inertia_xx_kgm2": float(inertia[0, 0]), "payload_inertia_yy_kgm2": float(inertia[1, 1]),
                "payload_inertia_zz_kgm2": float(inertia[2, 2]), "payload_inertia_xy_kgm2": float(inertia[0, 1]),
                "payload_inertia_xz_kgm2": float(inertia[0, 2]), "payload_inertia_yz_kgm2": float(inertia[1, 2])}


#: ``[actuator]`` keys (file unit in the name; ``motor_speed_max_rpm`` is converted to rad/s).
ACTUATOR_KEYS = ("ballscrew_pitch_m", "gear_ratio", "rotor_inertia_kgm2", "leg_moving_mass_kg",
                 "viscous_friction_Nspm", "coulomb_friction_N", "friction_velocity_mps",
                 "motor_torque_peak_Nm", "motor_torque_cont_Nm", "motor_speed_max_rpm", "drive_efficiency",
                 "position_loop_bandwidth_hz", "velocity_loop_bandwidth_hz", "velocity_loop_integral_hz",
                 "current_loop_bandwidth_hz", "acceleration_feedforward", "reference_filter_hz", "tuning_payload_mass_kg",
                 "thermal_time_constant_s")

#: The largest value of each ``[actuator]`` key: the platform FMU's own parameter checks
#: (``fmus/stewart_platform/model.c``; the speed there in rad/s, 1e5 rad/s ~ 9.5e5 rpm), so a file
#: the FMU would refuse at instantiation (or whose derived forces overflow: a rotor inertia of
#: 1e308 made the reflected mass infinite) is refused here, naming its key.
ACTUATOR_MAX = {"ballscrew_pitch_m": 1.0, "gear_ratio": 1000.0, "rotor_inertia_kgm2": 10.0, "leg_moving_mass_kg": 1e4,
                "viscous_friction_Nspm": 1e7, "coulomb_friction_N": 1e6, "friction_velocity_mps": 1.0,
                "motor_torque_peak_Nm": 1e5, "motor_torque_cont_Nm": 1e5, "motor_speed_max_rpm": 1e5 * 60.0 / (2 * math.pi),
                "current_loop_bandwidth_hz": 1e5, "reference_filter_hz": 1e4, "tuning_payload_mass_kg": 1e5,
                "thermal_time_constant_s": 1e6}


@dataclass(frozen=True)
class ActuatorConfig:
    """One electric cylinder (servo motor -> gear -> ballscrew) and its cascade drive.

    Every leg has the same actuator. Field names carry their unit; ``docs/models.md`` "Platform
    dynamics" has the equations, ``docs/references.md`` the source of each default.
    """

    ballscrew_pitch_m: float
    gear_ratio: float
    rotor_inertia_kgm2: float
    leg_moving_mass_kg: float
    viscous_friction_Nspm: float
    coulomb_friction_N: float
    friction_velocity_mps: float
    motor_torque_peak_Nm: float
    motor_torque_cont_Nm: float
    motor_speed_max_rpm: float
    drive_efficiency: float
    position_loop_bandwidth_hz: float
    velocity_loop_bandwidth_hz: float
    velocity_loop_integral_hz: float
    current_loop_bandwidth_hz: float
    acceleration_feedforward: float
    reference_filter_hz: float
    tuning_payload_mass_kg: float
    thermal_time_constant_s: float

    @property
    def screw_radpm(self) -> float:
        """Motor angle per leg length ``2 π N / p``, rad/m."""
        return 2.0 * math.pi * self.gear_ratio / self.ballscrew_pitch_m

    @property
    def reflected_mass_kg(self) -> float:
        """Rotor inertia reflected to the leg, ``J_m (2 π N / p)^2``, kg."""
        return self.rotor_inertia_kgm2 * self.screw_radpm ** 2

    @property
    def force_cont_N(self) -> float:
        """Continuous leg force of the motor, ``τ_cont 2 π N / p``, N."""
        return self.motor_torque_cont_Nm * self.screw_radpm

    @property
    def force_peak_N(self) -> float:
        """Peak leg force (the drive's torque limit), ``τ_peak 2 π N / p``, N."""
        return self.motor_torque_peak_Nm * self.screw_radpm

    @property
    def leg_speed_max_mps(self) -> float:
        """Leg speed at the motor speed limit, m/s."""
        return self.motor_speed_max_rpm * 2.0 * math.pi / 60.0 / self.screw_radpm

    def fmu_parameters(self) -> dict[str, float]:
        """The platform FMU's actuator parameters (``motor_speed_max_radps`` in rad/s)."""
        p = {k: float(getattr(self, k)) for k in ACTUATOR_KEYS if k != "motor_speed_max_rpm"}
        p["motor_speed_max_radps"] = self.motor_speed_max_rpm * 2.0 * math.pi / 60.0
        return p


#: Largest ``payload.mass_kg`` (kg) and ``|com_m|`` (m) accepted: no payload's; 1e308 overflows the force map.
PAYLOAD_MASS_MAX_KG, PAYLOAD_COM_MAX_M = 1e5, 10.0


def read_payload(tab: Any, file: str) -> PayloadConfig:
    """A ``[payload]`` table (``mass_kg``, ``com_m`` = [x, y, z], ``inertia_kgm2`` = 3x3) -> PayloadConfig.

    Raises
    ------
    ConfigError
        Naming the file and the key: a missing or unknown key, a mass or a centre of mass out of
        range (:data:`PAYLOAD_MASS_MAX_KG`, :data:`PAYLOAD_COM_MAX_M`), an inertia that is not
        a symmetric 3x3 matrix, not positive definite, or not a rigid body's (a principal moment
        larger than the sum of the other two).
    """
    if not isinstance(tab, dict):
        raise ConfigError("missing table" if tab is None else f"expected a table, found {tab!r}",
                          file=file, key="payload")
    _known(tab, ("mass_kg", "com_m", "inertia_kgm2"), file, "payload")
    mass = _number(tab["mass_kg"], file, "payload.mass_kg")
    if not 0.0 < mass <= PAYLOAD_MASS_MAX_KG:
        raise ConfigError(f"expected a mass in (0, {PAYLOAD_MASS_MAX_KG:g}] kg, found {mass} kg", file=file,
                          key="payload.mass_kg")
    com = tab["com_m"]
    if not isinstance(com, list) or len(com) != 3:
        raise ConfigError(f"expected [x, y, z] in m (platform frame, z down), found {com!r}", file=file,
                          key="payload.com_m")
    com_m = np.array([_number(v, file, f"payload.com_m[{i}]") for i, v in enumerate(com)])
    for i, c in enumerate(com_m):
        if not abs(c) <= PAYLOAD_COM_MAX_M:
            raise ConfigError(f"expected a coordinate in [-{PAYLOAD_COM_MAX_M:g}, {PAYLOAD_COM_MAX_M:g}] m, "
                              f"found {c} m", file=file, key=f"payload.com_m[{i}]")
    rows = tab["inertia_kgm2"]
    if not (isinstance(rows, list) and len(rows) == 3 and all(isinstance(r, list) and len(r) == 3 for r in rows)):
        raise ConfigError(f"expected a 3x3 array [[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]] in kg m^2, "
                          f"found {rows!r}", file=file, key="payload.inertia_kgm2")
    inertia = np.array([[_number(v, file, f"payload.inertia_kgm2[{r}][{c}]") for c, v in enumerate(row)]
                        for r, row in enumerate(rows)])
    scale = float(np.max(np.abs(inertia))) or 1.0
    asym = float(np.max(np.abs(inertia - inertia.T)))
    if asym > 1e-9 * scale:
        r, c = np.unravel_index(int(np.argmax(np.abs(inertia - inertia.T))), (3, 3))
        raise ConfigError(f"expected a symmetric inertia tensor, found [{r}][{c}] = {inertia[r, c]} but "
                          f"[{c}][{r}] = {inertia[c, r]} kg m^2", file=file, key="payload.inertia_kgm2")
    eig = np.linalg.eigvalsh(inertia)
    if not eig[0] > 0.0:
        raise ConfigError(f"expected a positive-definite inertia tensor, found principal moments "
                          f"{', '.join(f'{e:.6g}' for e in eig)} kg m^2", file=file, key="payload.inertia_kgm2")
    if eig[2] > (eig[0] + eig[1]) * (1.0 + 1e-9):
        raise ConfigError(f"not a rigid body's inertia: principal moment {eig[2]:.6g} > {eig[0]:.6g} + "
                          f"{eig[1]:.6g} kg m^2 (the triangle inequality)", file=file, key="payload.inertia_kgm2")
    gyration = np.sqrt(eig / mass)
    if not (GYRATION_MIN_M <= gyration[0] and gyration[2] <= GYRATION_MAX_M):
        raise ConfigError(f"expected radii of gyration sqrt(I / m) in [{GYRATION_MIN_M:g}, {GYRATION_MAX_M:g}] m "
                          f"(a cockpit's are tenths of a metre), found {gyration[0]:.3g} to {gyration[2]:.3g} m "
                          f"for {mass:g} kg and principal moments {eig[0]:.6g} to {eig[2]:.6g} kg m^2 (mass or inertia "
                          "in the wrong unit?)", file=file, key="payload.inertia_kgm2")
    return PayloadConfig(mass_kg=mass, com_m=_frozen(com_m), inertia_kgm2=_frozen(inertia), source=file)


#: The largest share of the peak leg force that the Coulomb friction, or the viscous friction at
#: the leg's top speed, may take (an electric cylinder's is a few per cent: 200 N of 23.7 kN here).
FRICTION_MAX_SHARE = 0.5


#: The payload's radii of gyration ``sqrt(I / m)`` about its principal axes, bounds, m: a body
#: whose mass and inertia disagree more than this (1e-9 kg with a cockpit's inertia) is a unit slip.
GYRATION_MIN_M = 0.01
GYRATION_MAX_M = 10.0


def read_actuator(tab: Any, file: str) -> ActuatorConfig:
    """An ``[actuator]`` table -> ActuatorConfig (ConfigError naming file and key when a value is out of range)."""
    if not isinstance(tab, dict):
        raise ConfigError("missing table" if tab is None else f"expected a table, found {tab!r}",
                          file=file, key="actuator")
    _known(tab, ACTUATOR_KEYS, file, "actuator")
    v = {k: _number(tab[k], file, f"actuator.{k}") for k in ACTUATOR_KEYS}

    def need(key: str, ok: bool, expected: str) -> None:
        if not ok:
            raise ConfigError(f"expected {expected}, found {v[key]}", file=file, key=f"actuator.{key}")

    for k in ("ballscrew_pitch_m", "gear_ratio", "friction_velocity_mps", "motor_torque_cont_Nm",
              "motor_speed_max_rpm", "position_loop_bandwidth_hz", "velocity_loop_bandwidth_hz",
              "velocity_loop_integral_hz", "current_loop_bandwidth_hz", "reference_filter_hz",
              "thermal_time_constant_s"):
        need(k, v[k] > 0.0, "> 0")
    for k in ("rotor_inertia_kgm2", "leg_moving_mass_kg", "viscous_friction_Nspm", "coulomb_friction_N",
              "tuning_payload_mass_kg"):
        need(k, v[k] >= 0.0, ">= 0")
    # a motor winding heats over minutes; a time constant below a second is a unit slip (ms?)
    need("thermal_time_constant_s", v["thermal_time_constant_s"] >= 1.0, ">= 1 s")
    for k, hi in ACTUATOR_MAX.items():
        need(k, v[k] <= hi, f"<= {hi:g}")
    need("motor_torque_peak_Nm", v["motor_torque_peak_Nm"] >= v["motor_torque_cont_Nm"],
         f">= motor_torque_cont_Nm = {v['motor_torque_cont_Nm']} N m")
    peak_N = v["motor_torque_peak_Nm"] * 2.0 * math.pi * v["gear_ratio"] / v["ballscrew_pitch_m"]
    need("coulomb_friction_N", v["coulomb_friction_N"] < FRICTION_MAX_SHARE * peak_N,
         f"< {FRICTION_MAX_SHARE:g} of the peak leg force ({FRICTION_MAX_SHARE * peak_N:.0f} N of {peak_N:.0f} N: "
         "a drive whose friction takes more is not an electric cylinder)")
    v_max = v["motor_speed_max_rpm"] * 2.0 * math.pi / 60.0 * v["ballscrew_pitch_m"] / (2.0 * math.pi * v["gear_ratio"])
    need("viscous_friction_Nspm", v["viscous_friction_Nspm"] * v_max < FRICTION_MAX_SHARE * peak_N,
         f"a viscous friction at the leg's top speed ({v_max:.2f} m/s) < {FRICTION_MAX_SHARE:g} of the peak leg "
         f"force ({peak_N:.0f} N)")
    need("drive_efficiency", 0.0 < v["drive_efficiency"] <= 1.0, "0 < efficiency <= 1")
    need("acceleration_feedforward", 0.0 <= v["acceleration_feedforward"] <= 1.5,
         "a feed-forward gain 0 <= gain <= 1.5 (1: the design mass exactly)")
    need("velocity_loop_bandwidth_hz", v["velocity_loop_bandwidth_hz"] <= 250.0,
         "<= 250 Hz (the drives sample at 4 kHz)")
    need("position_loop_bandwidth_hz", v["position_loop_bandwidth_hz"] < v["velocity_loop_bandwidth_hz"],
         f"< velocity_loop_bandwidth_hz = {v['velocity_loop_bandwidth_hz']} Hz (a cascade)")
    need("velocity_loop_integral_hz", v["velocity_loop_integral_hz"] < v["velocity_loop_bandwidth_hz"],
         f"< velocity_loop_bandwidth_hz = {v['velocity_loop_bandwidth_hz']} Hz")
    return ActuatorConfig(**v)


@njit(cache=True, nogil=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True)
def _mat3_vec(m, x0, x1, x2, i):
    """Row ``i`` of the 3x3 ``m`` times (x0, x1, x2)."""
    return m[i, 0] * x0 + m[i, 1] * x1 + m[i, 2] * x2


@njit(cache=True, nogil=True)
def _solve_into(a, b) -> None:
    """``b <- a^-1 b`` for a square ``a`` (n, n) and ``b`` (n, k), both overwritten: Gaussian
    elimination with partial pivoting (the row of the largest magnitude in each column), as
    LAPACK's ``gesv``."""
    n = a.shape[0]
    for col in range(n):
        piv, best = col, abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > best:
                piv, best = r, abs(a[r, col])
        if piv != col:
            for j in range(n):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            for j in range(b.shape[1]):
                b[col, j], b[piv, j] = b[piv, j], b[col, j]
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            for j in range(col + 1, n):
                a[r, j] -= f * a[col, j]
            for j in range(b.shape[1]):
                b[r, j] -= f * b[col, j]
    for col in range(n - 1, -1, -1):
        for j in range(b.shape[1]):
            t = b[col, j]
            for k in range(col + 1, n):
                t -= a[col, k] * b[k, j]
            b[col, j] = t / a[col, col]


@njit(cache=True, nogil=True)
def force_map_into(platform_joints, base_joints, neutral_height_m, gravity_mps2, mass_kg, com_m, inertia_kgm2,
                   axial_mass_kg, leg_mass_kg, coulomb_N, friction_velocity_mps, viscous_Nspm, pose, rate,
                   leg_f0, leg_A, drive_f0, drive_A) -> None:
    """The compiled inverse dynamics of :func:`force_map` (the one implementation; the statics
    are its rest case): writes ``leg_f0`` (6,), ``leg_A`` (6, 6), ``drive_f0``, ``drive_A``. The
    arguments before ``pose`` are a platform's model, :func:`force_map_args`; compiled callers
    (the washout family's leg guard) call it directly. Scalar arithmetic on 3- and 6-vectors (no
    BLAS or LAPACK call: the cueing calls it every period, between the bench's other blocks).

    Legs: ``v_i = R p_i + o - b_i`` (``R = L.T``, ``L = Rx(phi) Ry(theta) Rz(psi)``,
    ``o = (x, y, z - neutral_height_m)``), ``u_i = v_i / l_i``, twist Jacobian row
    ``J_i = [u_i, p_i x L u_i]``."""
    cf, sf = math.cos(pose[3]), math.sin(pose[3])
    ct, st = math.cos(pose[4]), math.sin(pose[4])
    cp, sp = math.cos(pose[5]), math.sin(pose[5])
    L = np.empty((3, 3))                              # I -> S
    L[0, 0], L[0, 1], L[0, 2] = ct * cp, ct * sp, -st
    L[1, 0], L[1, 1], L[1, 2] = sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct
    L[2, 0], L[2, 1], L[2, 2] = cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct
    R = L.T.copy()
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = 1.0, 0.0, -st
    E[1, 0], E[1, 1], E[1, 2] = 0.0, cf, sf * ct
    E[2, 0], E[2, 1], E[2, 2] = 0.0, -sf, cf * ct
    dphi, dth, dpsi = rate[3], rate[4], rate[5]
    edot = (-ct * dth * dpsi,                                        # E' eta'
            -sf * dphi * dth + (cf * ct * dphi - sf * st * dth) * dpsi,
            -cf * dphi * dth - (sf * ct * dphi + cf * st * dth) * dpsi)
    w0, w1, w2 = _mat3_vec(E, dphi, dth, dpsi, 0), _mat3_vec(E, dphi, dth, dpsi, 1), _mat3_vec(E, dphi, dth, dpsi, 2)
    J = np.empty((6, 6))
    uS = np.empty((6, 3))
    length = np.empty(6)
    ox, oy, oz = pose[0], pose[1], pose[2] - neutral_height_m
    for i in range(6):
        p0, p1, p2 = platform_joints[i, 0], platform_joints[i, 1], platform_joints[i, 2]
        v0 = _mat3_vec(R, p0, p1, p2, 0) + ox - base_joints[i, 0]
        v1 = _mat3_vec(R, p0, p1, p2, 1) + oy - base_joints[i, 1]
        v2 = _mat3_vec(R, p0, p1, p2, 2) + oz - base_joints[i, 2]
        length[i] = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        u0, u1, u2 = v0 / length[i], v1 / length[i], v2 / length[i]
        for k in range(3):
            uS[i, k] = _mat3_vec(L, u0, u1, u2, k)
        c0, c1, c2 = _cross(p0, p1, p2, uS[i, 0], uS[i, 1], uS[i, 2])
        J[i, 0], J[i, 1], J[i, 2] = u0, u1, u2
        J[i, 3], J[i, 4], J[i, 5] = c0, c1, c2
    # body: M_b nu' + b - G = J^T f, nu' = N a + n0, N = diag(1, E), n0 = (0, E' eta')
    m, c = mass_kg, com_m
    cx = np.empty((3, 3))
    cx[0, 0], cx[0, 1], cx[0, 2] = 0.0, -c[2], c[1]
    cx[1, 0], cx[1, 1], cx[1, 2] = c[2], 0.0, -c[0]
    cx[2, 0], cx[2, 1], cx[2, 2] = -c[1], c[0], 0.0
    M = np.zeros((6, 6))
    for k in range(3):
        M[k, k] = m
    for r in range(3):
        for k in range(3):
            rc, cl, cc = 0.0, 0.0, 0.0
            for j in range(3):
                rc += R[r, j] * cx[j, k]
                cl += cx[r, j] * L[j, k]
                cc += cx[r, j] * cx[j, k]
            M[r, 3 + k] = -m * rc
            M[3 + r, k] = m * cl
            M[3 + r, 3 + k] = inertia_kgm2[r, k] - m * cc
    a0, a1, a2 = _cross(w0, w1, w2, c[0], c[1], c[2])
    q0, q1, q2 = _cross(w0, w1, w2, a0, a1, a2)                    # w x (w x c)
    iw0, iw1, iw2 = (_mat3_vec(inertia_kgm2, w0, w1, w2, 0), _mat3_vec(inertia_kgm2, w0, w1, w2, 1),
                     _mat3_vec(inertia_kgm2, w0, w1, w2, 2))
    b = np.empty(6)
    for k in range(3):
        b[k] = m * _mat3_vec(R, q0, q1, q2, k)
    g0, g1, g2 = _cross(w0, w1, w2, iw0, iw1, iw2)
    h0, h1, h2 = _cross(c[0], c[1], c[2], q0, q1, q2)
    b[3], b[4], b[5] = g0 + m * h0, g1 + m * h1, g2 + m * h2
    mg = m * gravity_mps2
    gs0, gs1, gs2 = L[0, 2] * mg, L[1, 2] * mg, L[2, 2] * mg      # L (0, 0, m g)
    G = np.empty(6)
    G[0], G[1], G[2] = 0.0, 0.0, mg
    G[3], G[4], G[5] = _cross(c[0], c[1], c[2], gs0, gs1, gs2)
    rhs = np.empty((6, 7))                            # [M_b N | M_b n0 + b - G], solved by J^T
    for r in range(6):
        for k in range(3):
            rhs[r, k] = M[r, k]
            rhs[r, 3 + k] = M[r, 3] * E[0, k] + M[r, 4] * E[1, k] + M[r, 5] * E[2, k]
        rhs[r, 6] = M[r, 3] * edot[0] + M[r, 4] * edot[1] + M[r, 5] * edot[2] + b[r] - G[r]
    jt = J.T.copy()
    _solve_into(jt, rhs)
    for r in range(6):
        for k in range(6):
            leg_A[r, k] = rhs[r, k]
        leg_f0[r] = rhs[r, 6]
    # the cylinders: F_d = f + F_fr(l') - m_l g u_z + m_a l'', l'' = J nu' + c_i
    for i in range(6):
        p0, p1, p2 = platform_joints[i, 0], platform_joints[i, 1], platform_joints[i, 2]
        ld = J[i, 0] * rate[0] + J[i, 1] * rate[1] + J[i, 2] * rate[2] + J[i, 3] * w0 + J[i, 4] * w1 + J[i, 5] * w2
        jn0 = J[i, 3] * edot[0] + J[i, 4] * edot[1] + J[i, 5] * edot[2]
        q0, q1, q2 = _cross(w0, w1, w2, p0, p1, p2)                  # w x p_i, S
        vp0 = rate[0] + _mat3_vec(R, q0, q1, q2, 0)
        vp1 = rate[1] + _mat3_vec(R, q0, q1, q2, 1)
        vp2 = rate[2] + _mat3_vec(R, q0, q1, q2, 2)
        r0, r1, r2 = _cross(w0, w1, w2, q0, q1, q2)                  # w x (w x p_i)
        c_leg = ((vp0 * vp0 + vp1 * vp1 + vp2 * vp2 - ld * ld) / length[i]
                 + uS[i, 0] * r0 + uS[i, 1] * r1 + uS[i, 2] * r2)
        friction = coulomb_N * math.tanh(ld / friction_velocity_mps) + viscous_Nspm * ld
        drive_f0[i] = leg_f0[i] + friction - leg_mass_kg * gravity_mps2 * J[i, 2] + axial_mass_kg * (jn0 + c_leg)
        for k in range(3):
            drive_A[i, k] = leg_A[i, k] + axial_mass_kg * J[i, k]
            drive_A[i, 3 + k] = leg_A[i, 3 + k] + axial_mass_kg * (J[i, 3] * E[0, k] + J[i, 4] * E[1, k]
                                                                   + J[i, 5] * E[2, k])


@dataclass(frozen=True, eq=False)
class ForceMap:
    """The leg forces of a DOF acceleration at one pose and rate: affine, ``f = f0 + A a``.

    ``a`` is the DOF acceleration (x, y, z in m/s^2, roll, pitch, yaw Euler-angle accelerations in
    rad/s^2). ``drive_f0_N``, ``drive_A``: each motor's force along its leg ``F_d = G_r tau`` (the
    force the torque limit bounds, :attr:`ActuatorConfig.force_peak_N`); ``leg_f0_N``, ``leg_A``:
    the force the leg applies to the platform (the FMU's ``leg<i>_force_N``). Exact at the pose and
    rates they were made at (the dynamics are affine in the acceleration there).
    """

    drive_f0_N: np.ndarray      # (6,)
    drive_A: np.ndarray         # (6, 6) N per DOF acceleration
    leg_f0_N: np.ndarray        # (6,)
    leg_A: np.ndarray           # (6, 6)

    def drive_forces(self, acc) -> np.ndarray:
        """Motor forces F_d (6,) for the DOF acceleration ``acc`` (6,), N."""
        return self.drive_f0_N + self.drive_A @ np.asarray(acc, float)

    def leg_forces(self, acc) -> np.ndarray:
        """Leg forces on the platform (6,) for ``acc`` (6,), N."""
        return self.leg_f0_N + self.leg_A @ np.asarray(acc, float)


def force_map_args(cfg: PlatformConfig, payload: PayloadConfig, actuator: ActuatorConfig | None) -> tuple:
    """The model arguments of :func:`force_map_into` (those before ``pose``) for ``cfg`` with
    ``payload`` and ``actuator`` (None: the body alone, the statics' case)."""
    if actuator is None:                    # the body alone (statics: no cylinders)
        axial, leg_mass, coulomb, v_s, viscous = 0.0, 0.0, 0.0, 1.0, 0.0
    else:
        axial = actuator.reflected_mass_kg + actuator.leg_moving_mass_kg
        leg_mass, coulomb = actuator.leg_moving_mass_kg, actuator.coulomb_friction_N
        v_s, viscous = actuator.friction_velocity_mps, actuator.viscous_friction_Nspm
    return (cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, cfg.gravity_mps2, payload.mass_kg,
            payload.com_m, payload.inertia_kgm2, axial, leg_mass, coulomb, v_s, viscous)


def _map(cfg: PlatformConfig, payload: PayloadConfig, actuator: ActuatorConfig | None, pose, rate) -> ForceMap:
    pose = np.ascontiguousarray(pose, dtype=float)
    rate = np.ascontiguousarray(rate, dtype=float)
    if pose.shape != (6,) or rate.shape != (6,):
        raise ValueError(f"force_map: expected a pose and a rate of shape (6,), found {pose.shape} and {rate.shape}")
    out = (np.empty(6), np.empty((6, 6)), np.empty(6), np.empty((6, 6)))
    force_map_into(*force_map_args(cfg, payload, actuator), pose, rate, *out)
    return ForceMap(leg_f0_N=out[0], leg_A=out[1], drive_f0_N=out[2], drive_A=out[3])


def force_map(cfg: PlatformConfig, pose, rate) -> ForceMap:
    """The inverse dynamics of the rigid-body platform at ``pose`` (x, y, z, roll, pitch, yaw) and
    its rate (m/s, Euler-angle rates rad/s), linear in the DOF acceleration (``docs/models.md``
    "Platform dynamics"; the FMU's forward dynamics solved for the forces).

    With the twist ``nu = (o', w)``, ``w = E eta'``, its rate ``nu' = N a + n0`` (``N = diag(1, E)``,
    ``n0 = (0, E' eta')``). The body (Newton-Euler about S's origin, gravity and the centre-of-mass
    offset included): ``J^T f = M_b nu' + b - G``, so the legs push the platform with
    ``f = J^-T (M_b nu' + b - G)``. Each electric cylinder's motor then supplies
    ``F_d = f + F_fr(l') - m_l g u_z + m_a l''`` (friction ``F_c tanh(l'/v_s) + b_v l'``, the leg's
    moving mass ``m_l``, axial mass ``m_a`` = reflected rotor inertia + ``m_l``), with the leg
    acceleration ``l'' = J nu' + c``, ``c_i = (|v_p,i|^2 - l'_i^2) / l_i + (L u_i) . (w x (w x p_i))``.
    Compiled (:func:`force_map_into`, a few microseconds: the cueing calls it every period).

    Raises
    ------
    ValueError
        When ``cfg`` has no ``[payload]`` or ``[actuator]`` (a platform without dynamics data).
    """
    if cfg.payload is None or cfg.actuator is None:
        raise ValueError(f"{cfg.source}: force_map needs the platform's [payload] and [actuator] tables")
    return _map(cfg, cfg.payload, cfg.actuator, pose, rate)


def inverse_dynamics(cfg: PlatformConfig, pose, rate, acc) -> tuple[np.ndarray, np.ndarray]:
    """The forces a DOF acceleration ``acc`` needs at ``pose`` and ``rate`` (:func:`force_map`):
    ``(leg_force_N, drive_force_N)``, each (6,), N (compression positive)."""
    fm = force_map(cfg, pose, rate)
    return fm.leg_forces(acc), fm.drive_forces(acc)


def static_leg_forces(cfg: PlatformConfig, payload: PayloadConfig, pose=None) -> np.ndarray:
    """Leg forces holding ``payload`` at rest at ``pose`` (default neutral), N (compression positive).

    Virtual work: the legs' wrench about S's origin ``J^T f`` (rows of J ``[u_i, (p_i x L u_i)]``,
    force in I, moment in S) balances gravity ``G = [m g_I; c x (m L g_I)]``: ``J^T f = -G`` (the
    rest case of :func:`force_map`'s body).
    """
    pose = np.zeros(6) if pose is None else pose
    return _map(cfg, payload, None, pose, np.zeros(6)).leg_f0_N


def static_drive_forces(cfg: PlatformConfig, payload: PayloadConfig, actuator: ActuatorConfig) -> np.ndarray:
    """Each motor's force along its leg at neutral, at rest: the leg force plus the weight of the
    leg's moving mass along the leg, N."""
    f = static_leg_forces(cfg, payload)
    v = cfg.platform_joints_m - [0.0, 0.0, cfg.neutral_height_m] - cfg.base_joints_m
    u_z = v[:, 2] / np.linalg.norm(v, axis=1)
    return f - actuator.leg_moving_mass_kg * cfg.gravity_mps2 * u_z


def check_holds(cfg: PlatformConfig, payload: PayloadConfig, actuator: ActuatorConfig) -> None:
    """ConfigError (naming the payload's file and ``payload.mass_kg``) when a motor would need more
    than its continuous force to hold ``payload`` at neutral."""
    fd = static_drive_forces(cfg, payload, actuator)
    i = int(np.argmax(np.abs(fd)))
    if abs(fd[i]) > actuator.force_cont_N:
        raise ConfigError(
            f"the actuators cannot hold this payload at neutral: leg {i + 1} needs {abs(fd[i]):.0f} N, above the "
            f"continuous {actuator.force_cont_N:.0f} N (actuator.motor_torque_cont_Nm x 2 pi gear_ratio / "
            f"ballscrew_pitch_m in {cfg.source})", file=payload.source, key="payload.mass_kg")


def _skew(c: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])


def envelope_poses(cfg: PlatformConfig, keep: float = 1.0) -> np.ndarray:
    """The neutral pose and the 12 single-DOF extremes of the DOF envelope (times ``keep``), (13, 6)."""
    poses = [np.zeros(6)]
    for i in range(6):
        for bound in (cfg.pos_min, cfg.pos_max):
            p = np.zeros(6)
            p[i] = float(bound[i]) * keep
            poses.append(p)
    return np.array(poses)


def park_acc_bound(cfg: PlatformConfig, payload: PayloadConfig, actuator: ActuatorConfig, force_limit_N: float,
                   poses=None) -> float:
    """The largest leg acceleration, m/s², at which every leg force stays below ``force_limit_N``.

    A leg force is its static part (gravity, :func:`static_leg_forces`) plus the body's inertia
    the leg accelerations ``l̈`` need: with the twist Jacobian ``J`` (rows ``[u_i, (R p_i) × u_i]``)
    and the body's spatial mass matrix ``M`` about S's origin, ``f = J^-T M J^-1 l̈`` (the rate
    terms neglected: at park speeds they are a few per cent), so
    ``|f_i| <= |f_static,i| + ||J^-T M J^-1||_∞ max_j |l̈_j|``; the motor further accelerates its
    own reflected rotor and the leg's moving mass, ``(m_refl + m_leg) |l̈_i|``. Over ``poses``
    (default :func:`envelope_poses`, where a park can start) the bound is

        a = (force_limit_N - max |f_static|) / (max ||J^-T M J^-1||_∞ + m_refl + m_leg)

    and 0 when gravity alone needs ``force_limit_N`` somewhere (the caller refuses that).
    """
    from hil.platform.kinematics import rotation_matrix

    poses = envelope_poses(cfg) if poses is None else np.atleast_2d(np.asarray(poses, dtype=float))
    m = payload.mass_kg
    f_static, k_inertia = 0.0, 0.0
    for pose in poses:
        R = rotation_matrix(*pose[3:])
        o = pose[:3] - [0.0, 0.0, cfg.neutral_height_m]
        p = cfg.platform_joints_m @ R.T
        v = o + p - cfg.base_joints_m
        u = v / np.linalg.norm(v, axis=1)[:, None]
        J_inv = np.linalg.inv(np.hstack([u, np.cross(p, u)]))
        cx = _skew(R @ payload.com_m)
        M = np.block([[m * np.eye(3), -m * cx], [m * cx, R @ payload.inertia_kgm2 @ R.T - m * cx @ cx]])
        k_inertia = max(k_inertia, float(np.max(np.abs(J_inv.T @ M @ J_inv).sum(axis=1))))
        f_static = max(f_static, float(np.max(np.abs(static_leg_forces(cfg, payload, pose)))))
    head = force_limit_N - f_static
    return max(head, 0.0) / (k_inertia + actuator.reflected_mass_kg + actuator.leg_moving_mass_kg)
