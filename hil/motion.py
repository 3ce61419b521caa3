"""The motion samples every layer exchanges: vehicle motion at the driver's head, platform setpoints.

Axes and frames (see ``docs/conventions.md``): x forward, y right, z down; vehicle motion is
given in the vehicle-driver frame E (at the driver's head), platform poses are those of the
simulator frame S (upper joint plane centre) relative to its neutral pose, in inertial axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from hil.constants import G_MPS2

#: Order of the six pose degrees of freedom everywhere in hil.
DOF_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass
class VehicleMotion:
    """Vehicle motion at the driver's head (frame E), one sample.

    The first two fields are what a cueing algorithm must render; the rest feed the
    reference predictors (Augusto & Loureiro 2009, §2.2) and are NaN when the source (e.g. telemetry replay)
    does not provide them.
    """

    #: Specific force f = a - g at the head, frame E, m/s^2 (at rest: (0, 0, -G_MPS2)).
    specific_force_mps2: np.ndarray
    #: Angular velocity (p, q, r) of frame E, rad/s.
    angular_velocity_radps: np.ndarray
    #: Euler angles (roll, pitch, yaw) of the vehicle body, rad.
    euler_rad: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: Body-frame velocity (vx, vy) at the CoG, m/s.
    velocity_mps: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    #: Road-wheel (front) steering angle, rad, positive = turn right.
    road_wheel_angle_rad: float = float("nan")
    #: Longitudinal slip ratios (front, rear), dimensionless.
    slip_ratio: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    #: Longitudinal tyre forces per axle (front, rear), N.
    tyre_force_x_N: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    @staticmethod
    def at_rest(g_mps2: float = G_MPS2) -> "VehicleMotion":
        return VehicleMotion(np.array([0.0, 0.0, -g_mps2]), np.zeros(3),
                             euler_rad=np.zeros(3), velocity_mps=np.zeros(2))


@dataclass
class PlatformSetpoint:
    """A platform pose setpoint with its first two time derivatives (order :data:`DOF_NAMES`).

    ``pose`` is in m and rad; ``rate`` in m/s and rad/s (Euler-angle rates);
    ``accel`` in m/s^2 and rad/s^2. ``status`` is ``"ok"`` when the algorithm computed it
    normally, anything else (e.g. ``"fallback:<reason>"``) when a documented fallback was used.
    """

    pose: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    status: str = "ok"
    #: Wall-clock time the algorithm spent on this step (s); filled by the algorithm.
    solve_time_s: float = 0.0

    @staticmethod
    def neutral() -> "PlatformSetpoint":
        return PlatformSetpoint(np.zeros(6), np.zeros(6), np.zeros(6))


# -- motion samples as float64 words (the cueing worker's shared block, previews) -----------------

_REST = VehicleMotion.at_rest()
#: The fields of a :class:`VehicleMotion` as words: (name, words, scalar), in the dataclass's order.
MOTION_FIELDS = tuple((f.name, int(np.size(getattr(_REST, f.name))), isinstance(getattr(_REST, f.name), float))
                      for f in fields(VehicleMotion))
#: Words of one motion sample (16).
MOTION_WORDS = sum(n for _, n, _ in MOTION_FIELDS)


def motion_columns(name: str) -> slice:
    """Where field ``name`` of a :class:`VehicleMotion` lies in its words."""
    i = 0
    for n_, n, _ in MOTION_FIELDS:
        if n_ == name:
            return slice(i, i + n)
        i += n
    raise KeyError(name)


#: Where the specific force and the angular velocity lie in a motion's words.
WORDS_F = motion_columns("specific_force_mps2")
WORDS_OMEGA = motion_columns("angular_velocity_radps")
WORDS_VELOCITY = motion_columns("velocity_mps")


def motion_words(motion: VehicleMotion) -> np.ndarray:
    """``motion`` as :data:`MOTION_WORDS` float64 words (fields in :data:`MOTION_FIELDS` order)."""
    words = np.concatenate([np.ravel(np.asarray(getattr(motion, name), float)) for name, _, _ in MOTION_FIELDS])
    if words.size != MOTION_WORDS:
        raise ValueError(f"a VehicleMotion has {MOTION_WORDS} words, found {words.size} "
                         f"({', '.join(f'{n}: {np.size(getattr(motion, n))}' for n, _, _ in MOTION_FIELDS)})")
    return words


def motion_from_words(words) -> VehicleMotion:
    """The :class:`VehicleMotion` of :func:`motion_words` (float64 arrays, bit for bit)."""
    kw, i = {}, 0
    for name, n, scalar in MOTION_FIELDS:
        kw[name] = float(words[i]) if scalar else np.array(words[i:i + n], float)
        i += n
    return VehicleMotion(**kw)


class PreviewWords(Sequence):
    """A preview: a sequence of :class:`VehicleMotion` held as ``words`` ((n, :data:`MOTION_WORDS`)
    float64, rows of :func:`motion_words`), with the motions themselves when the maker has them
    (else built on access). Consumers read the words in one step (the cueing worker's request, the
    MPC's stage means) instead of converting sample by sample: 479 samples cost 3.4 ms that way."""

    __slots__ = ("words", "_motions")

    def __init__(self, words: np.ndarray, motions: Sequence[VehicleMotion] | None = None):
        words = np.asarray(words, float)
        if words.ndim != 2 or words.shape[1] != MOTION_WORDS or (motions is not None and len(motions) != len(words)):
            raise ValueError(f"PreviewWords: expected words of shape ({'n' if motions is None else len(motions)}, "
                             f"{MOTION_WORDS}), found {words.shape}")
        self.words, self._motions = words, motions

    def __len__(self) -> int:
        return len(self.words)

    def __getitem__(self, i):
        if self._motions is not None:
            return self._motions[i]
        if isinstance(i, slice):
            return [motion_from_words(w) for w in self.words[i]]
        return motion_from_words(self.words[i])


def preview_words(preview: Sequence[VehicleMotion]) -> np.ndarray:
    """(n, :data:`MOTION_WORDS`) words of a preview (its ``words`` if it has them)."""
    words = getattr(preview, "words", None)
    if words is not None:
        return words
    if not len(preview):
        return np.zeros((0, MOTION_WORDS))
    return np.stack([motion_words(m) for m in preview])
