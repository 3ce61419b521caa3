"""Offline evaluation of a cueing algorithm, and the motion-cueing metrics (``docs/metrics.md``).

Data flow of :func:`evaluate`::

    Manoeuvre ──► CueingAlgorithm.step (at its dt_s; preview = true future motion)
                      │ PlatformSetpoint (pose, rate, accel)
                      ▼
                ideal kinematic platform: follows the setpoints exactly; head motion from
                hil.platform.kinematics.head_motion(cfg, pose, rate, accel), legs from inverse_kinematics
                      │ platform f, ω at the head            vehicle f, ω at the head
                      ▼                                            ▼
                 perception (nonlinear, dead zones)          perception
                      └────────────► compute_metrics ◄───────────┘

Time alignment: the setpoint returned by step ``k`` is for the end of that period, so it is the
platform's state at sample ``k + 1``; sample 0 is the neutral pose at rest. An algorithm that
tracked perfectly would therefore show a delay of one period.

Metric definitions (all plain JSON-able values; ``None`` where undefined):

* per felt channel (``felt_f_x … felt_omega_z``): ``rms_error``; ``nrms_error`` = RMS error /
  RMS of the vehicle's felt signal, ``None`` when that RMS is negligible (below 5 % of the
  channel's perception threshold: nothing is felt in the vehicle, so no ratio exists);
  ``correlation`` (Pearson; 1.0 for two identical constant signals, ``None`` when one is
  constant and they differ); ``delay_s``, the lag in [−max_lag_s, max_lag_s] maximising the
  cross-correlation of the mean-removed signals, positive when the platform lags.
* ``mean_nrms_error``: mean of the defined per-channel ``nrms_error`` values (``None`` if none).
* ``false_cues``: sample counts over all channels of (a) ``above_threshold``: platform felt
  signal perceptible (|felt| > 10 % of threshold; felt signals are already past the dead zone,
  the margin ignores their slowly decaying tails) where the vehicle's is not; (b)
  ``opposite_sign``: both perceptible with opposite signs; (c) ``tilt_rate``: platform roll or
  pitch Euler rate above ``tilt_rate_threshold_radps`` (3 °/s) where the vehicle's angular rate
  about that axis is below it. ``per_channel`` holds (a) and (b) per channel.
* ``workspace_use``: peak fraction of each DOF position limit (on the side it moved to) and
  ``leg_stroke``: peak fraction of the stroke from the neutral length to the nearer end.
  ``velocity_use`` and ``acceleration_use`` the same for the DOF rate and acceleration limits.
* ``limit_violations``: samples with any DOF position, velocity, acceleration or leg length
  outside its limit by more than ``tol`` (1e-6 in SI units); ``limit_violations_by_kind``.
  In the offline :func:`evaluate` velocity and acceleration are checked twice: the algorithm's
  rates and accelerations, and the pose path's own first and second differences (mean velocity
  over a period, mean acceleration over two), so an algorithm whose pose jumps while it reports
  limited rates is caught (on the bench the platform FMU measures them).
* ``solve_ms``: p50/p99/max of ``PlatformSetpoint.solve_time_s`` in ms; ``status_counts``.

The headline **score** (``docs/metrics.md``) is computed on *linear* felt signals
(:func:`linear_felt_signals`: python-control transfer functions of the same vestibular tables,
no dead zones):

* ``score_channels``: per channel ``RMS(felt platform − felt vehicle) / max(RMS(felt vehicle),
  threshold)``; ``score``: their weighted mean (:data:`DEFAULT_SCORE_WEIGHTS`, or the
  ``score_weights`` argument);
* ``false_cue_s``: ``{"total": s, <channel>: s}``, seconds in which the platform's linear felt
  signal is above the channel's threshold while the vehicle's is not, plus seconds in which
  both are above threshold with opposite signs; ``total`` is the sum over the channels
  (channel-seconds). ``false_cue_s_by_kind`` splits them into ``above_threshold`` and
  ``opposite_sign`` per channel.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.signal import correlate

from hil.cueing.base import DOF_NAMES, CueingAlgorithm
from hil.config import is_finite_number, near_miss
from hil.config.bench import FELT_CHANNELS
from hil.errors import CueingError
from hil.scenario.manoeuvres import Manoeuvre
from hil.perception import VestibularParams, perceive

__all__ = ["CHANNELS", "DEFAULT_SCORE_WEIGHTS", "Evaluation", "evaluate", "felt_signals",
           "linear_felt_signals", "channel_metrics", "score_metrics", "compute_metrics", "actuator_metrics"]

#: Felt channel names, in the order of the columns [felt f (3), felt ω (3)].
CHANNELS = FELT_CHANNELS
NEGLIGIBLE_FRACTION = 0.05
PERCEPTIBLE_FRACTION = 0.1
#: Default weight of each felt channel in the score (equal: every channel counts the same; the
#: normalisation by max(vehicle RMS, threshold) already keeps unexcited channels from dominating).
DEFAULT_SCORE_WEIGHTS: dict[str, float] = {name: 1.0 for name in CHANNELS}


@dataclass
class Evaluation:
    """Everything :func:`evaluate` computed; arrays are sampled at the algorithm's ``dt_s``."""

    algorithm: str
    manoeuvre: str
    t_s: np.ndarray
    vehicle_f_mps2: np.ndarray          # (n, 3)
    vehicle_omega_radps: np.ndarray     # (n, 3)
    platform_f_mps2: np.ndarray         # (n, 3) at the driver's head, frame D
    platform_omega_radps: np.ndarray    # (n, 3)
    poses: np.ndarray                   # (n, 6) m, rad
    rates: np.ndarray                   # (n, 6)
    accels: np.ndarray                  # (n, 6)
    legs_m: np.ndarray                  # (n, 6)
    felt: dict[str, np.ndarray]         # vehicle_f, vehicle_omega, platform_f, platform_omega (n, 3)
    statuses: list[str] = field(default_factory=list)
    solve_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    metrics: dict[str, Any] = field(default_factory=dict)


