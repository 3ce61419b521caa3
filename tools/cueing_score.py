"""The evaluation issue's run score and false-cue seconds, from an offline evaluation's felt signals.

A local helper for the cueing measurements (``tools/compare_cueing.py``, the MPC tests) until
``hil.analysis.evaluation`` carries the same definitions:

* per felt channel: ``RMS(felt platform - felt vehicle) / max(RMS(felt vehicle), threshold)``;
  the run's score is the weighted mean over the six channels (equal weights by default);
* false-cue seconds: time where, on any channel, the platform's felt signal is perceptible
  (|felt| above 10 % of the channel threshold: felt signals are already past the dead zone) while
  the vehicle's is not, or both are and their signs differ.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from hil.perception import VestibularParams

PERCEPTIBLE_FRACTION = 0.1


def thresholds(params: VestibularParams = VestibularParams()) -> np.ndarray:
    """(6,) thresholds of the channels [f_x, f_y, f_z (m/s^2), w_x, w_y, w_z (rad/s)]."""
    return np.concatenate([params.thresholds_mps2, params.thresholds_radps])


def channel_scores(felt: Mapping[str, np.ndarray], params: VestibularParams = VestibularParams()
                   ) -> np.ndarray:
    """(6,) per-channel scores of ``felt`` (the dict of :func:`hil.analysis.evaluation.felt_signals`)."""
    veh = np.hstack([felt["vehicle_f"], felt["vehicle_omega"]])
    plat = np.hstack([felt["platform_f"], felt["platform_omega"]])
    err = np.sqrt(np.mean((plat - veh) ** 2, axis=0))
    return err / np.maximum(np.sqrt(np.mean(veh ** 2, axis=0)), thresholds(params))


def score(felt: Mapping[str, np.ndarray], weights: Sequence[float] | None = None,
          params: VestibularParams = VestibularParams()) -> float:
    """Weighted mean of :func:`channel_scores` (0 = perfect; 1 = as bad as no motion at all)."""
    w = np.ones(6) if weights is None else np.asarray(weights, float)
    return float(np.sum(w * channel_scores(felt, params)) / np.sum(w))


def false_cue_s(felt: Mapping[str, np.ndarray], dt_s: float,
                params: VestibularParams = VestibularParams()) -> float:
    """Seconds with a false cue on any channel (see the module docstring)."""
    veh = np.hstack([felt["vehicle_f"], felt["vehicle_omega"]])
    plat = np.hstack([felt["platform_f"], felt["platform_omega"]])
    eps = PERCEPTIBLE_FRACTION * thresholds(params)
    pv, pp = np.abs(veh) > eps, np.abs(plat) > eps
    bad = (pp & ~pv) | (pp & pv & (np.sign(veh) != np.sign(plat)))
    return float(np.sum(np.any(bad, axis=1)) * dt_s)
