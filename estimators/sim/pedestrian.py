"""Pedestrian truth trajectory: route of legs → continuous gait → sampled hip kinematics.

Public API::

    simulate_walk(settings: WalkSettings, rng: numpy.random.Generator,
                  route: Sequence[Leg] | None = None) -> WalkTruth
    random_route(settings, rng) -> list[Leg]

A walk starts with ``rest_s`` (≈ 10 s) standing still and a full turn on the spot
(``calibration_turn_deg`` = 360°, the magnetometer calibration manoeuvre of the thesis, §4.2),
then follows ``route`` (or a random route filling ``duration_s``): walking legs with a heading
change at their start (speeds 0.6–2.0 m/s), stops, turns on the spot and stairs (one floor
≈ 4 m climbed in ≈ 10 s, two half flights with a 180° landing turn). Gait per
:mod:`estimators.sim.gait` (two walker profiles). Time in seconds from the scenario start;
positions in curvilinear NED metres about the scenario origin (:mod:`estimators.earth`).

:class:`WalkTruth` (arrays over the ``N`` samples at ``rate_hz``):
``time_s`` (N,), ``pos_ned_m``/``vel_ned_mps``/``acc_ned_mps2`` (N, 3) of the hip (pelvis
centre), ``path_pos_ned_m`` (N, 3) the smooth path without the gait oscillation,
``walking_heading_rad`` (N,) direction of travel (azimuth from north, unwrapped),
``speed_mps`` (N,) along-path horizontal speed, ``step_freq_hz``, ``step_phase_rad`` (N,),
``step_times_s`` (M,) heel strikes, ``floor`` (N,) int (0 = start floor), ``is_walking`` (N,)
bool, ``segments`` (list of (start_s, end_s, kind)), ``kinematics`` (the continuous-time
:class:`~estimators.sim.gait.GaitKinematics` the placements evaluate between samples).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid

from .gait import GaitKinematics, SmoothProfile, WalkerProfile, walker_profile


@dataclass(frozen=True)
class Leg:
    """One element of a route.

    ``kind``: ``"walk"`` (turn by ``turn_deg`` while setting off, then ``distance_m`` at
    ``speed_mps``), ``"stop"`` (stand for ``duration_s``), ``"turn"`` (turn ``turn_deg`` on the spot
    in ``duration_s``), ``"stairs"`` (``floors`` up (> 0) or down (< 0)).
    """

    kind: str
    distance_m: float = 0.0
    speed_mps: float = 1.3
    turn_deg: float = 0.0
    duration_s: float = 0.0
    floors: int = 0


@dataclass
class WalkSettings:
    """Settings of a pedestrian truth trajectory (section ``walk``)."""

    rate_hz: float = 100.0
    """Sample rate of the truth (Hz) — the IMU rate (100, 50 or 25 Hz)."""
    duration_s: float = 780.0
    """Duration of the walk (s); 13 min as the thesis's 1 km pocket walk."""
    walker: str = "A"
    """Walker gait profile: ``"A"`` or ``"B"`` (different step-length/frequency relations)."""
    rest_s: float = 10.0
    """Initial standing still (s), for the static alignment."""
    calibration_turn_deg: float = 360.0
    """Turn on the spot after the rest (deg; magnetometer calibration manoeuvre), 0 = none."""
    calibration_turn_s: float = 12.0
    """Duration of the calibration turn (s)."""
    post_calibration_rest_s: float = 2.0
    """Standing still after the calibration turn (s)."""
    initial_heading_deg: float | None = None
    """Initial facing direction (deg from north); None = uniform random draw."""
    speed_mean_mps: float = 1.3
    """Mean walking speed of the random route (m/s)."""
    speed_std_mps: float = 0.3
    """Leg-to-leg speed standard deviation (m/s)."""
    speed_min_mps: float = 0.6
    """Minimum walking speed (m/s)."""
    speed_max_mps: float = 2.0
    """Maximum walking speed (m/s)."""
    leg_length_min_m: float = 20.0
    """Minimum leg length of the random route (m)."""
    leg_length_max_m: float = 120.0
    """Maximum leg length of the random route (m)."""
    turn_min_deg: float = 20.0
    """Smallest heading change between random legs (deg)."""
    turn_max_deg: float = 150.0
    """Largest heading change between random legs (deg)."""
    stop_probability: float = 0.15
    """Probability of a stop after a random leg."""
    stop_min_s: float = 3.0
    """Shortest stop (s)."""
    stop_max_s: float = 20.0
    """Longest stop (s)."""
    stairs_floors: int = 0
    """Number of floor changes in the random route (alternately up and down)."""
    floor_height_m: float = 4.0
    """Height of one floor (m)."""
    stairs_vertical_speed_mps: float = 0.45
    """Vertical speed on the stairs (m/s): 4 m in ≈ 10 s."""
    stairs_horizontal_speed_mps: float = 0.5
    """Horizontal speed on the stairs (m/s)."""
    stairs_step_freq_hz: float = 1.9
    """Step frequency on the stairs (Hz)."""
    speed_change_accel_mps2: float = 0.8
    """Peak acceleration when changing pace or starting/stopping (m/s²)."""
    turn_rate_dps: float = 60.0
    """Mean turn rate of a heading change while walking (deg/s)."""