def felt_signals(vehicle_f: np.ndarray, vehicle_omega: np.ndarray, platform_f: np.ndarray,
                 platform_omega: np.ndarray, dt_s: float,
                 params: VestibularParams = VestibularParams()) -> dict[str, np.ndarray]:
    """Felt signals of vehicle and platform through the nonlinear perception model.

    Returns a dict of (n, 3) arrays: ``vehicle_f``, ``vehicle_omega``, ``platform_f``,
    ``platform_omega`` (felt specific force as deviation from 1 g, m/s²; felt rate, rad/s).
    """
    vf, vw = perceive(vehicle_f, vehicle_omega, dt_s, params)
    pf, pw = perceive(platform_f, platform_omega, dt_s, params)
    return {"vehicle_f": vf, "vehicle_omega": vw, "platform_f": pf, "platform_omega": pw}


def _vestibular_transfer_functions(params: VestibularParams) -> list:
    """The six linear channels as python-control transfer functions, order of :data:`CHANNELS`.

    Otolith (Table 2.2): ``K(τa s+1) / ((τl s+1)(τs s+1))`` on the specific-force deviation from
    1 g; canal (Table 2.1): ``TL·TA·s² / ((TA s+1)(TL s+1)(TS s+1))`` on the angular velocity
    (Augusto & Loureiro, 2009, §2.4 and §2.6). Built from the tables here, independently of the
    state-space matrices of :mod:`hil.perception`.
    """
    import control

    s = control.tf("s")
    p = params
    oto = p.k * (p.tau_a_s * s + 1) / ((p.tau_l_s * s + 1) * (p.tau_s_s * s + 1))
    canals = [tl * p.ta_s * s ** 2 / ((p.ta_s * s + 1) * (tl * s + 1) * (p.ts_s * s + 1)) for tl in p.tl_s]
    return [oto, oto, oto, *canals]


