"""Stewart-platform kinematics: pose <-> leg lengths, leg Jacobian, motion at the driver's head.

Frames and signs (``docs/conventions.md``; Augusto & Loureiro 2009, §2.3):

- **Base frame = inertial frame I**: origin at the centre of the base joint plane, x forward,
  y right, z down.
- **Platform frame S**: origin at the centre of the platform joint plane. At neutral S is
  parallel to I and its origin is at ``(0, 0, -neutral_height_m)`` in I (above the base).
- **Pose** ``(x, y, z, roll, pitch, yaw)`` (order :data:`hil.cueing.base.DOF_NAMES`): the
  displacement of S's origin from its neutral position, in I axes, m (z down, so heave *up* is
  ``z < 0``), and the Euler angles (φ, θ, ψ) of S relative to I, rad. As in the thesis (eq. 2.15),
  ``L = Rx(φ) Ry(θ) Rz(ψ)`` maps I vectors into S coordinates; the S -> I rotation returned by
  :func:`rotation_matrix` is ``L.T``.
- **Joints**: base joint i at ``r_b (cos α_i, sin α_i, 0)`` in I; platform joint i at
  ``r_p (cos β_i, sin β_i, 0)`` in S (angles from +x towards +y, i.e. clockwise seen from above).
  Leg i joins base joint i to platform joint i; its length is
  ``l_i = |o + R p_i - b_i|`` with ``o = (x, y, z - neutral_height_m)``.
- **Driver frame D**: parallel to S, origin at ``(0, 0, -head_height_m)`` in S coordinates
  (above the platform joint plane).
- **Specific force** ``f = a - g`` with ``g_I = (0, 0, +g)``: at rest ``f = (0, 0, -g)``; a
  static pitch θ gives ``f_x = +g sin θ``, a static roll φ gives ``f_y = -g cos θ sin φ``
  (thesis eq. 2.28).
- **Body angular velocity** ``ω = E(φ, θ) η̇`` with ``η = (φ, θ, ψ)`` (thesis eq. 2.20–2.22)::

      E = [[1,      0,       -sin θ       ],
           [0,  cos φ,  sin φ cos θ],
           [0, -sin φ,  cos φ cos θ]]

The same geometry file (``configs/platform/moog_6dof2000e.toml``) feeds these functions and the
platform FMU's parameters (:meth:`PlatformConfig.fmu_parameters`). Everything here is a pure
function except :func:`load_platform`, which reads that file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from hil import REPO_ROOT
from hil.config import check_range, load_toml
from hil.constants import G_MPS2
from hil.errors import ConfigError, KinematicsError

if TYPE_CHECKING:
    from hil.platform.dynamics import ActuatorConfig, PayloadConfig

#: The default platform file (Moog 6DOF2000E-class hexapod).
DEFAULT_PLATFORM = REPO_ROOT / "configs" / "platform" / "moog_6dof2000e.toml"

_DOF = ("x", "y", "z", "roll", "pitch", "yaw")


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PlatformConfig:
    """Geometry, leg limits and DOF envelope of a six-leg Stewart platform (SI units).

    Attributes
    ----------
    base_joints_m, platform_joints_m : ndarray (6, 3)
        Base joints in I, platform joints in S, m.
    base_radius_m, platform_radius_m : float
        Joint circle radii, m.
    base_joint_angles_rad, platform_joint_angles_rad : ndarray (6,)
        Joint angles about the vertical axis from +x towards +y, rad.
    neutral_height_m : float
        Platform joint plane above the base joint plane at neutral, m.
    head_height_m : float
        Driver's head above the platform joint plane centre, m.
    len_min_m, len_max_m : float
        Leg length stroke, m.
    vel_max_mps, acc_max_mps2 : float
        Leg velocity and acceleration limits, m/s and m/s^2.
    servo_bandwidth_hz, servo_damping : float
        Leg servo natural frequency (Hz) and damping ratio.
    pos_min, pos_max : ndarray (6,)
        Single-DOF excursion envelope (x, y, z in m; roll, pitch, yaw in rad).
    vel_max : ndarray (6,)
        DOF velocity limits, m/s and rad/s.
    acc_min, acc_max : ndarray (6,)
        DOF acceleration limits, m/s^2 and rad/s^2.
    neutral_leg_len_m : ndarray (6,)
        Leg lengths at the neutral pose, m.
    gravity_mps2 : float
        Gravity used for the head's specific force, m/s^2.
    source : str
        File the configuration came from (for messages).
    model : {"kinematic", "rigid_body"}
        The platform FMU's model (its ``model`` parameter, :data:`hil.platform.dynamics.MODELS`).
    payload : PayloadConfig or None
        The moving body (``[payload]`` of the file, or the payload file given to
        :func:`load_platform`); None when the file has no ``[payload]``.
    actuator : ActuatorConfig or None
        The electric cylinders and their drives (``[actuator]``); None when the file has none.
    """

    base_joints_m: np.ndarray
    platform_joints_m: np.ndarray
    base_radius_m: float
    platform_radius_m: float
    base_joint_angles_rad: np.ndarray
    platform_joint_angles_rad: np.ndarray
    neutral_height_m: float
    head_height_m: float
    len_min_m: float
    len_max_m: float
    vel_max_mps: float
    acc_max_mps2: float
    servo_bandwidth_hz: float
    servo_damping: float
    pos_min: np.ndarray
    pos_max: np.ndarray
    vel_max: np.ndarray
    acc_min: np.ndarray
    acc_max: np.ndarray
    neutral_leg_len_m: np.ndarray
    gravity_mps2: float = G_MPS2
    source: str = "<memory>"
    model: str = "kinematic"
    payload: PayloadConfig | None = None
    actuator: ActuatorConfig | None = None

    @property
    def stroke_m(self) -> float:
        """Leg stroke ``len_max_m - len_min_m``, m."""
        return self.len_max_m - self.len_min_m

    def fmu_parameters(self) -> dict[str, float]:
        """The platform FMU's parameter names -> values (SI), from this configuration.

        Returns
        -------
        dict
            ``base_radius_m``, ``platform_radius_m``, ``base_joint_angle_{1..6}_rad``,
            ``platform_joint_angle_{1..6}_rad``, ``neutral_height_m``, ``head_height_m``,
            ``leg_len_min_m``, ``leg_len_max_m``, ``leg_vel_max_mps``, ``leg_acc_max_mps2``,
            ``servo_bandwidth_hz``, ``servo_damping``, ``gravity_mps2``, ``model`` (0 kinematic,
            1 rigid_body) and, when the file has them, the ``payload_*`` and actuator parameters of
            the rigid-body model (:mod:`hil.platform.dynamics`).
        """
        from hil.platform.dynamics import MODELS

        p: dict[str, float] = {"base_radius_m": self.base_radius_m,
                               "platform_radius_m": self.platform_radius_m}
        for i, a in enumerate(self.base_joint_angles_rad, 1):
            p[f"base_joint_angle_{i}_rad"] = float(a)
        for i, a in enumerate(self.platform_joint_angles_rad, 1):
            p[f"platform_joint_angle_{i}_rad"] = float(a)
        p.update(neutral_height_m=self.neutral_height_m, head_height_m=self.head_height_m,
                 leg_len_min_m=self.len_min_m, leg_len_max_m=self.len_max_m,
                 leg_vel_max_mps=self.vel_max_mps, leg_acc_max_mps2=self.acc_max_mps2,
                 servo_bandwidth_hz=self.servo_bandwidth_hz, servo_damping=self.servo_damping,
                 gravity_mps2=self.gravity_mps2)
        if self.payload is not None:
            p.update(self.payload.fmu_parameters())
        if self.actuator is not None:
            p.update(self.actuator.fmu_parameters())
        out: dict[str, float] = {k: float(v) for k, v in p.items()}
        out["model"] = MODELS[self.model]
        return out

    def fmu_parameter_keys(self) -> dict[str, tuple[str | None, str]]:
        """Where each of :meth:`fmu_parameters` comes from: name -> (file, key), e.g.
        ``leg_vel_max_mps`` -> (this platform file, ``"legs.vel_max_mps"``); ``model`` is the bench
        config's ``platform.model`` (file None: the caller's config) and ``gravity_mps2`` the
        bench's constant (file None)."""
        from hil.platform.dynamics import ACTUATOR_KEYS

        f = self.source
        keys: dict[str, tuple[str | None, str]] = {"base_radius_m": (f, "geometry.base_radius_m"),
                                                   "platform_radius_m": (f, "geometry.platform_radius_m")}
        for i in range(6):
            keys[f"base_joint_angle_{i + 1}_rad"] = (f, f"geometry.base_joint_angles_deg[{i}]")
            keys[f"platform_joint_angle_{i + 1}_rad"] = (f, f"geometry.platform_joint_angles_deg[{i}]")
        keys.update({"neutral_height_m": (f, "geometry.neutral_height_m"),
                     "head_height_m": (f, "geometry.head_height_m"),
                     "leg_len_min_m": (f, "legs.len_min_m"), "leg_len_max_m": (f, "legs.len_max_m"),
                     "leg_vel_max_mps": (f, "legs.vel_max_mps"), "leg_acc_max_mps2": (f, "legs.acc_max_mps2"),
                     "servo_bandwidth_hz": (f, "legs.servo_bandwidth_hz"),
                     "servo_damping": (f, "legs.servo_damping"),
                     "gravity_mps2": (None, "the bench's gravity (hil.constants.G_MPS2)"),
                     "model": (None, "platform.model")})
        if self.payload is not None:
            pf = self.payload.source
            keys.update({"payload_mass_kg": (pf, "payload.mass_kg")})
            for i, a in enumerate("xyz"):
                keys[f"payload_com_{a}_m"] = (pf, f"payload.com_m[{i}]")
            for a, b in ("xx", "yy", "zz", "xy", "xz", "yz"):
                i, j = "xyz".index(a), "xyz".index(b)
                keys[f"payload_inertia_{a}{b}_kgm2"] = (pf, f"payload.inertia_kgm2[{i}][{j}]")
        if self.actuator is not None:
            for k in ACTUATOR_KEYS:
                name = "motor_speed_max_radps" if k == "motor_speed_max_rpm" else k
                keys[name] = (f, f"actuator.{k}")
        return keys


