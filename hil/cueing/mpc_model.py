"""Plant and reference models of the MPC cueing algorithm (pure functions returning matrices).

The plant (Augusto & Loureiro, *Motion Cueing in the Chalmers Driving Simulator: an MPC approach*, Chalmers, 2009, §2.4.3, §2.6) is the *linear* vestibular model of the driver on
the platform, extended by tilt-coordination and constraint-monitoring states::

    state  x = [ x_scc (9) | x_oto (6) | phi_t, theta_t (2) | p (3) | v (3) | phi, theta, psi (3) ]
    input  u = [ a_x, a_y, a_z (3) | w_roll_r, w_pitch_r, w_yaw (3) | w_roll_t, w_pitch_t (2) ]
    output y = [ felt angular rate (3) | felt specific force (3) ]

* ``x_scc``: one 3-state canal model per axis (Augusto & Loureiro 2009, eq. 2.38) driven by the platform's *total*
  angular rate, rotation cue plus tilt-coordination rate (Euler rates = angular rates, eq. 2.35):
  the canal feels their sum. A sub-threshold tilt rate alone is not felt (the dead zone the linear
  model lacks), but added to a rotation cue it is; the MPC bounds the total rate below the canal
  threshold wherever the vehicle feels no rotation (:mod:`hil.cueing.mpc`), and the tracking cost
  weighs it wherever the vehicle does.
* ``x_oto``: one 2-state otolith model per axis (eq. 2.47) driven by the linearised specific force
  f = H [phi theta psi a]^T (eq. 2.50), i.e. f_x = a_x + g theta, f_y = a_y - g phi, f_z = a_z (the
  constant -g of f_z is dropped: references are deviations from f = (0, 0, -g)).
* the head's lever arm: the head sits ``head_height_m`` above the centre of rotation, so the
  platform's angular acceleration is a felt specific force at the head (``f_x -= h w'_pitch``,
  ``f_y += h w'_roll``); with it the otolith states are renamed and the outputs gain a direct
  feedthrough ``D`` of the rate inputs (:func:`lever_arm_terms`), ``y = C x + D u``.
* ``phi_t, theta_t``: tilt-coordination angles, the integral of the tilt rates (the "three extra
  states" of Augusto & Loureiro 2009, §2.6.2 that make Euler-angle *rates* inputs are here the total angles below).
* ``p, v``: platform position and velocity (inertial axes), the integrals of ``a``.
* ``phi, theta, psi``: total platform Euler angles, the integral of rotation + tilt rates.

The reference model is the same vestibular model driven directly by the vehicle's angular velocity
and specific force (15 states, inputs ``[w (3) | f + (0, 0, g) (3)]``, same outputs).

The plant separates into independent axis groups (:func:`axis_groups`): longitudinal (surge and
pitch, coupled by pitch tilt), lateral (sway and roll, coupled by roll tilt), and heave and yaw
(independent of each other as well; one group, as one QP for both costs hardly more than either).
No state, input or output of one group enters another's equations (:func:`check_separable`
verifies it on the matrices); on a Stewart platform only the leg strokes couple them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class AxisGroup:
    """One independent axis group of the plant: its DOFs and where its variables live.

    ``states``, ``inputs``, ``outputs`` index the full ``x`` (26), ``u`` (8) and ``y`` (6);
    ``dofs`` the platform DOFs (x y z roll pitch yaw = 0..5) whose pose the group moves.
    """

    name: str
    dofs: tuple[int, ...]
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray


def axis_groups() -> list[AxisGroup]:
    """The axis groups: longitudinal (x, pitch), lateral (y, roll), heave and yaw (z, yaw)."""
    def idx(*parts) -> np.ndarray:
        return np.array([i for p in parts for i in (range(p.start, p.stop) if isinstance(p, slice) else [p])])

    # canal of axis a: SCC[3a:3a+3]; otolith of axis a: OTO[2a:2a+2]
    long_ = AxisGroup("longitudinal", (0, 4),
                      idx(slice(3, 6), slice(9, 11), TILT.start + 1, POS.start, VEL.start, ANG.start + 1),
                      idx(U_ACC.start, U_ROT.start + 1, U_TILT.start + 1), idx(1, 3))
    lat = AxisGroup("lateral", (1, 3),
                    idx(slice(0, 3), slice(11, 13), TILT.start, POS.start + 1, VEL.start + 1, ANG.start),
                    idx(U_ACC.start + 1, U_ROT.start, U_TILT.start), idx(0, 4))
    # heave and yaw are independent of each other too, but so small that one QP for both costs
    # little more than either (PIQP's per-iteration overhead dominates at this size)
    heave_yaw = AxisGroup("heave_yaw", (2, 5),
                          idx(slice(6, 9), slice(13, 15), POS.start + 2, VEL.start + 2, ANG.start + 2),
                          idx(U_ACC.start + 2, U_ROT.start + 2), idx(2, 5))
    return [long_, lat, heave_yaw]


def check_separable(a: np.ndarray, b: np.ndarray, c: np.ndarray, groups: Sequence[AxisGroup],
                    d: np.ndarray | None = None) -> None:
    """Raise ValueError unless ``(a, b, c, d)`` is block-diagonal in ``groups`` (and they cover it)."""
    for name, dim, parts in (("states", a.shape[0], [g.states for g in groups]),
                             ("inputs", b.shape[1], [g.inputs for g in groups]),
                             ("outputs", c.shape[0], [g.outputs for g in groups])):
        allidx = np.sort(np.concatenate(parts))
        if not np.array_equal(allidx, np.arange(dim)):
            raise ValueError(f"axis groups do not partition the plant's {name} (0..{dim - 1})")
    for g in groups:
        xs = np.setdiff1d(np.arange(a.shape[0]), g.states)
        us = np.setdiff1d(np.arange(b.shape[1]), g.inputs)
        ys = np.setdiff1d(np.arange(c.shape[0]), g.outputs)
        couplings = (("A", a[np.ix_(g.states, xs)]), ("A", a[np.ix_(xs, g.states)]),
                     ("B", b[np.ix_(g.states, us)]), ("B", b[np.ix_(xs, g.inputs)]),
                     ("C", c[np.ix_(g.outputs, xs)]), ("C", c[np.ix_(ys, g.states)]))
        if d is not None:
            couplings += (("D", d[np.ix_(g.outputs, us)]), ("D", d[np.ix_(ys, g.inputs)]))
        for mat, block in couplings:
            if np.any(block != 0.0):
                raise ValueError(f"the plant is not separable: {mat} couples the {g.name} group to another")


def restrict_rows(e: np.ndarray, group: AxisGroup, what: str, columns: str = "states"
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``e`` that act on ``group``'s variables only: (row indices, rows on those columns).

    Raises ValueError when a row mixes variables of two groups (it cannot be split)."""
    cols = getattr(group, columns)
    mask = np.zeros(e.shape[1], bool)
    mask[cols] = True
    rows = []
    for i, row in enumerate(e):
        inside, outside = np.any(row[mask] != 0.0), np.any(row[~mask] != 0.0)
        if inside and outside:
            raise ValueError(f"{what} row {i} mixes the {group.name} group with another")
        if inside:
            rows.append(i)
    rows = np.array(rows, dtype=int)
    return rows, e[np.ix_(rows, cols)] if len(rows) else np.zeros((0, len(cols)))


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
    canals, otoliths : three ``(A, B, C, D)`` each, per axis x, y, z (Augusto & Loureiro 2009, eq. 2.38 and 2.47).
    tilt_h : (3, 6) matrix H of Augusto & Loureiro 2009, eq. 2.50, f = H @ [phi, theta, psi, a_x, a_y, a_z] in m/s^2.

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
    b[SCC, :] = b_s @ t                         # canals: total rate, rotation cue + tilt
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


