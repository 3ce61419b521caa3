"""Plant and reference models of the MPC cueing algorithm (pure functions returning matrices).

The plant (DESIGN.md §3.4, seed §2.4.3, §2.6) is the *linear* vestibular model of the driver on
the platform, extended by tilt-coordination and constraint-monitoring states::

    state  x = [ x_scc (9) | x_oto (6) | phi_t, theta_t (2) | p (3) | v (3) | phi, theta, psi (3) ]
    input  u = [ a_x, a_y, a_z (3) | w_roll_r, w_pitch_r, w_yaw (3) | w_roll_t, w_pitch_t (2) ]
    output y = [ felt angular rate (3) | felt specific force (3) ]

* ``x_scc``: one 3-state canal model per axis (seed eq. 2.38) driven by the rotation-cue rates
  (Euler rates = angular rates, eq. 2.35). The tilt-coordination rates are left out on purpose:
  they are hard-limited below the tilt-rate perception threshold (~3 deg/s), so the driver does
  not perceive them as rotation (seed §2.5, the dead zone of Fig. 2.7 the linear model lacks);
  including them would make the optimiser pay for a rotation nobody feels.
* ``x_oto``: one 2-state otolith model per axis (eq. 2.47) driven by the linearised specific force
  f = H [phi theta psi a]^T (eq. 2.50), i.e. f_x = a_x + g theta, f_y = a_y - g phi, f_z = a_z (the
  constant -g of f_z is dropped: references are deviations from f = (0, 0, -g)).
* ``phi_t, theta_t``: tilt-coordination angles, the integral of the tilt rates (the "three extra
  states" of seed §2.6.2 that make Euler-angle *rates* inputs are here the total angles below).
* ``p, v``: platform position and velocity (inertial axes), the integrals of ``a``.
* ``phi, theta, psi``: total platform Euler angles, the integral of rotation + tilt rates.

The reference model is the same vestibular model driven directly by the vehicle's angular velocity
and specific force (15 states, inputs ``[w (3) | f + (0, 0, g) (3)]``, same outputs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg

Matrices = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

# --- state layout -----------------------------------------------------------------------------
NX = 26
NU = 8
NY = 6
SCC = slice(0, 9)
OTO = slice(9, 15)
TILT = slice(15, 17)
POS = slice(17, 20)
VEL = slice(20, 23)
ANG = slice(23, 26)
U_ACC = slice(0, 3)
U_ROT = slice(3, 6)
U_TILT = slice(6, 8)
NX_REF = 15
NU_REF = 6


def total_rates(u: np.ndarray) -> np.ndarray:
    """Total Euler-angle rates (3,) in rad/s of an input vector ``u`` (8,) (rotation + tilt)."""
    w = np.array(u[U_ROT], dtype=float)
    w[:2] += u[U_TILT]
    return w


def rate_matrix() -> np.ndarray:
    """(3, 8) matrix T with T @ u = total Euler-angle rates (roll, pitch, yaw) in rad/s."""
    t = np.zeros((3, NU))
    t[:, U_ROT] = np.eye(3)
    t[0, 6] = t[1, 7] = 1.0
    return t


def _vestibular_blocks(canals: Sequence[Matrices], otoliths: Sequence[Matrices]):
    """Block-diagonal canal (9 states) and otolith (6 states) models, per-axis inputs/outputs."""
    if len(canals) != 3 or len(otoliths) != 3:
        raise ValueError("need one canal and one otolith model per axis (3 each)")
    for a, b, c, d in list(canals) + list(otoliths):
        if np.any(np.asarray(d) != 0.0):
            raise ValueError("the linear vestibular models must be strictly proper (D = 0)")
    a_s = scipy.linalg.block_diag(*[np.asarray(m[0], float) for m in canals])
    b_s = scipy.linalg.block_diag(*[np.asarray(m[1], float).reshape(-1, 1) for m in canals])
    c_s = scipy.linalg.block_diag(*[np.asarray(m[2], float).reshape(1, -1) for m in canals])
    a_o = scipy.linalg.block_diag(*[np.asarray(m[0], float) for m in otoliths])
    b_o = scipy.linalg.block_diag(*[np.asarray(m[1], float).reshape(-1, 1) for m in otoliths])
    c_o = scipy.linalg.block_diag(*[np.asarray(m[2], float).reshape(1, -1) for m in otoliths])
    if a_s.shape != (9, 9) or a_o.shape != (6, 6):
        raise ValueError(f"expected 3-state canals and 2-state otoliths, found {a_s.shape}, {a_o.shape}")
    return a_s, b_s, c_s, a_o, b_o, c_o


def plant_matrices(canals: Sequence[Matrices], otoliths: Sequence[Matrices],
                   tilt_h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time MPC plant ``x' = A x + B u``, ``y = C x`` (layout in the module docstring).

    Parameters
    ----------
    canals, otoliths : three ``(A, B, C, D)`` each, per axis x, y, z (seed eq. 2.38 and 2.47).
    tilt_h : (3, 6) matrix H of seed eq. 2.50, f = H @ [phi, theta, psi, a_x, a_y, a_z] in m/s^2.

    Returns
    -------
    A : (26, 26), B : (26, 8), C : (6, 26)
    """
    a_s, b_s, c_s, a_o, b_o, c_o = _vestibular_blocks(canals, otoliths)
    h = np.asarray(tilt_h, dtype=float)
    if h.shape != (3, 6):
        raise ValueError(f"tilt input matrix H must be (3, 6), found {h.shape}")
    t = rate_matrix()
    a = np.zeros((NX, NX))
    b = np.zeros((NX, NU))
    a[SCC, SCC] = a_s
    b[SCC, U_ROT] = b_s                         # canals: rotation cue only (tilt is sub-threshold)
    a[OTO, OTO] = a_o
    a[OTO, ANG] = b_o @ h[:, :3]                # gravity tilt through the total Euler angles
    b[OTO, U_ACC] = b_o @ h[:, 3:]              # translational acceleration
    b[TILT, U_TILT] = np.eye(2)
    a[POS, VEL] = np.eye(3)
    b[VEL, U_ACC] = np.eye(3)
    b[ANG, :] = t
    c = np.zeros((NY, NX))
    c[:3, SCC] = c_s
    c[3:, OTO] = c_o
    return a, b, c