# ---- loading --------------------------------------------------------------------------------

_SCHEMA = {
    "geometry": ("base_radius_m", "base_joint_angles_deg", "platform_radius_m",
                 "platform_joint_angles_deg", "neutral_height_m", "head_height_m"),
    "legs": ("len_min_m", "len_max_m", "vel_max_mps", "acc_max_mps2", "servo_bandwidth_hz",
             "servo_damping"),
    "envelope": ("pos_min", "pos_max", "vel_max", "acc_min", "acc_max"),
}
#: Optional tables of the rigid-body model, read by :mod:`hil.platform.dynamics`.
_OPTIONAL = ("payload", "actuator")
_ARRAYS = {"base_joint_angles_deg", "platform_joint_angles_deg", "pos_min", "pos_max", "vel_max",
           "acc_min", "acc_max"}


def _read_tables(data: dict, file: str) -> dict[str, dict[str, object]]:
    from hil.config import near_miss

    known = (*_SCHEMA, *_OPTIONAL)
    for table in data:
        if table not in known:
            raise ConfigError(f"unknown table{near_miss(table, known)}; known tables: "
                              f"{', '.join(known)}", file=file, key=table)
    out: dict[str, dict[str, object]] = {}
    for table, keys in _SCHEMA.items():
        tab = data.get(table)
        if not isinstance(tab, dict):
            raise ConfigError("missing table" if tab is None else f"expected a table, found {tab!r}",
                              file=file, key=table)
        for k in tab:
            if k not in keys:
                raise ConfigError(f"unknown key{near_miss(k, keys)}; known keys: {', '.join(keys)}",
                                  file=file, key=f"{table}.{k}")
        vals: dict[str, object] = {}
        for k in keys:
            key = f"{table}.{k}"
            if k not in tab:
                raise ConfigError("missing key", file=file, key=key)
            v = tab[k]
            if k in _ARRAYS:
                if not isinstance(v, list) or len(v) != 6:
                    found = f"{len(v)} values" if isinstance(v, list) else repr(v)
                    raise ConfigError(f"expected an array of 6 numbers, found {found}", file=file, key=key)
                vals[k] = np.array([_number(x, file, f"{key}[{i}]") for i, x in enumerate(v)])
            else:
                vals[k] = _number(v, file, key)
        out[table] = vals
    return out