@dataclass
class WalkTruth:
    """Sampled pedestrian truth; see the module docstring for the fields and units."""

    time_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    path_pos_ned_m: np.ndarray
    walking_heading_rad: np.ndarray
    speed_mps: np.ndarray
    step_freq_hz: np.ndarray
    step_phase_rad: np.ndarray
    step_times_s: np.ndarray
    floor: np.ndarray
    is_walking: np.ndarray
    segments: list[tuple[float, float, str]]
    kinematics: GaitKinematics
    walker: WalkerProfile
    rate_hz: float
    path_vel_ned_mps: np.ndarray = field(repr=False, default=None)
    path_acc_ned_mps2: np.ndarray = field(repr=False, default=None)


def random_route(settings: WalkSettings, rng: np.random.Generator) -> list[Leg]:
    """Random legs (walks with turns, stops, ``stairs_floors`` floor changes) long enough to fill
    ``settings.duration_s`` after the start manoeuvre."""
    s = settings
    legs: list[Leg] = []
    budget = s.duration_s - s.rest_s - s.calibration_turn_s - s.post_calibration_rest_s
    t = 0.0
    stairs_left = s.stairs_floors
    direction = 1
    n_legs_est = max(1, int(budget / 60.0))
    stairs_at = set(rng.choice(np.arange(1, n_legs_est + 1), size=min(stairs_left, n_legs_est),
                               replace=False).tolist()) if stairs_left else set()
    i = 0
    while t < budget + 5.0:
        i += 1
        speed = float(np.clip(rng.normal(s.speed_mean_mps, s.speed_std_mps), s.speed_min_mps,
                              s.speed_max_mps))
        dist = float(rng.uniform(s.leg_length_min_m, s.leg_length_max_m))
        turn = float(rng.uniform(s.turn_min_deg, s.turn_max_deg) * rng.choice([-1.0, 1.0]))
        legs.append(Leg("walk", distance_m=dist, speed_mps=speed, turn_deg=turn if i > 1 else 0.0))
        t += dist / speed + 2.0
        if i in stairs_at and stairs_left:
            legs.append(Leg("stairs", floors=direction))
            direction = -direction
            stairs_left -= 1
            t += s.floor_height_m / s.stairs_vertical_speed_mps + 6.0
        if rng.uniform() < s.stop_probability:
            dur = float(rng.uniform(s.stop_min_s, s.stop_max_s))
            legs.append(Leg("stop", duration_s=dur))
            t += dur + 2.0
    return legs


