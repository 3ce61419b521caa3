"""Driving scenarios: how the vehicle's inputs (or, for telemetry, its motion) evolve over a run.

One TOML file per scenario in ``configs/scenarios/`` (``load_scenario("slalom")`` or a path)::

    name = "double_lane_change"
    description = "ISO 3888-1 double lane change at 80 km/h, path-following driver"
    kind = "path"                 # "open_loop" | "path" | "telemetry" | "udp"
    duration_s = 11.0
    initial_speed_mps = 22.22     # the vehicle FMU's parameter initial_speed_mps
    [path]                        # kind = "path": geometry + speed profile
    shape = "double_lane_change"  # "double_lane_change" | "slalom" | "country_road"
    ...
    [driver]                      # hil.scenario.driver.DriverParams overrides
    [open_loop.steering_wheel_angle_rad]   # kind = "open_loop": one SignalSpec per input
    [telemetry]                   # kind = "telemetry": csv = "data/telemetry_example.csv"
    [udp]                         # kind = "udp": the live source (hil.scenario.live_udp.UdpSpec)

Every table is a frozen dataclass read by :func:`hil.config.from_dict` (unknown keys suggest the
near miss). A :class:`Scenario` gives the bench what it needs: ``duration_s``, ``kind``,
``initial_speed_mps``, ``make_driver()`` (an object whose ``step(t_s, vehicle_outputs)`` returns
the three FMU inputs), and for telemetry ``motion_at(t_s)`` / ``preview(t_s, n, dt_s)``.

ISO 3888-1 (double lane change) geometry used here, from the standard's section table:
sections 1-5 of 15, 30, 25, 25, 15 m; gate widths 1.1 w + 0.25 (section 1), 1.2 w + 0.25
(section 3), 1.3 w + 0.25 m (section 5), w = vehicle width; lane offset 3.5 m between the
outer-side boundaries of sections 1 and 3 (the lane change goes to the left, y < 0); the outer
(right) boundaries of sections 1 and 5 are aligned. (ISO 3888-2, the obstacle-avoidance test, is
the one with section-3 width w + 1 m and a 1 m offset.) Project Chrono's ISO 3888-1 demo instead
puts the near edge of section 3 3.5 m from the section-1 centre line (a 1.1 m larger swerve); we
follow the reading of the standard's figure as an offset between same-side cone lines. The
reference line joins the gate centres with half-cosine lateral transitions that reach a few metres
into the gates (see :func:`gate_centre_line`).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Literal, Mapping

import numpy as np

from hil import REPO_ROOT
from hil.config import check_range, from_dict, load_toml, near_miss
from hil.config.files import csv_fields, iter_lines
from hil.constants import G_MPS2
from hil.motion import VehicleMotion
from hil.scenario.live_udp import UdpSpec
from hil.scenario.resample import interp_columns
from hil.scenario.driver import DriverParams, Path, PathFollowingDriver, SpeedProfile, speed_limited_profile
from hil.errors import ConfigError

SCENARIO_DIR = REPO_ROOT / "configs" / "scenarios"
INPUT_NAMES = ("steering_wheel_angle_rad", "throttle", "brake")
#: The steering-wheel angle range of the vehicle FMU's input (its ``min``/``max``), rad.
STEERING_MAX_RAD = 12.0


# ---------------------------------------------------------------------------------------------
# open-loop input schedules
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SignalSpec:
    """One open-loop input u(t), in the input's unit (rad for steering, 0..1 for pedals).

    shape = "constant": u = offset.
    shape = "pwl": piecewise-linear through (times_s, values), held beyond the ends.
    shape = "step": u = offset until t0_s, then a linear ramp of rise_time_s to offset + amplitude
    (ISO 7401 step steer: rise time <= 0.15 s for the 10-90 % part).
    shape = "sine": u = offset + amplitude sin(2 pi f (t - t0_s)) for `cycles` whole periods from
    t0_s, offset otherwise (ISO 7401 sinusoidal input).
    """

    shape: Literal["constant", "pwl", "step", "sine"] = "constant"
    offset: float = 0.0
    amplitude: float = 0.0
    t0_s: float = 0.0
    rise_time_s: float = 0.0
    frequency_hz: float = 0.5
    cycles: float = 1.0
    times_s: tuple[float, ...] = ()
    values: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        check_range("rise_time_s", self.rise_time_s, 0.0)
        check_range("frequency_hz", self.frequency_hz, 0.0, lo_open=True)
        check_range("cycles", self.cycles, 0.0)
        if self.shape == "pwl":
            if len(self.times_s) != len(self.values) or not self.times_s:
                raise ValueError(f"pwl: times_s and values must have the same length >= 1, found "
                                 f"{len(self.times_s)} and {len(self.values)}")
            if any(b <= a for a, b in zip(self.times_s, self.times_s[1:])):
                raise ValueError("pwl: times_s must be strictly increasing")

    def bounds(self) -> tuple[float, float]:
        """The smallest and largest value the schedule takes."""
        if self.shape == "constant":
            return self.offset, self.offset
        if self.shape == "pwl":
            return min(self.values), max(self.values)
        if self.shape == "step":
            return min(self.offset, self.offset + self.amplitude), max(self.offset, self.offset + self.amplitude)
        return self.offset - abs(self.amplitude), self.offset + abs(self.amplitude)

    def at(self, t_s: float) -> float:
        if self.shape == "constant":
            return self.offset
        if self.shape == "pwl":
            return float(np.interp(t_s, self.times_s, self.values))
        if self.shape == "step":
            if t_s <= self.t0_s:
                return self.offset
            u = 1.0 if self.rise_time_s == 0 else min((t_s - self.t0_s) / self.rise_time_s, 1.0)
            return self.offset + u * self.amplitude
        tau = t_s - self.t0_s
        if 0.0 <= tau <= self.cycles / self.frequency_hz:
            return self.offset + self.amplitude * math.sin(2.0 * math.pi * self.frequency_hz * tau)
        return self.offset


@dataclass(frozen=True)
class OpenLoopSpec:
    """``[open_loop]``: one schedule per input; optional speed hold for the pedals.

    With ``speed_hold_mps`` > 0 the pedals come from the driver's PI speed controller (holding
    that speed) until ``pedal_freeze_s``, after which they stay where they were (ISO 7401: constant
    throttle during the manoeuvre). The throttle/brake schedules are then ignored.
    """

    steering_wheel_angle_rad: SignalSpec = field(default_factory=SignalSpec)
    throttle: SignalSpec = field(default_factory=SignalSpec)
    brake: SignalSpec = field(default_factory=SignalSpec)
    speed_hold_mps: float = 0.0
    pedal_freeze_s: float = 1e9

    def __post_init__(self) -> None:
        check_range("speed_hold_mps", self.speed_hold_mps, 0.0)
        for name, (lo, hi), unit in (("steering_wheel_angle_rad", (-STEERING_MAX_RAD, STEERING_MAX_RAD), " rad"),
                                     ("throttle", (0.0, 1.0), ""), ("brake", (0.0, 1.0), "")):
            a, b = getattr(self, name).bounds()
            if not (lo <= a and b <= hi):
                raise ValueError(f"{name}: expected a schedule within [{lo:g}, {hi:g}]{unit}, found one from "
                                 f"{a:g} to {b:g}{unit}")


class OpenLoopDriver:
    """Produces the scheduled inputs (and the optional speed hold) of an :class:`OpenLoopSpec`."""

    def __init__(self, spec: OpenLoopSpec, params: DriverParams, initial_speed_mps: float):
        self.spec = spec
        self._hold = None
        if spec.speed_hold_mps > 0:
            straight = Path([0.0, 1.0], [0.0, 0.0])
            self._hold = PathFollowingDriver(straight, SpeedProfile.constant(spec.speed_hold_mps),
                                             params, initial_speed_mps)
        self._pedals = (0.0, 0.0)

    def step(self, t_s: float, vehicle_outputs: Mapping[str, float]) -> dict[str, float]:
        s = self.spec
        sw = s.steering_wheel_angle_rad.at(t_s)
        if self._hold is None:
            thr, brk = min(max(s.throttle.at(t_s), 0.0), 1.0), min(max(s.brake.at(t_s), 0.0), 1.0)
        elif t_s < s.pedal_freeze_s:
            _, thr, brk = self._hold.step(t_s, vehicle_outputs)
            self._pedals = (thr, brk)
        else:
            thr, brk = self._pedals
        return {"steering_wheel_angle_rad": sw, "throttle": thr, "brake": brk}


# ---------------------------------------------------------------------------------------------
# path geometry
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gate:
    """A cone-lined section: x from x_start_m to x_end_m, lateral boundaries y_left_m < y_right_m."""

    x_start_m: float
    x_end_m: float
    y_left_m: float
    y_right_m: float

    @property
    def width_m(self) -> float:
        return self.y_right_m - self.y_left_m

    @property
    def centre_m(self) -> float:
        return 0.5 * (self.y_left_m + self.y_right_m)


def _half_cosine(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def iso3888_1_gates(vehicle_width_m: float, entry_m: float = 0.0) -> list[Gate]:
    """The three cone gates of ISO 3888-1 (sections 1, 3, 5), lane change to the left (y < 0).

    Section 1 starts at x = entry_m, centred on y = 0. Returns gates for sections 1, 3, 5.
    """
    w = vehicle_width_m
    w1, w3, w5 = 1.1 * w + 0.25, 1.2 * w + 0.25, 1.3 * w + 0.25
    x = entry_m
    right1 = 0.5 * w1
    g1 = Gate(x, x + 15.0, right1 - w1, right1)
    x += 15.0 + 30.0
    right3 = right1 - 3.5
    g3 = Gate(x, x + 25.0, right3 - w3, right3)
    x += 25.0 + 25.0
    g5 = Gate(x, x + 15.0, right1 - w5, right1)
    return [g1, g3, g5]


def gate_centre_line(gates: list[Gate], exit_m: float, lead_out_m: float = 4.0, lead_in_m: float = 6.0,
                     ds_m: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Reference line through the gate centres, half-cosine lateral transitions; x from 0.

    Each transition starts ``lead_out_m`` before the end of a gate and ends ``lead_in_m`` after
    the start of the next, as a driver uses the gates' slack: the footprint of a 4.8 m x 1.9 m car
    following the default ISO 3888-1 line exactly stays >= 0.14 m inside every cone line, and the
    peak path curvature is 0.0137 1/m (6.8 m/s^2 at 80 km/h; transitions confined to sections 2 and
    4 would need 13 m/s^2 on the return). Shapes (n,), (n,) in m; straight before the first gate
    and for ``exit_m`` after the last.
    """
    x_end = gates[-1].x_end_m + exit_m
    x = np.arange(0.0, x_end + 0.5 * ds_m, ds_m)
    y = np.full_like(x, gates[0].centre_m)
    for a, b in zip(gates, gates[1:]):
        x0, x1 = a.x_end_m - lead_out_m, b.x_start_m + lead_in_m
        y += (b.centre_m - a.centre_m) * _half_cosine((x - x0) / (x1 - x0))
    return x, y