#: Largest magnitude of any number in a platform file: no length (m), speed (m/s, deg/s),
#: acceleration (m/s^2, deg/s^2), angle (deg) or bandwidth (Hz) of a motion platform comes near it;
#: a larger value is a typo or a hostile file, not a platform.
_MAX_MAGNITUDE = 1e6


def _number(v: object, file: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"expected a finite number, found {v!r}", file=file, key=key)
    if not abs(v) <= _MAX_MAGNITUDE:        # NaN and inf too; a huge integer is never converted
        raise ConfigError(f"expected a finite number of magnitude <= {_MAX_MAGNITUDE:g}, found {v!r}",
                          file=file, key=key)
    return float(v)


def _check(file: str, key: str, value: float, lo=None, hi=None, *, lo_open=False, unit="") -> None:
    try:
        check_range(key.rsplit(".", 1)[-1], value, lo, hi, lo_open=lo_open, unit=unit)
    except ValueError as exc:
        raise ConfigError(str(exc).split(": ", 1)[1], file=file, key=key) from None


def load_platform(path: str | Path | None = None, *, model: str = "kinematic",
                  payload: str | Path | None = None) -> PlatformConfig:
    """Read a platform file (default :data:`DEFAULT_PLATFORM`) into a :class:`PlatformConfig`.

    Angles in the file are in degrees; the result is SI (m, rad). The optional ``[payload]`` and
    ``[actuator]`` tables (the rigid-body model's data, :mod:`hil.platform.dynamics`) are read when
    present; ``payload`` names a payload file whose ``[payload]`` replaces the platform file's.
    ``model`` is the bench's ``[platform] model``: ``"rigid_body"`` needs both tables and a
    payload the actuators can hold at neutral within their continuous force.

    Raises
    ------
    ConfigError
        Naming the file and the key for a missing/unknown key, a wrong count of angles, a
        non-positive radius or limit, ``len_min_m >= len_max_m``, an envelope that excludes
        neutral, or a geometry whose neutral legs lie outside the stroke or are singular; a bad
        payload (mass <= 0, inertia not symmetric or not positive definite), a bad actuator
        value, or (``model = "rigid_body"``) a payload the actuators cannot hold at neutral.
    """
    from hil.platform import dynamics

    path = Path(path) if path is not None else DEFAULT_PLATFORM
    file = str(path)
    if model not in dynamics.MODELS:
        raise ConfigError(f"expected one of {', '.join(map(repr, dynamics.MODELS))}, found {model!r}",
                          key="platform.model")
    data = load_toml(path)
    t = _read_tables(data, file)
    g, legs, env = t["geometry"], t["legs"], t["envelope"]
    for k in ("base_radius_m", "platform_radius_m", "neutral_height_m"):   # a simulator, not a crane
        _check(file, f"geometry.{k}", g[k], 0.0, 20.0, lo_open=True, unit="m")
    # the driver's head above the platform joint plane: a seated head is 0.5-1.5 m above its floor
    _check(file, "geometry.head_height_m", g["head_height_m"], 0.0, 3.0, unit="m")
    for k, unit in (("len_min_m", "m"), ("vel_max_mps", "m/s"), ("acc_max_mps2", "m/s^2"),
                    ("servo_bandwidth_hz", "Hz"), ("servo_damping", "")):
        _check(file, f"legs.{k}", legs[k], 0.0, lo_open=True, unit=unit)
    if legs["len_max_m"] <= legs["len_min_m"]:
        raise ConfigError(f"expected len_max_m > len_min_m = {legs['len_min_m']} m, found "
                          f"{legs['len_max_m']} m", file=file, key="legs.len_max_m")
    for i, dof in enumerate(_DOF):
        lo, hi = env["pos_min"][i], env["pos_max"][i]
        if not lo <= 0.0 <= hi or lo == hi:
            raise ConfigError(f"{dof}: expected pos_min <= 0 <= pos_max with pos_min < pos_max, found "
                              f"[{lo}, {hi}]", file=file, key=f"envelope.pos_min[{i}]")
        # a platform moves less than its legs are long, and its Euler angles stay short of the
        # pitch singularity (roll and pitch below 90 deg, yaw within a half turn)
        reach, unit = ((legs["len_max_m"], "m") if i < 3 else (180.0 if i == 5 else 89.0, "deg"))
        for key, v in (("pos_min", lo), ("pos_max", hi)):
            if abs(v) > reach:
                raise ConfigError(f"{dof}: expected |{key}| <= {reach:g} {unit}"
                                  f"{' (the longest leg)' if i < 3 else ''}, found {v:g} {unit}", file=file,
                                  key=f"envelope.{key}[{i}]")
        if env["vel_max"][i] <= 0:
            raise ConfigError(f"{dof}: expected > 0, found {env['vel_max'][i]}", file=file,
                              key=f"envelope.vel_max[{i}]")
        if not env["acc_min"][i] < 0.0 < env["acc_max"][i]:
            raise ConfigError(f"{dof}: expected acc_min < 0 < acc_max, found "
                              f"[{env['acc_min'][i]}, {env['acc_max'][i]}]", file=file,
                              key=f"envelope.acc_min[{i}]")
    pay = dynamics.read_payload(data["payload"], file) if "payload" in data else None
    if payload is not None:
        pfile = str(payload)
        pdata = load_toml(payload)
        for table in pdata:
            if table != "payload":
                raise ConfigError("unknown table; a payload file has only [payload]", file=pfile, key=table)
        pay = dynamics.read_payload(pdata.get("payload"), pfile)
    act = dynamics.read_actuator(data["actuator"], file) if "actuator" in data else None
    rot = np.array([1.0, 1.0, 1.0, math.pi / 180, math.pi / 180, math.pi / 180])
    alpha = np.radians(g["base_joint_angles_deg"])
    beta = np.radians(g["platform_joint_angles_deg"])
    base = g["base_radius_m"] * np.column_stack([np.cos(alpha), np.sin(alpha), np.zeros(6)])
    plat = g["platform_radius_m"] * np.column_stack([np.cos(beta), np.sin(beta), np.zeros(6)])
    neutral = np.linalg.norm(plat + [0.0, 0.0, -g["neutral_height_m"]] - base, axis=1)
    for i, ln in enumerate(neutral, 1):
        if not legs["len_min_m"] <= ln <= legs["len_max_m"]:
            raise ConfigError(f"geometry cannot reach neutral: leg {i} is {ln:.6f} m at neutral, outside "
                              f"the stroke [len_min_m, len_max_m] = [{legs['len_min_m']}, "
                              f"{legs['len_max_m']}] m", file=file, key="geometry")
    cfg = PlatformConfig(
        base_joints_m=_frozen(base), platform_joints_m=_frozen(plat),
        base_radius_m=g["base_radius_m"], platform_radius_m=g["platform_radius_m"],
        base_joint_angles_rad=_frozen(alpha), platform_joint_angles_rad=_frozen(beta),
        neutral_height_m=g["neutral_height_m"], head_height_m=g["head_height_m"],
        len_min_m=legs["len_min_m"], len_max_m=legs["len_max_m"], vel_max_mps=legs["vel_max_mps"],
        acc_max_mps2=legs["acc_max_mps2"], servo_bandwidth_hz=legs["servo_bandwidth_hz"],
        servo_damping=legs["servo_damping"],
        pos_min=_frozen(env["pos_min"] * rot), pos_max=_frozen(env["pos_max"] * rot),
        vel_max=_frozen(env["vel_max"] * rot), acc_min=_frozen(env["acc_min"] * rot),
        acc_max=_frozen(env["acc_max"] * rot), neutral_leg_len_m=_frozen(neutral), source=file,
        model=model, payload=pay, actuator=act)
    cond = np.linalg.cond(leg_jacobian(cfg, np.zeros(6)))
    if not cond < 1e8:
        raise ConfigError(f"geometry is singular at neutral (leg Jacobian condition number {cond:.3g}); "
                          "check the joint angles", file=file, key="geometry")
    if model == "rigid_body":
        for table, value in (("payload", pay), ("actuator", act)):
            if value is None:
                raise ConfigError(f'missing table: [platform] model = "rigid_body" needs [{table}]', file=file,
                                  key=table)
        dynamics.check_holds(cfg, pay, act)
    return cfg