def reference_matrices(canals: Sequence[Matrices], otoliths: Sequence[Matrices]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous vestibular model of the vehicle driver: A (15, 15), B (15, 6), C (6, 15).

    Input ``[w_x, w_y, w_z (rad/s), f_x, f_y, f_z + g (m/s^2)]``, output as the plant's ``y``.
    """
    a_s, b_s, c_s, a_o, b_o, c_o = _vestibular_blocks(canals, otoliths)
    a = scipy.linalg.block_diag(a_s, a_o)
    b = scipy.linalg.block_diag(b_s, b_o)
    c = scipy.linalg.block_diag(c_s, c_o)
    return a, b, c


def discretise(a: np.ndarray, b: np.ndarray, h_s: float, method: str = "zoh"
               ) -> tuple[np.ndarray, np.ndarray]:
    """Discrete ``x[k+1] = Ad x[k] + Bd u[k]`` for a stage of length ``h_s`` (input held).

    ``"zoh"`` is exact: ``expm([[A, B], [0, 0]] h)``; ``"euler"`` is forward Euler
    (``Ad = I + A h``, ``Bd = B h``; stable only for ``h`` below ~2 x the fastest time constant).
    """
    if not h_s > 0.0:
        raise ValueError(f"stage length must be > 0 s, found {h_s}")
    n, m = b.shape
    if method == "zoh":
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = a
        aug[:n, n:] = b
        e = scipy.linalg.expm(aug * h_s)
        return e[:n, :n], e[:n, n:]
    if method == "euler":
        return np.eye(n) + a * h_s, b * h_s
    raise ValueError(f"discretisation: expected 'zoh' or 'euler', found {method!r}")


@dataclass(frozen=True)
class Plant:
    """Continuous plant and reference models (see :func:`plant_matrices`)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    a_ref: np.ndarray
    b_ref: np.ndarray
    c_ref: np.ndarray
    g_mps2: float


def per_axis_models(vp) -> tuple[list[Matrices], list[Matrices]]:
    """The three canal and three otolith ``(A, B, C, D)`` of a
    :class:`hil.perception.VestibularParams` (axes x, y, z)."""
    from hil import perception

    canals = [perception.canal_state_space(tl, vp.ts_s, vp.ta_s) for tl in vp.tl_s]
    otoliths = [perception.otolith_state_space(vp.k, vp.tau_l_s, vp.tau_s_s, vp.tau_a_s)] * 3
    return canals, otoliths


def build_plant(vestibular_params=None) -> Plant:
    """Plant and reference models from :class:`hil.perception.VestibularParams` (default values)."""
    from hil import perception

    vp = vestibular_params if vestibular_params is not None else perception.VestibularParams()
    canals, otoliths = per_axis_models(vp)
    h = perception.tilt_input_matrix(vp.g_mps2)
    a, b, c = plant_matrices(canals, otoliths, h)
    ar, br, cr = reference_matrices(canals, otoliths)
    return Plant(a, b, c, ar, br, cr, vp.g_mps2)