#: Longest road of a path scenario, m (a 10 h run at 28 m/s; the path is sampled every metre).
MAX_ROAD_M = 1_000_000.0


@dataclass(frozen=True)
class PathSpec:
    """``[path]``: geometry and speed profile of a path-following scenario.

    Common keys: ``shape``, ``target_speed_mps`` (the profile's top speed),
    ``lateral_accel_max_mps2`` / ``accel_max_mps2`` / ``decel_max_mps2`` (profile limits; the DLC
    and slalom hold ``target_speed_mps`` regardless, as the standards demand a held entry speed).
    double_lane_change: ``vehicle_width_m``, ``entry_m`` (run-up before section 1), ``exit_m``.
    slalom: ``cone_spacing_m`` (18 m), ``cone_count``, ``amplitude_m`` (lateral distance of the
    centre line from each cone), ``entry_m``, ``exit_m``.
    country_road: ``segments`` = [[length_m, radius_m], ...] (radius > 0 turns right, 0 =
    straight), ``transition_m`` (clothoid length between curvatures), ``stops`` =
    [[s_m, dwell_s], ...]; the profile ends at standstill at the end of the road.
    """

    shape: Literal["double_lane_change", "slalom", "country_road"] = "double_lane_change"
    target_speed_mps: float = 22.22
    lateral_accel_max_mps2: float = 3.5
    accel_max_mps2: float = 1.5
    decel_max_mps2: float = 2.5
    vehicle_width_m: float = 1.9
    entry_m: float = 60.0
    exit_m: float = 60.0
    cone_spacing_m: float = 18.0
    cone_count: int = 8
    amplitude_m: float = 1.1
    segments: tuple[tuple[float, float], ...] = ()
    transition_m: float = 40.0
    stops: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        # Upper bounds: a road car's speed and accelerations, and a road the sampled path (points
        # every 0.25 to 1 m) can hold; a length of 1e12 m would be 1e12 points, not a scenario.
        for name, hi in (("target_speed_mps", 100.0), ("lateral_accel_max_mps2", 30.0), ("accel_max_mps2", 30.0),
                         ("decel_max_mps2", 30.0), ("vehicle_width_m", 5.0), ("cone_spacing_m", 1000.0)):
            check_range(name, getattr(self, name), 0.0, hi, lo_open=True)
        check_range("entry_m", self.entry_m, 0.0, MAX_ROAD_M, unit="m")
        check_range("exit_m", self.exit_m, 0.0, MAX_ROAD_M, unit="m")
        # a car (5 m) weaves between the cones: ISO 3888-style slaloms space them 10 to 36 m
        check_range("cone_spacing_m", self.cone_spacing_m, 5.0, 1000.0, unit="m")
        check_range("cone_count", self.cone_count, 1, 1000)
        check_range("amplitude_m", self.amplitude_m, -50.0, 50.0, unit="m")
        check_range("transition_m", self.transition_m, 0.0, 10_000.0, unit="m")
        if sum(length for length, _ in self.segments) > MAX_ROAD_M:
            raise ValueError(f"segments: expected a road of at most {MAX_ROAD_M:g} m, found "
                             f"{sum(length for length, _ in self.segments):g} m")
        for i, (s_m, dwell_s) in enumerate(self.stops):
            check_range(f"stops[{i}]", dwell_s, 0.0, 3600.0, unit="s")
        if self.shape == "country_road" and not self.segments:
            raise ValueError("segments: a country_road needs at least one [length_m, radius_m] segment")
        for i, (length, radius) in enumerate(self.segments):
            if not length > 0:
                raise ValueError(f"segments[{i}]: length_m must be > 0, found {length}")
            if radius != 0 and abs(radius) < 10.0:
                raise ValueError(f"segments[{i}]: |radius_m| must be >= 10 m (or 0 = straight), found {radius}")