# ---- rotations ------------------------------------------------------------------------------

def rotation_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """S -> I rotation ``R = L.T`` with ``L = Rx(φ) Ry(θ) Rz(ψ)`` (thesis eq. 2.15–2.18).

    Parameters
    ----------
    roll, pitch, yaw : float or ndarray (n,)
        Euler angles, rad.

    Returns
    -------
    ndarray (3, 3) or (n, 3, 3)
        ``R @ v_S`` is the S vector ``v_S`` in I coordinates.
    """
    return np.swapaxes(_L(np.asarray(roll, float), np.asarray(pitch, float), np.asarray(yaw, float)), -1, -2)


def _L(phi, th, psi) -> np.ndarray:
    """I -> S rotation L (thesis eq. 2.18), shape ``phi.shape + (3, 3)``."""
    if np.ndim(phi) == 0 and np.ndim(th) == 0 and np.ndim(psi) == 0:   # fast path: one pose
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        cp, sp = math.cos(psi), math.sin(psi)
        return np.array([[ct * cp, ct * sp, -st],
                         [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
                         [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct]])
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    return np.stack([
        np.stack([ct * cp, ct * sp, -st], -1),
        np.stack([sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct], -1),
        np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct], -1),
    ], -2)


def euler_rate_matrix(roll, pitch) -> np.ndarray:
    """``E`` with body angular velocity ``ω_S = E η̇`` (thesis eq. 2.20–2.22).

    Parameters
    ----------
    roll, pitch : float or ndarray (n,)
        rad.

    Returns
    -------
    ndarray (3, 3) or (n, 3, 3)
    """
    if np.ndim(roll) == 0 and np.ndim(pitch) == 0:                      # fast path: one pose
        cf, sf, ct, st = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])
    phi, th = np.asarray(roll, float), np.asarray(pitch, float)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    z, o = np.zeros_like(phi), np.ones_like(phi)
    return np.stack([np.stack([o, z, -st], -1),
                     np.stack([z, cf, sf * ct], -1),
                     np.stack([z, -sf, cf * ct], -1)], -2)