def lever_arm_terms(otoliths: Sequence[Matrices], head_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """What the head's height above the platform's centre of rotation adds to the plant.

    The driver's head sits ``head_height_m`` above the joint-plane centre the platform rotates
    about, so an angular acceleration of the platform is an acceleration of the head:
    ``a_head = a + w' x r`` with ``r = (0, 0, -h)``, linearised ``f_x += -h w'_pitch``,
    ``f_y += +h w'_roll`` (``hil.platform.kinematics.head_motion`` without the centripetal
    terms, which are quadratic in the rates). A rotation cue of 0.5 rad/s^2 is 0.5 m/s^2 at a
    1 m lever, three times the otolith threshold.

    The otolith input would then hold the *derivative* of an input (the total Euler rate
    ``w = T u``). With ``L`` the (3, 3) map ``w' -> f`` and the otolith state renamed to
    ``x~ = x_oto - B_o L w`` the model stays in state-space form without it::

        x~' = A_o x~ + B_o f(a, angles) + A_o B_o L T u,   y_f = C_o x~ + C_o B_o L T u

    which is exact for any rate history; at a step of the rates the true otolith state jumps by
    ``B_o L dw`` and the renamed one does not. The output gains a direct feedthrough of the
    input (``D``): the felt force at a node depends on the rates of the stage ending there.

    Returns
    -------
    b_extra : (26, 8) added to the plant's ``B``; d : (6, 8) the plant's ``D``.
    """
    a_o = scipy.linalg.block_diag(*[np.asarray(m[0], float) for m in otoliths])
    b_o = scipy.linalg.block_diag(*[np.asarray(m[1], float).reshape(-1, 1) for m in otoliths])
    c_o = scipy.linalg.block_diag(*[np.asarray(m[2], float).reshape(1, -1) for m in otoliths])
    lever = lever_matrix(head_height_m)                                    # f = lever @ w'
    t = rate_matrix()
    b_extra = np.zeros((NX, NU))
    b_extra[OTO, :] = a_o @ b_o @ lever @ t
    d = np.zeros((NY, NU))
    d[3:, :] = c_o @ b_o @ lever @ t
    return b_extra, d


def lever_matrix(head_height_m: float) -> np.ndarray:
    """(3, 3) map ``L`` of the platform's angular acceleration to the specific force it adds at a
    head ``head_height_m`` above the centre of rotation, linearised: ``f = L w'``
    (:func:`lever_arm_terms`)."""
    h = float(head_height_m)
    return np.array([[0.0, -h, 0.0], [h, 0.0, 0.0], [0.0, 0.0, 0.0]])


@dataclass(frozen=True)
class SvcTerm:
    """The subjective-vertical conflict of the driver on the platform in the plant's variables:
    the 6-DOF SVC model of :mod:`hil.sickness` linearised about rest (upright, adapted, no
    conflict: :func:`hil.sickness.svc_linear_model`), driven by the plant's head motion.

    The plant's head specific force (deviation from rest) is the otolith input
    ``f = H [phi theta psi a] + L w'`` and its angular velocity the total Euler rate ``w = T u``
    (small angles, as the plant). With the SVC states ``s`` (only those the conflict depends on,
    ``states`` of the 18) and ``B_f`` their input matrix of ``f``, the lever-arm term is renamed
    away as in :func:`lever_arm_terms` (``s~ = s - B_f L T u``)::

        s~' = a_ss s~ + a_sx x + b_s u,   conflict = c_s s~ + d_s u

    ``rename`` (ns, 8) is ``B_f L T``: the renamed state of a model state ``s`` after the input
    ``u`` is ``s - rename @ u``. ``group_states[g]`` (indices into the kept states) and
    ``group_axes[g]`` (conflict axes x y z) belong to axis group ``g``
    (:func:`axis_groups`; :func:`check_separable` verifies it on the augmented matrices).
    """

    states: np.ndarray
    a_ss: np.ndarray
    a_sx: np.ndarray
    b_s: np.ndarray
    c_s: np.ndarray
    d_s: np.ndarray
    rename: np.ndarray
    group_states: tuple[np.ndarray, ...]
    group_axes: tuple[np.ndarray, ...]


def svc_term(plant: "Plant", groups: Sequence[AxisGroup], sickness_params=None) -> SvcTerm:
    """:class:`SvcTerm` of ``plant`` (its tilt matrix from ``plant.g_mps2``, its lever arm
    ``plant.head_height_m``) for the SVC parameters ``sickness_params`` (default IN1)."""
    from hil import perception, sickness

    sp = sickness_params if sickness_params is not None else sickness.SicknessParams()
    a18, b18, c18 = sickness.svc_linear_model(sp, (0.0, 0.0, -plant.g_mps2))
    # the states the conflict depends on: those C reads, and those that feed them (through A)
    keep = np.any(c18 != 0.0, axis=0)
    while True:
        more = keep | np.any(a18[keep] != 0.0, axis=0)
        if np.array_equal(more, keep):
            break
        keep = more
    states = np.flatnonzero(keep)
    a_ss, b_f, b_w, c_s = (a18[np.ix_(states, states)], b18[states, :3], b18[states, 3:], c18[:, states])
    h = perception.tilt_input_matrix(plant.g_mps2)
    t = rate_matrix()
    a_sx = np.zeros((len(states), NX))
    a_sx[:, ANG] = b_f @ h[:, :3]
    b_s = b_f @ h[:, 3:] @ np.eye(3, NU) + b_w @ t      # U_ACC is u[0:3]
    rename = b_f @ lever_matrix(plant.head_height_m) @ t
    b_s = b_s + a_ss @ rename
    d_s = c_s @ rename
    # translational blocks (v_s, v̂_s, ĝ, z) of axis j go with DOF j, the canal blocks with DOF 3 + j
    block, axis = states // 3, states % 3
    dof = np.where(np.isin(block, (0, 2)), 3 + axis, axis)
    g_states = tuple(np.flatnonzero(np.isin(dof, g.dofs)) for g in groups)
    g_axes = tuple(np.array([j for j in range(3) if j in g.dofs], dtype=int) for g in groups)
    return SvcTerm(states, a_ss, a_sx, b_s, c_s, d_s, rename, g_states, g_axes)


def check_svc_separable(plant: "Plant", term: SvcTerm, groups: Sequence[AxisGroup]) -> None:
    """Raise ValueError unless the plant augmented with ``term`` (states ``[x | s~]``, outputs
    ``[y | conflict]``) separates into ``groups`` extended by their SVC states and axes."""
    ns = len(term.states)
    a = np.block([[plant.a, np.zeros((NX, ns))], [term.a_sx, term.a_ss]])
    b = np.vstack([plant.b, term.b_s])
    c = scipy.linalg.block_diag(plant.c, term.c_s)
    d = np.vstack([plant.d, term.d_s])
    aug = [AxisGroup(g.name, g.dofs, np.concatenate([g.states, NX + term.group_states[i]]), g.inputs,
                     np.concatenate([g.outputs, NY + term.group_axes[i]])) for i, g in enumerate(groups)]
    check_separable(a, b, c, aug, d)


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
    """Continuous plant and reference models (see :func:`plant_matrices`); ``d`` the plant's
    direct feedthrough (:func:`lever_arm_terms`; zero without a lever arm)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    a_ref: np.ndarray
    b_ref: np.ndarray
    c_ref: np.ndarray
    g_mps2: float
    d: np.ndarray = field(default_factory=lambda: np.zeros((NY, NU)))
    head_height_m: float = 0.0


def per_axis_models(vp) -> tuple[list[Matrices], list[Matrices]]:
    """The three canal and three otolith ``(A, B, C, D)`` of a
    :class:`hil.perception.VestibularParams` (axes x, y, z)."""
    from hil import perception

    canals = [perception.canal_state_space(tl, vp.ts_s, vp.ta_s) for tl in vp.tl_s]
    otoliths = [perception.otolith_state_space(vp.k, vp.tau_l_s, vp.tau_s_s, vp.tau_a_s)] * 3
    return canals, otoliths


def build_plant(vestibular_params=None, head_height_m: float = 0.0) -> Plant:
    """Plant and reference models from :class:`hil.perception.VestibularParams` (default values);
    ``head_height_m`` > 0 adds the head's lever arm above the centre of rotation
    (:func:`lever_arm_terms`)."""
    from hil import perception

    vp = vestibular_params if vestibular_params is not None else perception.VestibularParams()
    canals, otoliths = per_axis_models(vp)
    h = perception.tilt_input_matrix(vp.g_mps2)
    a, b, c = plant_matrices(canals, otoliths, h)
    ar, br, cr = reference_matrices(canals, otoliths)
    if head_height_m == 0.0:
        return Plant(a, b, c, ar, br, cr, vp.g_mps2)
    b_extra, d = lever_arm_terms(otoliths, head_height_m)
    return Plant(a, b + b_extra, c, ar, br, cr, vp.g_mps2, d=d, head_height_m=float(head_height_m))