def slalom_centre_line(spec: PathSpec, ds_m: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slalom centre line and cone x positions (cones on y = 0, one every cone_spacing_m).

    The line weaves y = -A w(x) sin(pi (x - x0) / d), passing cone k (at x0 + (k + 1/2) d, k = 1..n)
    at distance A alternately on its left and right; w ramps in and out (half-cosine) over the
    first and last spacing so heading and curvature start and end at zero. Returns x, y (m) and
    cone_x (m).
    """
    d, n, a = spec.cone_spacing_m, spec.cone_count, spec.amplitude_m
    x0 = spec.entry_m
    x = np.arange(0.0, x0 + (n + 2) * d + spec.exit_m + 0.5 * ds_m, ds_m)
    u = x - x0
    w = _half_cosine(u / d) * (1.0 - _half_cosine((u - (n + 1) * d) / d))
    y = -a * w * np.sin(np.pi * u / d)
    cone_x = x0 + (np.arange(1, n + 1) + 0.5) * d
    return x, y, cone_x


def country_road_geometry(spec: PathSpec, ds_m: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integrate the country road's curvature: returns s, x, y (m) and curvature (1/m), shape (n,).

    Curvature is piecewise constant per segment (1 / radius_m, 0 for straights), joined by linear
    ramps (clothoids) of ``transition_m`` centred on each segment boundary.
    """
    lengths = np.array([seg[0] for seg in spec.segments])
    kappa_seg = np.array([0.0 if seg[1] == 0 else 1.0 / seg[1] for seg in spec.segments])
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    s = np.arange(0.0, bounds[-1] + 0.5 * ds_m, ds_m)
    kappa = np.full_like(s, kappa_seg[0])
    half = 0.5 * spec.transition_m
    for i in range(1, len(lengths)):
        b = bounds[i]
        ramp = np.clip((s - (b - half)) / max(spec.transition_m, 1e-9), 0.0, 1.0)
        kappa += (kappa_seg[i] - kappa_seg[i - 1]) * ramp
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(psi[1:]) + np.cos(psi[:-1])) * np.diff(s))])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(psi[1:]) + np.sin(psi[:-1])) * np.diff(s))])
    return s, x, y, kappa