def euler_rate_matrix_dot_times_rate(eta, eta_dot) -> np.ndarray:
    """``Ė η̇`` (the part of ω̇ not proportional to η̈), shape ``(..., 3)``."""
    phi, th = eta[..., 0], eta[..., 1]
    dphi, dth, dpsi = eta_dot[..., 0], eta_dot[..., 1], eta_dot[..., 2]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    return np.stack([-ct * dth * dpsi,
                     -sf * dphi * dth + (cf * ct * dphi - sf * st * dth) * dpsi,
                     -cf * dphi * dth - (sf * ct * dphi + cf * st * dth) * dpsi], -1)


# ---- inverse kinematics and Jacobian ----------------------------------------------------------

def _pose_array(pose, name: str = "pose") -> np.ndarray:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1:] != (6,):
        raise KinematicsError(f"{name}: expected shape (6,) or (n, 6), found {p.shape}")
    return p


def inverse_kinematics(cfg: PlatformConfig, pose) -> np.ndarray:
    """Leg lengths for a pose (no limit check).

    Parameters
    ----------
    cfg : PlatformConfig
    pose : array_like (6,) or (..., 6)
        (x, y, z, roll, pitch, yaw), m and rad, relative to neutral.

    Returns
    -------
    ndarray (6,) or (..., 6)
        Leg lengths, m (:func:`leg_lengths_into`, compiled: one pose costs ~2 µs, 13 poses ~2 µs;
        the loop's cueing calls it every period).
    """
    p = _pose_array(pose)
    flat = p.reshape(-1, 6)
    if not (flat.flags.c_contiguous and flat.flags.writeable):
        flat = np.array(flat, dtype=float, order="C")      # one argument type for the compiled code
    out = np.empty(flat.shape)
    leg_lengths_into(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, flat, out)
    return out.reshape(p.shape)