class _Planner:
    """Sequential timeline of speed / heading / vertical-speed / frequency-boost transitions."""

    def __init__(self, settings: WalkSettings, heading0: float):
        self.s = settings
        self.t = 0.0
        self.v = 0.0
        self.speed = SmoothProfile(0.0)
        self.heading = SmoothProfile(heading0)
        self.vz = SmoothProfile(0.0)
        self.boost = SmoothProfile(0.0)
        self.segments: list[tuple[float, float, str]] = []
        self.heading_free_at = 0.0
        self.speed_free_at = 0.0

    def _speed_to(self, v_new: float, t0: float) -> float:
        dv = v_new - self.v
        if abs(dv) < 1e-9:
            return t0
        dur = max(1.0, 1.875 * abs(dv) / self.s.speed_change_accel_mps2)
        t0 = max(t0, self.speed_free_at)
        end = self.speed.add(t0, dur, dv)
        self.speed_free_at = end
        self.v = v_new
        return end

    def _turn(self, turn_rad: float, t0: float, dur: float) -> float:
        if abs(turn_rad) < 1e-12:
            return t0
        t0 = max(t0, self.heading_free_at)
        end = self.heading.add(t0, dur, turn_rad)
        self.heading_free_at = end
        return end

    def rest(self, dur: float, kind: str = "stop") -> None:
        if self.v > 0:
            self.t = self._speed_to(0.0, self.t)
        self.segments.append((self.t, self.t + dur, kind))
        self.t += dur

    def turn_in_place(self, turn_deg: float, dur: float, kind: str = "turn") -> None:
        if self.v > 0:
            self.t = self._speed_to(0.0, self.t)
        end = self._turn(np.deg2rad(turn_deg), self.t, dur)
        self.segments.append((self.t, end, kind))
        self.t = end

    def walk(self, dist: float, speed: float, turn_deg: float) -> None:
        s = self.s
        t0 = self.t
        v_prev = self.v
        turn_dur = max(1.0, abs(turn_deg) / s.turn_rate_dps)
        turn_end = self._turn(np.deg2rad(turn_deg), t0, turn_dur)
        acc_end = self._speed_to(speed, t0)
        dist_acc = (acc_end - t0) * 0.5 * (v_prev + speed)
        cruise = max(0.0, dist - dist_acc) / speed
        self.t = max(acc_end + cruise, turn_end)
        self.segments.append((t0, self.t, "walk"))

    def stairs(self, floors: int) -> None:
        s = self.s
        up = 1.0 if floors > 0 else -1.0
        for _ in range(abs(floors)):
            t0 = self.t
            self.t = self._speed_to(s.stairs_horizontal_speed_mps, self.t)
            f_rel = walker_profile(s.walker).step_frequency_hz(s.stairs_horizontal_speed_mps)
            boost = s.stairs_step_freq_hz - float(f_rel)
            for half in range(2):
                rise = 0.5 * s.floor_height_m
                ramp = 1.0
                hold = rise / s.stairs_vertical_speed_mps - ramp
                self.boost.add(self.t, ramp, boost)
                self.vz.add(self.t, ramp, up * s.stairs_vertical_speed_mps)
                self.t += ramp + hold
                self.vz.add(self.t, ramp, -up * s.stairs_vertical_speed_mps)
                self.boost.add(self.t, ramp, -boost)
                self.t += ramp
                if half == 0:
                    self.t = self._turn(np.pi, self.t, 2.5)
            self.segments.append((t0, self.t, "stairs_up" if up > 0 else "stairs_down"))


def _random_sines(profile: SmoothProfile, rng, amplitude: float, fmin: float, fmax: float, n=3):
    for _ in range(n):
        profile.add_sine(amplitude / np.sqrt(n) * rng.uniform(0.5, 1.5), rng.uniform(fmin, fmax),
                         rng.uniform(0.0, 2.0 * np.pi))
    return profile


def build_gait(settings: WalkSettings, rng: np.random.Generator, route: Sequence[Leg] | None):
    """Continuous-time gait (:class:`GaitKinematics`) and segments for a route."""
    s = settings
    walker = walker_profile(s.walker)
    heading0 = (
        rng.uniform(-np.pi, np.pi) if s.initial_heading_deg is None
        else np.deg2rad(s.initial_heading_deg)
    )
    if route is None:
        route = random_route(s, rng)
    plan = _Planner(s, heading0)
    plan.rest(s.rest_s, "rest")
    if s.calibration_turn_deg:
        plan.turn_in_place(s.calibration_turn_deg, s.calibration_turn_s, "calibration_turn")
        plan.rest(s.post_calibration_rest_s, "rest")
    for leg in route:
        if plan.t > s.duration_s:
            break
        if leg.kind == "walk":
            plan.walk(leg.distance_m, leg.speed_mps, leg.turn_deg)
        elif leg.kind == "stop":
            plan.rest(leg.duration_s, "stop")
        elif leg.kind == "turn":
            plan.turn_in_place(leg.turn_deg, leg.duration_s)
        elif leg.kind == "stairs":
            plan.stairs(leg.floors)
        else:
            raise ValueError(f"unknown leg kind {leg.kind!r}")
    wander = _random_sines(SmoothProfile(0.0), rng, np.deg2rad(walker.heading_wander_deg),
                           0.02, 0.12)
    freq_mod = _random_sines(SmoothProfile(0.0), rng, walker.frequency_variability, 0.02, 0.2)
    amp_mod = tuple(
        _random_sines(SmoothProfile(0.0), rng, walker.amplitude_variability, 0.05, 0.4)
        for _ in range(3)
    )
    kin = GaitKinematics(walker, plan.speed, plan.heading, plan.vz, plan.boost, wander, freq_mod,
                         amp_mod)
    return kin, plan.segments