def build_path(spec: PathSpec, initial_speed_mps: float) -> tuple[Path, SpeedProfile, dict[str, Any]]:
    """Geometry and speed profile of a path scenario: (path, profile, extras).

    ``extras`` holds what tests and plots need: ``gates`` (DLC), ``cone_x_m`` (slalom),
    ``curvature_1pm`` and ``s_m`` (country road).
    """
    if spec.shape == "double_lane_change":
        gates = iso3888_1_gates(spec.vehicle_width_m, spec.entry_m)
        x, y = gate_centre_line(gates, spec.exit_m)
        return Path(x, y), SpeedProfile.constant(spec.target_speed_mps), {"gates": gates}
    if spec.shape == "slalom":
        x, y, cone_x = slalom_centre_line(spec)
        return Path(x, y), SpeedProfile.constant(spec.target_speed_mps), {"cone_x_m": cone_x}
    s, x, y, kappa = country_road_geometry(spec)
    v = speed_limited_profile(s, kappa, v_max_mps=spec.target_speed_mps,
                              a_lat_max_mps2=spec.lateral_accel_max_mps2,
                              a_acc_max_mps2=spec.accel_max_mps2, a_dec_max_mps2=spec.decel_max_mps2,
                              v_end_mps=0.0)
    for i, (s_stop, dwell) in enumerate(spec.stops):
        if not (0.0 < s_stop < s[-1]) or dwell < 0:
            raise ConfigError(f"stops[{i}]: expected 0 < s_m < {s[-1]:.0f} m and dwell_s >= 0, found "
                              f"[{s_stop}, {dwell}]", key=f"path.stops[{i}]")
    profile = SpeedProfile(tuple(s), tuple(v), tuple((float(a), float(b)) for a, b in sorted(spec.stops)))
    return Path(x, y), profile, {"s_m": s, "curvature_1pm": kappa}


def profile_travel_time_s(profile: SpeedProfile, initial_speed_mps: float = 0.0,
                          params: DriverParams | None = None) -> float:
    """Time to drive the whole profile at its reference speed, stops' approach/dwell/launch included.

    Integral of ds / v_ref(s) with each stop's approach (``stop_decel_mps2``) and launch
    (``launch_accel_mps2``, a time ramp v = a t, i.e. v = sqrt(2 a (s - s_stop))) applied, plus
    the dwell times, from ``initial_speed_mps`` at the start. Used to check that a road does not run out before ``duration_s``.
    """
    p = params or DriverParams()
    s = np.asarray(profile.s_m)
    v = np.asarray(profile.v_mps, dtype=float).copy()
    v = np.minimum(v, np.sqrt(initial_speed_mps ** 2 + 2.0 * p.launch_accel_mps2 * (s - s[0])))
    for s_stop, _ in profile.stops:
        before = np.sqrt(2.0 * p.stop_decel_mps2 * np.clip(s_stop - s, 0.0, None))
        after = np.sqrt(2.0 * p.launch_accel_mps2 * np.clip(s - s_stop, 0.0, None))
        v = np.minimum(v, np.where(s < s_stop, before, after))
    vm = 0.5 * (v[1:] + v[:-1])
    ds = np.diff(s)
    moving = vm > 0.05
    return float(np.sum(ds[moving] / vm[moving]) + sum(d for _, d in profile.stops))