@njit(cache=True, nogil=True)
def leg_lengths_into(platform_joints: np.ndarray, base_joints: np.ndarray, neutral_height_m: float,
                      poses: np.ndarray, out: np.ndarray) -> None:
    """``out[n, i] = |o + R p_i - b_i|`` for the poses ``poses`` (n, 6): ``R = L.T`` with
    ``L = Rx(φ) Ry(θ) Rz(ψ)`` (as :func:`rotation_matrix`), ``o = (x, y, z - neutral_height_m)``,
    ``p_i`` the platform joints (6, 3) in S, ``b_i`` the base joints (6, 3) in I. The one
    implementation of the leg lengths (numba, ``cache=True``: loaded from the on-disk cache next
    to this file after the first run)."""
    for n in range(poses.shape[0]):
        cf, sf = math.cos(poses[n, 3]), math.sin(poses[n, 3])
        ct, st = math.cos(poses[n, 4]), math.sin(poses[n, 4])
        cp, sp = math.cos(poses[n, 5]), math.sin(poses[n, 5])
        r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
        r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
        r20, r21, r22 = -st, sf * ct, cf * ct
        ox, oy, oz = poses[n, 0], poses[n, 1], poses[n, 2] - neutral_height_m
        for i in range(6):
            x, y, z = platform_joints[i, 0], platform_joints[i, 1], platform_joints[i, 2]
            vx = r00 * x + r01 * y + r02 * z + ox - base_joints[i, 0]
            vy = r10 * x + r11 * y + r12 * z + oy - base_joints[i, 1]
            vz = r20 * x + r21 * y + r22 * z + oz - base_joints[i, 2]
            out[n, i] = math.sqrt(vx * vx + vy * vy + vz * vz)


def inverse_kinematics_checked(cfg: PlatformConfig, pose) -> np.ndarray:
    """As :func:`inverse_kinematics` for one pose, but raise if a leg leaves the stroke.

    Raises
    ------
    KinematicsError
        Naming the pose, the first leg outside ``[len_min_m, len_max_m]``, its length and the
        limit it passes (or a non-finite pose).
    """
    p = _pose_array(pose)
    if p.shape != (6,):
        raise KinematicsError(f"pose: expected shape (6,), found {p.shape}")
    if not np.all(np.isfinite(p)):
        raise KinematicsError(f"pose is not finite: {p.tolist()}")
    legs = inverse_kinematics(cfg, p)
    for i, ln in enumerate(legs, 1):
        if ln < cfg.len_min_m:
            raise KinematicsError(f"pose {_fmt(p)} is outside the stroke: leg {i} would be {ln:.6f} m "
                                  f"< len_min_m {cfg.len_min_m} m")
        if ln > cfg.len_max_m:
            raise KinematicsError(f"pose {_fmt(p)} is outside the stroke: leg {i} would be {ln:.6f} m "
                                  f"> len_max_m {cfg.len_max_m} m")
    return legs


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{n}={v:.6g}" for n, v in zip(_DOF, p)) + ")"


def in_workspace(cfg: PlatformConfig, pose) -> bool:
    """True when the pose is finite and every leg is within ``[len_min_m, len_max_m]``."""
    p = _pose_array(pose)
    if not np.all(np.isfinite(p)):
        return False
    legs = inverse_kinematics(cfg, p)
    return bool(np.all((legs >= cfg.len_min_m) & (legs <= cfg.len_max_m)))


def leg_jacobian(cfg: PlatformConfig, pose) -> np.ndarray:
    """``J = d legs / d pose`` (analytic), pose order (x, y, z, φ, θ, ψ).

    Row i is ``[u_i, (p_i × Rᵀu_i)ᵀ E(φ, θ)]`` with ``u_i`` the unit vector of leg i in I,
    ``p_i`` the platform joint in S; ``J @ pose_rate`` gives the leg velocities for Euler-angle
    rates. Used for forward kinematics, pose rates and linearised leg constraints.

    Parameters
    ----------
    pose : array_like (6,) or (n, 6)

    Returns
    -------
    ndarray (6, 6) or (n, 6, 6)
        m/m and m/rad (:func:`leg_jacobian_into`, compiled, for one pose and for many).
    """
    p = _pose_array(pose)
    flat = p.reshape(-1, 6)
    if not (flat.flags.c_contiguous and flat.flags.writeable):
        flat = np.array(flat, dtype=float, order="C")      # one argument type for the compiled code
    out = np.empty((flat.shape[0], 6, 6))
    leg_jacobian_into(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, flat, out)
    return out.reshape(p.shape[:-1] + (6, 6))