def _step_times(kin: GaitKinematics, t: np.ndarray) -> np.ndarray:
    """Heel-strike times: crossings of φ = 2πk while walking (refined by linear interpolation)."""
    cycles = kin.step_phase_rad(t) / (2.0 * np.pi)
    k = np.floor(cycles)
    idx = np.nonzero(np.diff(k) > 0)[0]
    frac = (k[idx + 1] - cycles[idx]) / (cycles[idx + 1] - cycles[idx])
    times = t[idx] + frac * (t[idx + 1] - t[idx])
    return times[kin.speed(times) > 0.3]


def five_point_derivatives(func, t: np.ndarray, h_s: float = 1e-3):
    """Value, first and second time derivatives of ``func(t) -> (..., k)`` by 5-point central
    stencils (errors O(h⁴): < 1e-6 relative for motion below 30 Hz)."""
    f = [func(t + j * h_s) for j in (-2, -1, 0, 1, 2)]
    d1 = (f[0] - 8.0 * f[1] + 8.0 * f[3] - f[4]) / (12.0 * h_s)
    d2 = (-f[0] + 16.0 * f[1] - 30.0 * f[2] + 16.0 * f[3] - f[4]) / (12.0 * h_s**2)
    return f[2], d1, d2


def rotate_w_to_ned(heading_rad, vec_w):
    """Rotate walking-frame vectors (..., 3) into NED about the vertical by the heading."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    out = np.empty(np.shape(vec_w))
    out[..., 0] = c * vec_w[..., 0] - s * vec_w[..., 1]
    out[..., 1] = s * vec_w[..., 0] + c * vec_w[..., 1]
    out[..., 2] = vec_w[..., 2]
    return out


def path_kinematics(kin: GaitKinematics, t: np.ndarray):
    """Smooth-path velocity and acceleration (N, 3) in NED, exact from the profiles."""
    v0, v1 = kin.speed(t), kin.speed(t, 1)
    p0, p1 = kin.walking_heading(t), kin.walking_heading(t, 1)
    c, s = np.cos(p0), np.sin(p0)
    vel = np.stack([v0 * c, v0 * s, -kin.height_m(t, 1)], axis=-1)
    acc = np.stack([v1 * c - v0 * p1 * s, v1 * s + v0 * p1 * c, -kin.height_m(t, 2)], axis=-1)
    return vel, acc


def simulate_walk(
    settings: WalkSettings, rng: np.random.Generator, route: Sequence[Leg] | None = None
) -> WalkTruth:
    """Sampled pedestrian truth (hip kinematics, walking direction, steps, floor)."""
    s = settings
    kin, segments = build_gait(s, rng, route)
    n = int(round(s.duration_s * s.rate_hz))
    t = np.arange(n) / s.rate_hz
    vel_path, acc_path = path_kinematics(kin, t)
    pos_path = cumulative_trapezoid(vel_path, t, axis=0, initial=0.0)
    pos_path[:, 2] = -kin.height_m(t)

    def hip_ned(tt):
        return rotate_w_to_ned(kin.walking_heading(tt), kin.hip_offset_w_m(tt))

    off, off_d1, off_d2 = five_point_derivatives(hip_ned, t)
    heights = kin.height_m(t)
    return WalkTruth(
        time_s=t,
        pos_ned_m=pos_path + off,
        vel_ned_mps=vel_path + off_d1,
        acc_ned_mps2=acc_path + off_d2,
        path_pos_ned_m=pos_path,
        walking_heading_rad=kin.walking_heading(t),
        speed_mps=kin.speed(t),
        step_freq_hz=kin.step_frequency_hz(t),
        step_phase_rad=kin.step_phase_rad(t),
        step_times_s=_step_times(kin, t),
        floor=np.rint(heights / s.floor_height_m).astype(np.int64),
        is_walking=kin.speed(t) > 0.05,
        segments=segments,
        kinematics=kin,
        walker=kin.walker,
        rate_hz=s.rate_hz,
        path_vel_ned_mps=vel_path,
        path_acc_ned_mps2=acc_path,
    )