# ---------------------------------------------------------------------------------------------
# telemetry replay
# ---------------------------------------------------------------------------------------------
TELEMETRY_REQUIRED = ("time_s", "specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
                      "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
TELEMETRY_OPTIONAL = ("roll_rad", "pitch_rad", "yaw_rad", "vel_x_mps", "vel_y_mps")
#: The largest magnitude a telemetry value may have (any unit): the bench takes hostile motion of
#: any size below it and stays inside the envelope (docs/faults.md: steps and noise of 1e-3 to
#: 1e12, noise samples a few times that); 1e300 made the run's metrics NaN, so a file with a
#: value beyond this is refused, its column and row named.
TELEMETRY_MAX_ABS = 1e15


@dataclass(frozen=True)
class TelemetrySpec:
    """``[telemetry]``: ``csv`` (relative to the scenario file's folder)."""

    csv: str = ""


_HEAD_COLUMNS = ("specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
                 "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
#: The columns of a :class:`VehicleMotion`'s fields: specific force, angular velocity, Euler
#: angles, velocity (the last two optional in a file: NaN when missing).
_MOTION_COLUMNS = (_HEAD_COLUMNS[:3], _HEAD_COLUMNS[3:], ("roll_rad", "pitch_rad", "yaw_rad"),
                   ("vel_x_mps", "vel_y_mps"))


class Telemetry:
    """Recorded vehicle motion at the driver's head, linearly interpolated in time.

    CSV: a header row with :data:`TELEMETRY_REQUIRED` columns (any order, plus any of
    :data:`TELEMETRY_OPTIONAL`; other columns are ignored), one row per sample, strictly
    increasing ``time_s``. Lines starting with ``#`` are comments. Any missing or repeated column,
    unparsable or non-finite value (Python's ``1_000`` included) or one beyond
    :data:`TELEMETRY_MAX_ABS` is a :class:`ConfigError` naming the file, the column and the row
    (1-based line number in the file). The file is read one bounded line at a time
    (:func:`hil.config.files.iter_lines`: at most ``MAX_CSV_BYTES``, a line at most
    ``MAX_LINE_BYTES``, UTF-8 with a BOM dropped) into one array of floats.
    """

    def __init__(self, path: str | FsPath):
        self.file = str(path)
        header_line, header, cols, idx = 0, [], [], []
        values = array("d")
        lines = []          # the line number of each row
        for lineno, text in iter_lines(path, what="telemetry CSV"):
            if not text.strip() or text.lstrip().startswith("#"):
                continue
            cells = csv_fields(text, lineno, path)
            if not header_line:
                header_line, header = lineno, [h.strip() for h in cells]
                missing = [c for c in TELEMETRY_REQUIRED if c not in header]
                if missing:
                    hints = "".join(f"; '{m}'{near_miss(m, header)}" for m in missing)
                    raise ConfigError(f"line {header_line}: missing column(s) {', '.join(missing)}{hints}; found "
                                      f"{', '.join(header)}", file=self.file)
                dup = sorted({c for c in header if c and header.count(c) > 1})
                if dup:
                    raise ConfigError(f"line {header_line}: column(s) {', '.join(dup)} appear more than once; "
                                      "expected each column once", file=self.file)
                cols = [c for c in TELEMETRY_REQUIRED + TELEMETRY_OPTIONAL if c in header]
                idx = [header.index(c) for c in cols]
                continue
            if len(cells) != len(header):
                raise ConfigError(f"row at line {lineno}: expected {len(header)} values, found {len(cells)}",
                                  file=self.file)
            for c, j in zip(cols, idx):
                try:
                    val = float(cells[j])
                except ValueError:
                    val = float("nan")
                if not math.isfinite(val) or "_" in cells[j]:
                    raise ConfigError(f"column {c}, row at line {lineno}: expected a finite number, "
                                      f"found {cells[j].strip()!r}", file=self.file)
                if abs(val) > TELEMETRY_MAX_ABS:
                    raise ConfigError(f"column {c}, row at line {lineno}: expected a magnitude <= "
                                      f"{TELEMETRY_MAX_ABS:g}, found {cells[j].strip()!r}", file=self.file)
                values.append(val)
            lines.append(lineno)
        if not header_line:
            raise ConfigError("telemetry CSV is empty", file=self.file)
        if len(lines) < 2:
            raise ConfigError("telemetry needs at least 2 samples", file=self.file)
        data = np.frombuffer(values, dtype=np.float64).reshape(len(lines), len(cols))
        self.columns = {c: data[:, k] for k, c in enumerate(cols)}
        t = self.columns["time_s"]
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if bad.size:
            raise ConfigError(f"column time_s, row at line {lines[bad[0] + 1]}: time must increase strictly, "
                              f"found {t[bad[0]]} then {t[bad[0] + 1]}", file=self.file)
        self.time_s = t

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    def _col(self, names: tuple[str, ...], t_s: float, n: int) -> np.ndarray:
        if not all(c in self.columns for c in names):
            return np.full(n, np.nan)
        return np.array(interp_columns(t_s, self.time_s, [self.columns[c] for c in names]))

    def samples(self, t_s: np.ndarray) -> np.ndarray:
        """Head specific force and angular velocity at scenario times ``t_s`` (n,), as (n, 6):
        the same interpolation as :meth:`motion_at`, once for a whole time grid."""
        t = self.time_s[0] + np.asarray(t_s, float)
        return np.column_stack(interp_columns(t, self.time_s, [self.columns[c] for c in _HEAD_COLUMNS]))

    def motion_at(self, t_s: float) -> VehicleMotion:
        """Motion at scenario time ``t_s`` (0 = first sample), held beyond the ends."""
        t = self.time_s[0] + t_s
        return VehicleMotion(*(self._col(names, t, len(names)) for names in _MOTION_COLUMNS[:2]),
                             euler_rad=self._col(_MOTION_COLUMNS[2], t, 3),
                             velocity_mps=self._col(_MOTION_COLUMNS[3], t, 2))

    def motion_table(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`motion_at` for a whole time grid ``t_s`` (n,) at once, the same interpolation
        (bit for bit): specific force, angular velocity, Euler angles (each (n, 3)) and velocity
        (n, 2); the row ``i`` of each is a ``VehicleMotion``'s field at ``t_s[i]``."""
        t = self.time_s[0] + np.asarray(t_s, float)
        out = []
        for names in _MOTION_COLUMNS:
            if all(c in self.columns for c in names):
                out.append(np.column_stack(interp_columns(t, self.time_s, [self.columns[c] for c in names])))
            else:
                out.append(np.full((t.size, len(names)), np.nan))
        return tuple(out)


class NullDriver:
    """Telemetry scenarios bypass the vehicle FMU: zero inputs (the FMU, if stepped, stands still)."""

    def step(self, t_s: float, vehicle_outputs: Mapping[str, float]) -> dict[str, float]:
        return {"steering_wheel_angle_rad": 0.0, "throttle": 0.0, "brake": 0.0}


class PathDriver:
    """:class:`hil.scenario.driver.PathFollowingDriver` behind the scenario driver interface (dict out)."""

    def __init__(self, driver: PathFollowingDriver):
        self.driver = driver

    def step(self, t_s: float, vehicle_outputs: Mapping[str, float]) -> dict[str, float]:
        sw, thr, brk = self.driver.step(t_s, vehicle_outputs)
        return {"steering_wheel_angle_rad": sw, "throttle": thr, "brake": brk}


# ---------------------------------------------------------------------------------------------
# scenario files
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario file's top level (see the module docstring)."""

    name: str = ""
    description: str = ""
    kind: Literal["open_loop", "path", "telemetry", "udp"] = "open_loop"
    duration_s: float = 10.0
    initial_speed_mps: float = 0.0
    open_loop: OpenLoopSpec = field(default_factory=OpenLoopSpec)
    path: PathSpec = field(default_factory=PathSpec)
    telemetry: TelemetrySpec = field(default_factory=TelemetrySpec)
    #: ``kind = "udp"``: the live source (:mod:`hil.scenario.live_udp`; every key has a default).
    udp: UdpSpec = field(default_factory=UdpSpec)
    driver: DriverParams = field(default_factory=DriverParams)

    def __post_init__(self) -> None:
        check_range("duration_s", self.duration_s, 0.0, 36000.0, lo_open=True, unit="s")
        check_range("initial_speed_mps", self.initial_speed_mps, 0.0, 100.0, unit="m/s")
        if self.kind == "telemetry" and not self.telemetry.csv:
            raise ValueError("telemetry.csv: expected a CSV file name, found nothing")


class Scenario:
    """A loaded scenario (see :func:`load_scenario`)."""

    def __init__(self, spec: ScenarioSpec, file: str | None = None):
        self.spec = spec
        self.file = file
        self.name = spec.name
        self.description = spec.description
        self.kind = spec.kind
        self.duration_s = spec.duration_s
        self.initial_speed_mps = spec.initial_speed_mps
        self.path: Path | None = None
        self.profile: SpeedProfile | None = None
        self.extras: dict[str, Any] = {}
        self.telemetry: Telemetry | None = None
        #: ``kind = "udp"``: the live source's settings (the bench opens its socket).
        self.udp: UdpSpec | None = spec.udp if spec.kind == "udp" else None
        if spec.kind == "path":
            self.path, self.profile, self.extras = build_path(spec.path, spec.initial_speed_mps)
        elif spec.kind == "telemetry":
            base = FsPath(file).parent if file else SCENARIO_DIR
            self.telemetry = Telemetry(base / spec.telemetry.csv)
            if self.duration_s > self.telemetry.duration_s + 1e-9:
                raise ConfigError(f"expected <= the telemetry's {self.telemetry.duration_s} s, "
                                  f"found {self.duration_s} s", file=file, key="duration_s")

    def make_driver(self):
        """A fresh driver: ``step(t_s, vehicle_outputs) -> {steering_wheel_angle_rad, throttle, brake}``."""
        if self.kind == "path":
            return PathDriver(PathFollowingDriver(self.path, self.profile, self.spec.driver,
                                                  self.initial_speed_mps))
        if self.kind == "open_loop":
            return OpenLoopDriver(self.spec.open_loop, self.spec.driver, self.initial_speed_mps)
        return NullDriver()

    def motion_at(self, t_s: float) -> VehicleMotion:
        """Telemetry scenarios only: the recorded head motion at ``t_s`` (linear interpolation)."""
        if self.telemetry is None:
            raise ConfigError(f"scenario {self.name!r} is {self.kind!r}, not telemetry: its motion comes "
                              "from the vehicle FMU", file=self.file)
        return self.telemetry.motion_at(t_s)

    def preview(self, t_s: float, n: int, dt_s: float) -> list[VehicleMotion]:
        """Telemetry only: the true future, motions at t_s + (k + 1) dt_s for k = 0..n-1, as far
        as the file knows it: none beyond its last sample (the list is then shorter than ``n``;
        the cueing decides what it expects after the end, :func:`hil.cueing.references.stage_means`)."""
        if self.telemetry is None:
            raise ConfigError(f"scenario {self.name!r} is {self.kind!r}, not telemetry: its motion comes "
                              "from the vehicle FMU", file=self.file)
        end = self.telemetry.duration_s + 1e-9 * max(1.0, dt_s)
        known = max(0, min(n, int(math.floor((end - t_s) / dt_s + 1e-9))))
        return [self.motion_at(t_s + (k + 1) * dt_s) for k in range(known)]

    @property
    def offers(self) -> dict[str, bool]:
        """What this scenario can give a cueing algorithm before it happens: ``future_motion``
        (the true future head motion: telemetry from its file; open loop, whose inputs are fixed
        in advance and whose vehicle does not depend on the platform, from the vehicle model run
        ahead on them by the bench, :mod:`hil.bench.preview`), ``road`` (a road preview:
        path scenarios), ``vehicle_state`` (speed and road-wheel angle in every motion sample:
        the vehicle FMU)."""
        return {"future_motion": self.kind in ("telemetry", "open_loop"), "road": self.kind == "path",
                "vehicle_state": self.kind in ("path", "open_loop")}

    @property
    def look_ahead(self):
        """Path scenarios only: the road ahead (:class:`hil.scenario.road_preview.RoadPreview`:
        path, speed profile, driver; picklable), one object per scenario."""
        from hil.scenario import road_preview

        if self.path is None or self.profile is None:
            raise ConfigError(f"scenario {self.name!r} is {self.kind!r}: only path scenarios have a road "
                              "preview", file=self.file)
        got = self.__dict__.get("_road_preview")
        if got is None:
            got = self.__dict__["_road_preview"] = road_preview.RoadPreview(self.path, self.profile, self.spec.driver)
        return got

    def road_preview(self, s_m: float, speed_mps: float, n: int, dt_s: float, *, t_s: float = 0.0,
                     driver=None) -> list[VehicleMotion]:
        """Path scenarios only: the head motion the road ahead implies at t + (k + 1) dt_s,
        k = 0..n-1, from the vehicle's current arc length ``s_m`` and speed (a point mass under
        the driver's speed law, :func:`hil.scenario.road_preview.road_preview`); never the vehicle
        model's future. ``driver``: the run's :class:`~hil.scenario.driver.PathFollowingDriver`,
        whose speed plan (the next stop, the dwell, the drive-off ramp) and integral carry on."""
        from hil.scenario import road_preview

        road = self.look_ahead
        if driver is not None:
            state = road_preview.RoadState.of(driver, speed_mps, t_s)
            return road.preview(road_preview.RoadState((t_s, s_m, *state[2:])), n, dt_s)
        return road_preview.road_preview(self.path, self.profile, s_m, speed_mps, n, dt_s, driver=road.driver,
                                      curvature=road.curvature(speed_mps), t_s=t_s)


def scenario_path(path_or_name: str | FsPath) -> FsPath:
    """A scenario name (file stem in configs/scenarios/) or a path to a TOML file."""
    p = FsPath(path_or_name)
    if p.suffix == ".toml" or p.exists():
        return p
    candidate = SCENARIO_DIR / f"{p.name}.toml"
    if candidate.exists():
        return candidate
    names = [f.stem for f in SCENARIO_DIR.glob("*.toml")]
    raise ConfigError(f"unknown scenario {str(path_or_name)!r}{near_miss(str(path_or_name), names)}; "
                      f"shipped: {', '.join(sorted(names))}", key="run.scenario")


def load_scenario(path_or_name: str | FsPath) -> Scenario:
    """Load a scenario by name or path; bad keys or values raise :class:`ConfigError`."""
    path = scenario_path(path_or_name)
    data = load_toml(path)
    data.setdefault("name", path.stem)
    kind = data.get("kind", "open_loop")
    if isinstance(kind, str) and kind in ("open_loop", "path", "telemetry") and kind not in data:
        raise ConfigError(f"kind = {kind!r} needs a [{kind}] table", file=str(path), key=kind)
    spec = from_dict(ScenarioSpec, data, file=str(path))
    return Scenario(spec, file=str(path))


def list_scenarios() -> list[tuple[str, str, float]]:
    """(name, description, duration_s) of every shipped scenario, sorted by name."""
    out = []
    for f in sorted(SCENARIO_DIR.glob("*.toml")):
        spec = from_dict(ScenarioSpec, {"name": f.stem, **load_toml(f)}, file=str(f))
        out.append((spec.name, spec.description, spec.duration_s))
    return out


# ---------------------------------------------------------------------------------------------
# the shipped example telemetry (a documented generator, so the CSV can be rebuilt)
# ---------------------------------------------------------------------------------------------
EXAMPLE_TELEMETRY = SCENARIO_DIR / "data" / "telemetry_example.csv"


def synthesize_example_telemetry(rate_hz: float = 50.0, duration_s: float = 12.0) -> tuple[list[str], np.ndarray]:
    """Head motion of a kinematic bicycle driven through ``slalom.toml`` by the path driver.

    Model (integer ticks at 1 kHz, sampled at ``rate_hz``): kinematic bicycle (L = 2.85 m,
    lr = 1.5 m, i_s = 16), longitudinal a = 3.6 throttle - 8.5 brake - (0.15 + 0.0005 v^2);
    body roll phi = -k_phi a_y and pitch theta = +k_theta a_x (roll gradient 0.009 rad/(m/s^2),
    pitch 0.004 rad/(m/s^2)) through first-order lags of 0.2 s and 0.15 s. Specific force in body
    axes f = a - g with g_body = (-g sin(theta), g cos(theta) sin(phi), g cos(theta) cos(phi));
    angular velocity (p, q, r) ~ (phi', theta', psi') (small angles). Returns (header, rows of
    shape (n, 12)).
    """
    sc = load_scenario("slalom")
    drv = sc.make_driver()
    dt, every = 0.001, int(round(1.0 / (rate_hz * 0.001)))
    L, lr = 2.85, 1.5
    x, y = sc.path.point(0.0)
    psi, v, r = sc.path.heading(0.0), sc.initial_speed_mps, 0.0
    phi = theta = 0.0
    ax = ay = 0.0
    rows = []
    for k in range(int(round(duration_s / dt)) + 1):
        t = k * dt
        if k % 10 == 0:  # driver at 100 Hz
            u = drv.step(t, {"pos_x_m": x, "pos_y_m": y, "yaw_rad": psi, "speed_mps": v, "yaw_rate_radps": r})
        delta = u["steering_wheel_angle_rad"] / 16.0
        beta = math.atan(lr * math.tan(delta) / L)
        r = v * math.cos(beta) * math.tan(delta) / L
        ax = 3.6 * u["throttle"] - 8.5 * u["brake"] - (0.15 + 0.0005 * v * v)
        ay = v * r
        dphi = (-0.009 * ay - phi) / 0.2
        dtheta = (0.004 * ax - theta) / 0.15
        if k % every == 0:
            f = (ax + G_MPS2 * math.sin(theta), ay - G_MPS2 * math.cos(theta) * math.sin(phi),
                 -G_MPS2 * math.cos(theta) * math.cos(phi))
            rows.append([t, *f, dphi, dtheta, r, phi, theta, psi, v * math.cos(beta), v * math.sin(beta)])
        x += v * math.cos(psi + beta) * dt
        y += v * math.sin(psi + beta) * dt
        psi += r * dt
        v = max(v + ax * dt, 0.0)
        phi += dphi * dt
        theta += dtheta * dt
    header = list(TELEMETRY_REQUIRED + TELEMETRY_OPTIONAL)
    return header, np.array(rows)


def example_telemetry_text() -> str:
    """The CSV text of :func:`synthesize_example_telemetry` (what the shipped file contains)."""
    header, rows = synthesize_example_telemetry()
    lines = ["# Synthetic head motion: kinematic bicycle through slalom.toml, see",
             "# hil.scenario.scenarios.synthesize_example_telemetry. Frame E, SI units, x fwd, y right, z down.",
             ",".join(header)]
    lines += [",".join(f"{v:.6g}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def write_example_telemetry(path: str | FsPath = EXAMPLE_TELEMETRY) -> FsPath:
    """(Re)write the shipped example telemetry CSV; returns its path."""
    path = FsPath(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(example_telemetry_text())
    return path