@njit(cache=True, nogil=True)
def leg_jacobian_into(platform_joints: np.ndarray, base_joints: np.ndarray, neutral_height_m: float,
                       poses: np.ndarray, out: np.ndarray) -> None:
    """``out[n]`` = the leg Jacobian (6, 6) at ``poses[n]`` (:func:`leg_jacobian`): with
    ``L = Rx(φ) Ry(θ) Rz(ψ)`` (:func:`rotation_matrix` is ``L.T``), the leg vector
    ``v_i = L.T p_i + o - b_i`` (``o = (x, y, z - neutral_height_m)``), ``u_i = v_i / |v_i|``, row i
    is ``[u_i, (p_i × L u_i)ᵀ E(φ, θ)]`` (:func:`euler_rate_matrix`). The one implementation of the
    Jacobian (numba, ``cache=True``, as :func:`leg_lengths_into`)."""
    for n in range(poses.shape[0]):
        cf, sf = math.cos(poses[n, 3]), math.sin(poses[n, 3])
        ct, st = math.cos(poses[n, 4]), math.sin(poses[n, 4])
        cp, sp = math.cos(poses[n, 5]), math.sin(poses[n, 5])
        l00, l01, l02 = ct * cp, ct * sp, -st
        l10, l11, l12 = sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct
        l20, l21, l22 = cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct
        ox, oy, oz = poses[n, 0], poses[n, 1], poses[n, 2] - neutral_height_m
        for i in range(6):
            x, y, z = platform_joints[i, 0], platform_joints[i, 1], platform_joints[i, 2]
            vx = x * l00 + y * l10 + z * l20 + (ox - base_joints[i, 0])
            vy = x * l01 + y * l11 + z * l21 + (oy - base_joints[i, 1])
            vz = x * l02 + y * l12 + z * l22 + (oz - base_joints[i, 2])
            norm = math.sqrt(vx * vx + vy * vy + vz * vz)
            ux, uy, uz = vx / norm, vy / norm, vz / norm
            wx = l00 * ux + l01 * uy + l02 * uz                # L u_i = Rᵀ u_i, in S
            wy = l10 * ux + l11 * uy + l12 * uz
            wz = l20 * ux + l21 * uy + l22 * uz
            c0, c1, c2 = y * wz - z * wy, z * wx - x * wz, x * wy - y * wx
            out[n, i, 0], out[n, i, 1], out[n, i, 2] = ux, uy, uz
            out[n, i, 3] = c0
            out[n, i, 4] = c1 * cf - c2 * sf
            out[n, i, 5] = -c0 * st + c1 * (sf * ct) + c2 * (cf * ct)


@njit(cache=True, nogil=True)
def leg_jacobian_inverse_into(platform_joints: np.ndarray, base_joints: np.ndarray, neutral_height_m: float,
                              pose: np.ndarray, jac: np.ndarray, jac_inv: np.ndarray, jac_pose: np.ndarray) -> None:
    """The leg Jacobian at ``pose`` (6,) into ``jac`` (1, 6, 6) (:func:`leg_jacobian_into`), its
    inverse into ``jac_inv`` (6, 6), ``pose`` into ``jac_pose``: the Jacobian kept by a caller
    stepping :func:`newton_pose_into` along a moving platform."""
    for j in range(6):
        jac_pose[j] = pose[j]
    leg_jacobian_into(platform_joints, base_joints, neutral_height_m, jac_pose.reshape(1, 6), jac)
    jac_inv[:, :] = np.linalg.inv(jac[0])


@njit(cache=True, nogil=True)
def newton_pose_into(platform_joints: np.ndarray, base_joints: np.ndarray, neutral_height_m: float,
                     legs: np.ndarray, start: np.ndarray, jac_inv: np.ndarray, tol_m: float, max_iter: int,
                     scratch: np.ndarray, out: np.ndarray) -> bool:
    """Forward kinematics by Newton steps with a fixed inverse Jacobian: from ``start``,
    ``out = out - jac_inv @ (legs(out) - legs)`` (:func:`leg_lengths_into`) until every leg's
    residual is ``<= tol_m`` or after ``max_iter`` steps; True if it converged. ``jac_inv`` is the
    inverse of :func:`leg_jacobian` at a pose near ``start`` (each step shrinks the error by about
    the distance between the two, relatively). ``scratch`` (2, 6) holds the pose and its legs as
    the 1-pose arrays :func:`leg_lengths_into` takes; no allocation."""
    pose, lens = scratch[0:1], scratch[1:2]
    for j in range(6):
        out[j] = start[j]
    for _ in range(max_iter):
        for j in range(6):
            pose[0, j] = out[j]
        leg_lengths_into(platform_joints, base_joints, neutral_height_m, pose, lens)
        worst = 0.0
        for i in range(6):
            lens[0, i] -= legs[i]
            worst = max(worst, abs(lens[0, i]))
        if worst <= tol_m:
            return True
        for j in range(6):
            acc = 0.0
            for i in range(6):
                acc += jac_inv[j, i] * lens[0, i]
            out[j] -= acc
    return False


# ---- forward kinematics ---------------------------------------------------------------------