def linear_felt_signals(vehicle_f: np.ndarray, vehicle_omega: np.ndarray, platform_f: np.ndarray,
                        platform_omega: np.ndarray, dt_s: float,
                        params: VestibularParams = VestibularParams()) -> dict[str, np.ndarray]:
    """Felt signals of vehicle and platform through the *linear* vestibular model (no dead zones).

    Each channel is a python-control transfer function (see :func:`_vestibular_transfer_functions`),
    discretised with a zero-order hold at ``dt_s`` and started at the steady state of the first
    sample (a signal constant from the start is felt constant: ``K·f_dev`` for the otoliths, 0 for
    the canals).

    Parameters
    ----------
    vehicle_f, platform_f : (n, 3) specific force at the head, m/s² (rest (0, 0, −g))
    vehicle_omega, platform_omega : (n, 3) angular velocity at the head, rad/s
    dt_s : sample period, s

    Returns
    -------
    dict of (n, 3) arrays ``vehicle_f``, ``vehicle_omega``, ``platform_f``, ``platform_omega``:
    felt specific force (deviation from 1 g), m/s², and felt angular velocity, rad/s.
    """
    import control

    rest = np.array([0.0, 0.0, -params.g_mps2])
    systems = [control.sample_system(control.tf2ss(tf), dt_s, method="zoh")
               for tf in _vestibular_transfer_functions(params)]
    out = {}
    for who, f, w in (("vehicle", vehicle_f, vehicle_omega), ("platform", platform_f, platform_omega)):
        u = np.hstack([np.asarray(f, float) - rest, np.asarray(w, float)])
        y = np.empty_like(u)
        for j, sysd in enumerate(systems):
            A, B = np.asarray(sysd.A), np.asarray(sysd.B)
            x0 = np.linalg.solve(np.eye(A.shape[0]) - A, B[:, 0] * u[0, j])
            resp = control.forced_response(sysd, U=u[:, j], X0=x0)
            y[:, j] = np.asarray(resp.outputs).reshape(-1)
        out[f"{who}_f"], out[f"{who}_omega"] = y[:, :3], y[:, 3:]
    return out


def score_metrics(veh_felt: np.ndarray, plat_felt: np.ndarray, dt_s: float,
                  thresholds: Sequence[float],
                  weights: Mapping[str, float] | None = None) -> dict[str, Any]:
    """The score and the false-cue seconds from linear felt signals (module docstring).

    Parameters
    ----------
    veh_felt, plat_felt : (n, 6) linear felt signals [f (3) m/s², ω (3) rad/s], order of :data:`CHANNELS`
    dt_s : sample period, s
    thresholds : 6 perception thresholds (m/s², rad/s), same order
    weights : channel -> weight (missing channels: weight 0; default :data:`DEFAULT_SCORE_WEIGHTS`)

    Returns
    -------
    dict with ``score``, ``score_channels``, ``score_weights``, ``false_cue_s``,
    ``false_cue_s_by_kind``.
    """
    weights = dict(DEFAULT_SCORE_WEIGHTS if weights is None else weights)
    unknown = [k for k in weights if k not in CHANNELS]
    if unknown:
        raise CueingError(f"score weights: unknown channel {unknown[0]!r}"
                          f"{near_miss(unknown[0], CHANNELS)}; channels: {', '.join(CHANNELS)}")
    for k, v in weights.items():
        if not (is_finite_number(v) and v >= 0):
            raise CueingError(f"score weights: {k}: expected a finite weight >= 0, found {v!r}")
    total_w = sum(float(weights.get(c, 0.0)) for c in CHANNELS)
    if not total_w > 0:
        raise CueingError(f"score weights: expected at least one weight > 0, found {weights}")
    per, fc, above_s, opp_s = {}, {}, {}, {}
    for j, name in enumerate(CHANNELS):
        v, p, th = veh_felt[:, j], plat_felt[:, j], float(thresholds[j])
        per[name] = _rms(p - v) / max(_rms(v), th)
        pv, pp = np.abs(v) > th, np.abs(p) > th
        above_s[name] = float(np.sum(pp & ~pv)) * dt_s
        opp_s[name] = float(np.sum(pp & pv & (np.sign(v) != np.sign(p)))) * dt_s
        fc[name] = above_s[name] + opp_s[name]
    score = sum(float(weights.get(c, 0.0)) * per[c] for c in CHANNELS) / total_w
    return {"score": float(score), "score_channels": per,
            "score_weights": {c: float(weights.get(c, 0.0)) for c in CHANNELS},
            "false_cue_s": {"total": float(sum(fc.values())), **fc},
            "false_cue_s_by_kind": {"above_threshold": above_s, "opposite_sign": opp_s}}


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def channel_metrics(vehicle: np.ndarray, platform: np.ndarray, dt_s: float, threshold: float,
                    max_lag_s: float = 1.0) -> dict[str, float | None]:
    """RMS error, normalised RMS error, correlation and delay of one felt channel (n,)."""
    v = np.asarray(vehicle, float)
    p = np.asarray(platform, float)
    err = _rms(p - v)
    v_rms = _rms(v)
    nrms = err / v_rms if v_rms > NEGLIGIBLE_FRACTION * threshold else None
    vc, pc = v - v.mean(), p - p.mean()
    sv, sp = float(np.sqrt(np.sum(vc * vc))), float(np.sqrt(np.sum(pc * pc)))
    scale = max(np.max(np.abs(v), initial=0.0), np.max(np.abs(p), initial=0.0), 1e-300)
    if sv > 1e-12 * scale * math.sqrt(len(v)) and sp > 1e-12 * scale * math.sqrt(len(p)):
        corr = float(np.clip(np.sum(vc * pc) / (sv * sp), -1.0, 1.0))
        max_lag = min(int(round(max_lag_s / dt_s)), len(v) - 1)
        xc = correlate(pc, vc, mode="full", method="fft")       # lag l at index l + n - 1
        mid = len(v) - 1
        window = xc[mid - max_lag: mid + max_lag + 1]
        delay = float((int(np.argmax(window)) - max_lag) * dt_s)
    else:
        same = np.array_equal(v, p)
        corr = 1.0 if same else None
        delay = 0.0 if same else None
    return {"rms_error": err, "nrms_error": nrms, "correlation": corr, "delay_s": delay}


