"""Reference predictors of the MPC (seed §2.2): the vehicle's felt motion over the horizon.

Two steps (seed §2.2 a–c):

1. :func:`predict_inputs` predicts the vehicle's vestibular inputs ``[w (3) rad/s | f + (0, 0, g)
   (3) m/s^2]`` held over each stage of the (non-uniform) horizon grid, by one of four methods:

   * ``"hold"`` (seed method 1, default): the current angular velocity and specific force held;
   * ``"bicycle_hold"`` (method 2): the linear bicycle model (seed eq. 2.11, :mod:`hil.bicycle`)
     simulated with its current inputs held; it predicts f_x, f_y and the yaw rate, the other
     channels (roll/pitch rate, f_z), which it cannot predict, are held;
   * ``"bicycle_ramp"`` (method 3): as method 2 with the inputs extrapolated at their current rate
     (backward difference over one cueing period);
   * ``"oracle"``: the true future motions (``preview[i]`` is ``i + 1`` periods ahead), for
     offline upper bounds; beyond the preview the last sample is held.

2. :class:`ReferenceModel` filters them through the linear vestibular model of the vehicle driver
   (same model as the plant's, :func:`hil.cueing.mpc_model.reference_matrices`), starting from the
   state it keeps by stepping with the actual vehicle motion every period.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from hil.cueing.base import VehicleMotion
from hil.cueing import mpc_model as M
from hil.errors import CueingError

METHODS = ("hold", "bicycle_hold", "bicycle_ramp", "oracle")


def vestibular_input(motion: VehicleMotion, g_mps2: float) -> np.ndarray:
    """``[w_x, w_y, w_z, f_x, f_y, f_z + g]`` (6,) of one vehicle-motion sample (rad/s, m/s^2)."""
    out = np.empty(6)
    out[:3] = motion.angular_velocity_radps
    out[3:] = motion.specific_force_mps2
    out[5] += g_mps2
    return out


def motion_is_finite(motion: VehicleMotion) -> bool:
    """True when the specific force and angular velocity of ``motion`` are finite (3,) vectors."""
    f = np.asarray(motion.specific_force_mps2, dtype=float)
    w = np.asarray(motion.angular_velocity_radps, dtype=float)
    return f.shape == (3,) and w.shape == (3,) and bool(np.all(np.isfinite(f)) and np.all(np.isfinite(w)))


def stage_start_ticks(h_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Start of each stage in cueing periods (N,) ints (stage lengths are multiples of ``dt_s``)."""
    ticks = np.rint(np.asarray(h_s) / dt_s).astype(int)
    return np.concatenate([[0], np.cumsum(ticks)[:-1]])


def predict_inputs(method: str, motion: VehicleMotion, h_s: np.ndarray, dt_s: float, g_mps2: float, *,
                   preview: Sequence[VehicleMotion] | None = None,
                   previous: VehicleMotion | None = None, bicycle=None) -> np.ndarray:
    """Vehicle vestibular inputs held over each stage, (N, 6) (see the module docstring).

    Parameters
    ----------
    method : one of :data:`METHODS`.
    motion : current vehicle motion (finite).
    h_s : (N,) stage lengths, s.
    preview : future motions at the cueing period (``"oracle"`` only; required there).
    previous : the motion one period ago (``"bicycle_ramp"``; None: no extrapolation).
    bicycle : :class:`hil.bicycle.BicycleParams` for the bicycle methods.
    """
    n = len(h_s)
    u0 = vestibular_input(motion, g_mps2)
    if method == "hold":
        return np.tile(u0, (n, 1))
    if method == "oracle":
        if preview is None:
            raise CueingError("reference 'oracle' needs the preview of future vehicle motion")
        starts = stage_start_ticks(h_s, dt_s)
        out = np.empty((n, 6))
        last = u0
        samples = [u0]
        for m in preview:
            if motion_is_finite(m):
                last = vestibular_input(m, g_mps2)
            samples.append(last)
        for k, s in enumerate(starts):
            out[k] = samples[min(s, len(samples) - 1)]
        return out
    if method in ("bicycle_hold", "bicycle_ramp"):
        return _bicycle_inputs(method, motion, previous, h_s, dt_s, g_mps2, bicycle)
    raise CueingError(f"reference: expected one of {', '.join(METHODS)}, found {method!r}")


def _bicycle_inputs(method, motion, previous, h_s, dt_s, g_mps2, bicycle) -> np.ndarray:
    try:
        from hil import bicycle as bike
    except ImportError:
        raise CueingError(f"reference {method!r} needs hil.bicycle, which is not available") from None
    raise CueingError(f"reference {method!r}: not implemented for this hil.bicycle ({bike.__name__})")


class ReferenceModel:
    """The vehicle driver's linear vestibular model: state, one-period step, horizon outputs.

    Parameters
    ----------
    plant : :class:`hil.cueing.mpc_model.Plant` (uses ``a_ref``, ``b_ref``, ``c_ref``).
    h_s : (N,) stage lengths, s.
    dt_s : cueing period, s.
    method : ``"zoh"`` or ``"euler"``.
    """

    def __init__(self, plant: M.Plant, h_s: np.ndarray, dt_s: float, method: str = "zoh"):
        self._c = plant.c_ref
        self._step = M.discretise(plant.a_ref, plant.b_ref, dt_s, method)
        cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._stages = []
        for h in h_s:
            key = round(float(h), 12)
            if key not in cache:
                cache[key] = M.discretise(plant.a_ref, plant.b_ref, float(h), method)
            self._stages.append(cache[key])
        self.x = np.zeros(M.NX_REF)

    def reset(self) -> None:
        self.x = np.zeros(M.NX_REF)

    def advance(self, u: np.ndarray) -> None:
        """Step the state one cueing period with the vehicle input ``u`` (6,)."""
        a, b = self._step
        self.x = a @ self.x + b @ u

    def outputs(self, inputs: np.ndarray) -> np.ndarray:
        """Felt outputs (N, 6) at the ends of the N stages for inputs (N, 6) held per stage."""
        x = self.x
        out = np.empty((len(self._stages), M.NY))
        for k, (a, b) in enumerate(self._stages):
            x = a @ x + b @ inputs[k]
            out[k] = self._c @ x
        return out