def forward_kinematics(cfg: PlatformConfig, legs, pose0=None, tol: float = 1e-12,
                       max_iter: int = 50, *, jacobian: bool = False):
    """Pose from six leg lengths by Newton–Raphson with the analytic Jacobian.

    Parameters
    ----------
    legs : array_like (6,)
        Leg lengths, m, each within ``[len_min_m, len_max_m]``.
    pose0 : array_like (6,), optional
        Start pose (default neutral); warm-start from the last pose when tracking.
    tol : float
        Convergence when every leg-length residual is ``<= tol`` m.
    max_iter : int
        Newton iterations before giving up.
    jacobian : bool
        Also return the leg Jacobian of the last Newton iterate, one Newton step from the returned
        pose (a step whose result met ``tol``: at most ~1e-4 in pose for ``tol`` = 1e-9, ~1e-5 for
        a warm start tracking a moving platform; ``J`` changes by about as much, relatively), or
        at the pose itself when ``pose0`` needed no step: for a caller that needs ``J`` near the
        pose too (leg velocities from pose rates) without one more evaluation.

    Returns
    -------
    ndarray (6,)
        Pose (x, y, z, roll, pitch, yaw), m and rad; ``(pose, J (6, 6))`` with ``jacobian``.

    Raises
    ------
    KinematicsError
        Legs not finite or outside the stroke, a singular Jacobian, or no convergence.
    """
    lg = np.asarray(legs, dtype=float)
    if lg.shape != (6,):
        raise KinematicsError(f"legs: expected shape (6,), found {lg.shape}")
    if not np.all(np.isfinite(lg)):
        raise KinematicsError(f"legs are not finite: {lg.tolist()}")
    if lg.min() < cfg.len_min_m or lg.max() > cfg.len_max_m:
        for i, ln in enumerate(lg, 1):
            if not cfg.len_min_m <= ln <= cfg.len_max_m:
                raise KinematicsError(f"leg {i} length {ln:.6f} m is outside the stroke "
                                      f"[{cfg.len_min_m}, {cfg.len_max_m}] m")
    p = np.zeros(6) if pose0 is None else np.array(pose0, dtype=float).reshape(6)
    jac = None
    for _ in range(max_iter + 1):
        r = inverse_kinematics(cfg, p) - lg
        if np.abs(r).max() <= tol:
            if not jacobian:
                return p
            return p, (leg_jacobian(cfg, p) if jac is None else jac)
        jac = leg_jacobian(cfg, p)
        try:
            dp = np.linalg.solve(jac, r)
        except np.linalg.LinAlgError:
            raise KinematicsError(f"forward kinematics: singular leg Jacobian at pose {_fmt(p)}") from None
        step = np.max(np.abs(dp))
        if step > 0.5:                      # keep far starts from jumping across a singularity
            dp *= 0.5 / step
        p = p - dp
    raise KinematicsError(f"forward kinematics did not converge in {max_iter} iterations for legs "
                          f"{lg.tolist()} (residual {np.max(np.abs(r)):.3g} m)")


# ---- motion at the driver's head -------------------------------------------------------------

def head_motion(cfg: PlatformConfig, pose, pose_rate, pose_accel,
                g_mps2: float = G_MPS2) -> tuple[np.ndarray, np.ndarray]:
    """Specific force and angular velocity at the driver's head, frame D, from a pose trajectory.

    ``ω = E η̇``, ``ω̇ = E η̈ + Ė η̇`` (S = D coordinates); head offset ``r = (0, 0, -head_height_m)``
    in S; head acceleration in S ``a = L a_o + ω̇ × r + ω × (ω × r)`` (``a_o`` the second
    derivative of the pose translation, I axes); ``f = a - L g_I`` with ``g_I = (0, 0, +g)``.
    At neutral and at rest ``f = (0, 0, -g)``; a static pitch θ gives ``f_x = g sin θ``.

    Parameters
    ----------
    pose, pose_rate, pose_accel : array_like (6,) or (n, 6)
        Pose (m, rad), its rate (m/s, Euler rates rad/s) and acceleration (m/s^2, rad/s^2).
    g_mps2 : float
        Gravity, m/s^2.

    Returns
    -------
    specific_force_D : ndarray (3,) or (n, 3)
        m/s^2, frame D.
    omega_D : ndarray (3,) or (n, 3)
        rad/s, frame D.
    """
    p, dp, ddp = (_pose_array(a, n) for a, n in ((pose, "pose"), (pose_rate, "pose_rate"),
                                                  (pose_accel, "pose_accel")))
    p, dp, ddp = np.broadcast_arrays(p, dp, ddp)
    L = _L(p[..., 3], p[..., 4], p[..., 5])
    E = euler_rate_matrix(p[..., 3], p[..., 4])
    w = np.einsum("...ij,...j->...i", E, dp[..., 3:])
    wdot = np.einsum("...ij,...j->...i", E, ddp[..., 3:]) + euler_rate_matrix_dot_times_rate(p[..., 3:], dp[..., 3:])
    # ω̇ × r + ω × (ω × r) with r = (0, 0, -h), written out: h (-ω̇_y - ω_x ω_z, ω̇_x - ω_y ω_z, ω_x² + ω_y²)
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    lever = np.empty(w.shape)
    lever[..., 0] = -wdot[..., 1] - wx * wz
    lever[..., 1] = wdot[..., 0] - wy * wz
    lever[..., 2] = wx * wx + wy * wy
    acc = np.einsum("...ij,...j->...i", L, ddp[..., :3]) + cfg.head_height_m * lever
    g_S = g_mps2 * L[..., :, 2]
    return acc - g_S, w