def _peak_fraction(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Peak of x/hi where x > 0 and x/lo where x < 0, per column (lo < 0 < hi)."""
    pos = np.max(np.maximum(x, 0.0), axis=0) / hi
    neg = np.max(np.maximum(-x, 0.0), axis=0) / -lo
    return np.maximum(pos, neg)


def compute_metrics(t_s: np.ndarray, vehicle_f: np.ndarray, vehicle_omega: np.ndarray,
                    platform_f: np.ndarray, platform_omega: np.ndarray, poses: np.ndarray, *,
                    rates: np.ndarray | None = None, accels: np.ndarray | None = None,
                    platform_cfg: Any = None, legs_m: np.ndarray | None = None,
                    params: VestibularParams = VestibularParams(),
                    solve_time_s: Sequence[float] | None = None,
                    statuses: Sequence[str] | None = None,
                    felt: Mapping[str, np.ndarray] | None = None,
                    tilt_rate_threshold_radps: float = math.radians(3.0),
                    max_lag_s: float = 1.0, tol: float = 1e-6,
                    score_weights: Mapping[str, float] | None = None,
                    check_path: bool = False) -> dict[str, Any]:
    """The metrics of the module docstring from arrays (shared by :func:`evaluate` and the bench).

    Parameters
    ----------
    t_s : (n,) uniform time, s
    vehicle_f, platform_f : (n, 3) specific force at the head (vehicle frame E, platform frame D), m/s²
    vehicle_omega, platform_omega : (n, 3) angular velocity at the head, rad/s
    poses : (n, 6) platform pose, m and rad; ``rates``/``accels`` (n, 6) its derivatives
        (numerical derivatives of ``poses`` when omitted)
    platform_cfg : hil.platform.kinematics.PlatformConfig or None
        Limits for workspace use and violations (omitted: those metrics are skipped).
    legs_m : (n, 6) leg lengths (computed from ``poses`` by inverse kinematics when omitted)
    felt : precomputed :func:`felt_signals` output (else computed here); the nonlinear felt
        signals of the diagnostics. The score always uses :func:`linear_felt_signals` of the
        head motion given here.
    score_weights : channel -> weight of the score (default :data:`DEFAULT_SCORE_WEIGHTS`;
        the bench passes ``[metrics] score_weights`` of its config)
    check_path : also check the pose path's own differences against the rate and acceleration
        limits (:func:`evaluate`: the rates are the algorithm's claims; on the bench they are the
        platform's measured ones)
    """
    t = np.asarray(t_s, float)
    n = len(t)
    arrays = {"vehicle_f": vehicle_f, "vehicle_omega": vehicle_omega, "platform_f": platform_f,
              "platform_omega": platform_omega}
    for name, a in arrays.items():
        if np.shape(a) != (n, 3):
            raise CueingError(f"compute_metrics: {name} must have shape ({n}, 3), found {np.shape(a)}")
    poses = np.asarray(poses, float)
    if poses.shape != (n, 6):
        raise CueingError(f"compute_metrics: poses must have shape ({n}, 6), found {poses.shape}")
    if n < 2:
        raise CueingError(f"compute_metrics: expected at least 2 samples, found {n}")
    dt = float(t[1] - t[0])
    if felt is None:
        felt = felt_signals(vehicle_f, vehicle_omega, platform_f, platform_omega, dt, params)
    if rates is None:
        rates = np.gradient(poses, dt, axis=0)
    if accels is None:
        accels = np.gradient(rates, dt, axis=0)
    rates, accels = np.asarray(rates, float), np.asarray(accels, float)
    thresholds = list(params.thresholds_mps2) + list(params.thresholds_radps)
    veh = np.hstack([felt["vehicle_f"], felt["vehicle_omega"]])
    plat = np.hstack([felt["platform_f"], felt["platform_omega"]])
    metrics: dict[str, Any] = {"channels": {}}
    per_channel_fc = {}
    above = opposite = 0
    for j, name in enumerate(CHANNELS):
        metrics["channels"][name] = channel_metrics(veh[:, j], plat[:, j], dt, thresholds[j], max_lag_s)
        eps = PERCEPTIBLE_FRACTION * thresholds[j]
        pv, pp = np.abs(veh[:, j]) > eps, np.abs(plat[:, j]) > eps
        a = int(np.sum(pp & ~pv))
        o = int(np.sum(pp & pv & (np.sign(veh[:, j]) != np.sign(plat[:, j]))))
        per_channel_fc[name] = {"above_threshold": a, "opposite_sign": o}
        above, opposite = above + a, opposite + o
    defined = [c["nrms_error"] for c in metrics["channels"].values() if c["nrms_error"] is not None]
    metrics["mean_nrms_error"] = float(np.mean(defined)) if defined else None
    lin = linear_felt_signals(vehicle_f, vehicle_omega, platform_f, platform_omega, dt, params)
    metrics.update(score_metrics(np.hstack([lin["vehicle_f"], lin["vehicle_omega"]]),
                                 np.hstack([lin["platform_f"], lin["platform_omega"]]),
                                 dt, thresholds, score_weights))
    vw = np.asarray(vehicle_omega, float)
    tilt = int(np.sum(np.any((np.abs(rates[:, 3:5]) > tilt_rate_threshold_radps)
                             & (np.abs(vw[:, 0:2]) <= tilt_rate_threshold_radps), axis=1)))
    metrics["false_cues"] = {"above_threshold": above, "opposite_sign": opposite, "tilt_rate": tilt,
                             "per_channel": per_channel_fc}
    if platform_cfg is not None:
        cfg = platform_cfg
        if legs_m is None:
            from hil.platform.kinematics import inverse_kinematics
            legs_m = inverse_kinematics(cfg, poses)
        legs = np.asarray(legs_m, float)
        pos_use = _peak_fraction(poses, cfg.pos_min, cfg.pos_max)
        vel_use = np.max(np.abs(rates), axis=0) / cfg.vel_max
        acc_use = _peak_fraction(accels, cfg.acc_min, cfg.acc_max)
        neutral = np.asarray(cfg.neutral_leg_len_m, float)
        stroke = np.where(legs >= neutral, (legs - neutral) / (cfg.len_max_m - neutral),
                          (neutral - legs) / (neutral - cfg.len_min_m))
        metrics["workspace_use"] = {**{d: float(u) for d, u in zip(DOF_NAMES, pos_use)},
                                    "leg_stroke": float(np.max(stroke))}
        metrics["velocity_use"] = {d: float(u) for d, u in zip(DOF_NAMES, vel_use)}
        metrics["acceleration_use"] = {d: float(u) for d, u in zip(DOF_NAMES, acc_use)}
        # The pose path itself must respect the rate limits too: its mean velocity over a sample
        # period (first difference) and its kernel-weighted mean acceleration over two periods
        # (second difference) lie within the limits whenever the true velocity and acceleration
        # do; a pose that jumps (a rate reported as limited while the pose moves faster) fails.
        path_vel = np.zeros_like(poses)
        path_acc = np.zeros_like(poses)
        if check_path:
            path_vel[1:] = np.diff(poses, axis=0) / dt
            path_acc[1:-1] = np.diff(poses, 2, axis=0) / (dt * dt)
        kinds = {
            "position": np.any((poses < cfg.pos_min - tol) | (poses > cfg.pos_max + tol), axis=1),
            "velocity": np.any((np.abs(rates) > cfg.vel_max + tol) | (np.abs(path_vel) > cfg.vel_max + tol), axis=1),
            "acceleration": np.any((accels < cfg.acc_min - tol) | (accels > cfg.acc_max + tol)
                                   | (path_acc < cfg.acc_min - tol) | (path_acc > cfg.acc_max + tol), axis=1),
            "leg_length": np.any((legs < cfg.len_min_m - tol) | (legs > cfg.len_max_m + tol), axis=1),
        }
        metrics["limit_violations"] = int(np.sum(np.any(np.stack(list(kinds.values())), axis=0)))
        metrics["limit_violations_by_kind"] = {k: int(np.sum(v)) for k, v in kinds.items()}
    if solve_time_s is not None and len(solve_time_s):
        ms = 1e3 * np.asarray(solve_time_s, float)
        metrics["solve_ms"] = {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
                               "max": float(np.max(ms))}
    if statuses is not None:
        metrics["status_counts"] = dict(Counter(statuses))
    return metrics


def actuator_metrics(t_s: np.ndarray, forces_N: np.ndarray, total_power_W: np.ndarray | None,
                     thermal_load: np.ndarray | None, saturated: np.ndarray | None,
                     force_limit_N: float | None) -> dict[str, Any]:
    """The ``actuators`` metrics of a run whose platform reports its drives (``docs/metrics.md``).

    Parameters
    ----------
    t_s : (n,) time of the samples, s (uniform where the drives' signals are given)
    forces_N : (n, 6) leg forces, N
    total_power_W : (n,) electrical power of the six drives, W (motoring positive); None: not
        reported (a remote platform's leg forces alone), its metrics None
    thermal_load : (n, 6) I²t load per drive (1 = the continuous rating), or None
    saturated : (n, 6) 1 where the drive was at its peak torque, or None
    force_limit_N : the peak leg force (:attr:`hil.platform.dynamics.ActuatorConfig.force_peak_N`),
        or None when the platform file has no ``[actuator]`` data (the force use is then None)

    Returns
    -------
    dict
        ``force_limit_N``; ``peak_force_N`` and ``peak_force_use`` (max |f_i| / limit) per leg
        (``leg1`` ... ``leg6``) and ``overall``; ``saturated_s``: samples with any leg saturated
        times the sample period; ``energy_J``: ``motoring`` = ∫ max(P, 0) dt, ``regenerating`` =
        ∫ max(−P, 0) dt (both ≥ 0) and ``net`` = motoring − regenerating = ∫ P dt, each by the
        trapezoid rule over the samples; ``peak_power_W``; ``peak_thermal_load`` per leg and
        ``overall`` (each None when its signal is not given).
    """
    t = np.asarray(t_s, float)
    f = np.abs(np.asarray(forces_N, float))
    n = len(t)
    given = [("forces_N", f, (n, 6))]
    p = heat = sat = None
    if total_power_W is not None:
        p = np.asarray(total_power_W, float)
        given.append(("total_power_W", p, (n,)))
    if thermal_load is not None:
        heat = np.asarray(thermal_load, float)
        given.append(("thermal_load", heat, (n, 6)))
    if saturated is not None:
        sat = np.asarray(saturated, float) > 0.5
        given.append(("saturated", sat, (n, 6)))
    for name, a, shape in given:
        if a.shape != shape:
            raise CueingError(f"actuator_metrics: {name} must have shape {shape}, found {a.shape}")
    if n < 2:
        raise CueingError(f"actuator_metrics: expected at least 2 samples, found {n}")
    dt = float(t[1] - t[0])
    legs = [f"leg{i}" for i in range(1, 7)]
    peak = f.max(axis=0)
    out: dict[str, Any] = {"force_limit_N": force_limit_N,
                           "peak_force_N": {**dict(zip(legs, peak.tolist())), "overall": float(peak.max())}}
    if force_limit_N is not None and force_limit_N > 0:
        use = peak / force_limit_N
        out["peak_force_use"] = {**dict(zip(legs, use.tolist())), "overall": float(use.max())}
    else:
        out["peak_force_use"] = None
    out["saturated_s"] = None if sat is None else float(np.count_nonzero(sat.any(axis=1)) * dt)

    def trapezoid(y: np.ndarray) -> float:
        return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))

    if p is None:
        out["energy_J"] = out["peak_power_W"] = None
    else:
        motoring, regenerating = trapezoid(np.maximum(p, 0.0)), trapezoid(np.maximum(-p, 0.0))
        out["energy_J"] = {"motoring": motoring, "regenerating": regenerating, "net": motoring - regenerating}
        out["peak_power_W"] = float(p.max())
    if heat is None:
        out["peak_thermal_load"] = None
    else:
        hp = heat.max(axis=0)
        out["peak_thermal_load"] = {**dict(zip(legs, hp.tolist())), "overall": float(hp.max())}
    return out


def evaluate(algorithm: CueingAlgorithm, manoeuvre: Manoeuvre, platform_cfg: Any,
             params: VestibularParams = VestibularParams(), *, preview_s: float | None = None,
             score_weights: Mapping[str, float] | None = None) -> Evaluation:
    """Run ``algorithm`` over ``manoeuvre`` on an ideal kinematic platform and compute metrics.

    Parameters
    ----------
    algorithm : CueingAlgorithm
        Reset first, then stepped once per ``algorithm.dt_s``; ``preview`` is the true future
        motion over ``preview_s`` (default: the algorithm's ``horizon_s`` if it has one, else 0).
    manoeuvre : Manoeuvre
        Sampled at ``algorithm.dt_s`` or an integer fraction of it (then decimated).
    platform_cfg : hil.platform.kinematics.PlatformConfig
    score_weights : channel -> weight of the score (see :func:`compute_metrics`)
    """
    from hil.platform.kinematics import head_motion, inverse_kinematics

    dt = float(algorithm.dt_s)
    dtm = manoeuvre.dt_s
    ratio = dt / dtm if dtm > 0 else float("nan")
    if not (math.isfinite(ratio) and ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
        raise CueingError(f"evaluate: manoeuvre {manoeuvre.name!r} step {dtm} s must be the cueing "
                          f"period {dt} s or an integer fraction of it")
    idx = np.arange(0, len(manoeuvre), int(round(ratio)))
    n = len(idx)
    t = idx * dtm
    motions = [manoeuvre.motion(int(k)) for k in idx]
    if preview_s is None:
        preview_s = float(getattr(algorithm, "horizon_s", 0.0))
    n_prev = int(math.ceil(preview_s / dt - 1e-9)) + 1 if preview_s > 0 else 0
    algorithm.reset()
    poses, rates, accels = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
    statuses, solve = [], np.zeros(max(n - 1, 0))
    for k in range(n - 1):
        preview = motions[k + 1: k + 1 + n_prev] if n_prev else None
        sp = algorithm.step(motions[k], preview)
        poses[k + 1], rates[k + 1], accels[k + 1] = sp.pose, sp.rate, sp.accel
        statuses.append(sp.status)
        solve[k] = sp.solve_time_s
    pf, pw = head_motion(platform_cfg, poses, rates, accels)
    legs = inverse_kinematics(platform_cfg, poses)
    vf, vw = manoeuvre.f_mps2[idx], manoeuvre.omega_radps[idx]
    felt = felt_signals(vf, vw, pf, pw, dt, params)
    metrics = compute_metrics(t, vf, vw, pf, pw, poses, rates=rates, accels=accels,
                              platform_cfg=platform_cfg, legs_m=legs, params=params,
                              solve_time_s=solve, statuses=statuses, felt=felt,
                              score_weights=score_weights, check_path=True)
    return Evaluation(getattr(algorithm, "name", type(algorithm).__name__), manoeuvre.name, t, vf, vw,
                      pf, pw, poses, rates, accels, legs, felt, statuses, solve, metrics)
