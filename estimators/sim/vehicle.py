"""Land-vehicle truth on urban streets, with an IMU misaligned to the car and vibration.

Public API::

    simulate_drive(settings: DriveSettings, rng, lat0_rad: float, h0_m: float) -> DriveTruth

Route (random, THESIS_NOTES §5.2, the thesis's 4.5 km / 15 min Toulouse drive): ``rest_s`` at
rest (alignment), then blocks of 80–300 m between intersections at a cruise speed of
40–60 km/h; at an intersection the car goes straight, turns ±90° at ≈ 20 km/h, or stops (traffic
light, 10–60 s). Speed changes peak at 1.5–3 m/s² (random per manoeuvre). Road grade changes
during cruising (``terrain = "flat"``: σ 0.5 %, ``"hilly"``: σ 6 %, |grade| ≤ 12 %). The body
pitches with longitudinal acceleration and rolls outward in turns (suspension). The IMU is
mounted with a fixed random misalignment of a few degrees (``misalignment_std_deg`` per axis,
unknown to the estimators) at a lever arm from the rear-axle reference point, and sees engine/road
vibration (sinusoids at 8–30 Hz, angular and linear, growing with speed).

:class:`DriveTruth`: ``time_s`` (N,), car reference point ``pos_ned_m``/``vel_ned_mps``/
``acc_ned_mps2`` (N, 3), ``heading_rad`` (car yaw, unwrapped), ``pitch_rad``/``roll_rad`` (car
body), ``road_grade`` (N,) (rise/run), ``speed_mps`` (N,), ``is_stopped`` (N,) bool,
``misalignment_quat_wxyz`` (4,) IMU→car rotation, ``lever_arm_car_m`` (3,), ``segments``
((start_s, end_s, kind), ...) and ``device`` — the IMU's
:class:`~estimators.sim.placement.DeviceTruth` (attitude body→NED, angular rate FRD, specific
force FRD, device position/velocity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from estimators.frames import euler_zyx_to_quat, quat_multiply, quat_rotate, rotvec_to_quat

from .gait import SmoothProfile
from .placement import DeviceTruth, _qx, _qy, _qz, device_truth_from_functions


@dataclass
class DriveSettings:
    """Settings of the land-vehicle truth (section ``drive``)."""

    rate_hz: float = 100.0
    """Truth / IMU sample rate (Hz); the thesis's drive used 25 Hz."""
    duration_s: float = 900.0
    """Duration (s): 15 min as the thesis's urban drive."""
    rest_s: float = 10.0
    """Initial standstill (s)."""
    initial_heading_deg: float | None = None
    """Initial heading (deg from north); None = random."""
    speed_min_kmh: float = 40.0
    """Lowest cruise speed (km/h)."""
    speed_max_kmh: float = 60.0
    """Highest cruise speed (km/h)."""
    turn_speed_kmh: float = 20.0
    """Speed through a 90° turn (km/h)."""
    turn_radius_m: float = 12.0
    """Radius of an intersection turn (m)."""
    accel_min_mps2: float = 1.5
    """Smallest peak acceleration of a speed change (m/s²)."""
    accel_max_mps2: float = 3.0
    """Largest peak acceleration/deceleration of a speed change (m/s²)."""
    block_min_m: float = 80.0
    """Shortest block between intersections (m)."""
    block_max_m: float = 300.0
    """Longest block (m)."""
    turn_probability: float = 0.45
    """Probability of a 90° turn at an intersection."""
    stop_probability: float = 0.4
    """Probability of a stop at an intersection."""
    stop_min_s: float = 10.0
    """Shortest stop (s)."""
    stop_max_s: float = 60.0
    """Longest stop (s)."""
    terrain: str = "flat"
    """``"flat"`` or ``"hilly"`` road grade."""
    grade_std_flat: float = 0.005
    """Road grade std on flat terrain (rise/run)."""
    grade_std_hilly: float = 0.06
    """Road grade std on hilly terrain (rise/run)."""
    grade_max: float = 0.12
    """Largest |grade| (rise/run)."""
    pitch_per_accel_deg: float = 0.4
    """Body pitch per m/s² of longitudinal acceleration (deg; nose up when accelerating)."""
    roll_per_lateral_accel_deg: float = 0.5
    """Body roll per m/s² of lateral acceleration (deg; outward)."""
    misalignment_std_deg: float = 2.0
    """Std of the fixed IMU→car misalignment about each axis (deg)."""
    lever_arm_car_m: tuple[float, float, float] = (1.2, 0.0, -0.5)
    """IMU position from the rear-axle reference point, car FRD axes (m)."""
    vibration_accel_mps2: float = 0.3
    """Linear vibration amplitude per axis at 50 km/h (m/s²)."""
    vibration_rate_dps: float = 0.3
    """Angular vibration rate amplitude per axis at 50 km/h (deg/s)."""
    vibration_idle_fraction: float = 0.15
    """Vibration level with the engine idling at rest, as a fraction of the 50 km/h level."""


@dataclass
class DriveTruth:
    """Sampled vehicle truth; fields and units in the module docstring."""

    time_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    heading_rad: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    road_grade: np.ndarray
    speed_mps: np.ndarray
    is_stopped: np.ndarray
    misalignment_quat_wxyz: np.ndarray
    lever_arm_car_m: np.ndarray
    segments: list[tuple[float, float, str]]
    device: DeviceTruth


def _plan(s: DriveSettings, rng):
    speed = SmoothProfile(0.0)
    heading = SmoothProfile(
        rng.uniform(-np.pi, np.pi) if s.initial_heading_deg is None
        else np.deg2rad(s.initial_heading_deg))
    grade_std = s.grade_std_hilly if s.terrain == "hilly" else s.grade_std_flat
    if s.terrain not in ("flat", "hilly"):
        raise ValueError(f"unknown terrain {s.terrain!r}")
    grade = SmoothProfile(float(np.clip(rng.normal(0, grade_std), -s.grade_max, s.grade_max)))
    segments = [(0.0, s.rest_s, "rest")]
    t = s.rest_s
    v = 0.0

    def speed_to(t0, v_new):
        nonlocal v
        if abs(v_new - v) < 1e-9:
            return t0, 0.0
        a_peak = rng.uniform(s.accel_min_mps2, s.accel_max_mps2)
        dur = max(1.5, 1.875 * abs(v_new - v) / a_peak)
        end = speed.add(t0, dur, v_new - v)
        dist = dur * 0.5 * (v + v_new)
        v = v_new
        return end, dist

    while t < s.duration_s:
        cruise = rng.uniform(s.speed_min_kmh, s.speed_max_kmh) / 3.6
        block = rng.uniform(s.block_min_m, s.block_max_m)
        t_start = t
        t, d_acc = speed_to(t, cruise)
        # decide the manoeuvre at the end of the block
        r = rng.uniform()
        kind = "turn" if r < s.turn_probability else (
            "stop" if r < s.turn_probability + s.stop_probability else "straight")
        v_end = {"turn": s.turn_speed_kmh / 3.6, "stop": 0.0, "straight": cruise}[kind]
        dec_dist = 0.0
        if kind != "straight":
            a_dec = 0.5 * (s.accel_min_mps2 + s.accel_max_mps2)
            dec_dur = max(1.5, 1.875 * abs(cruise - v_end) / a_dec)
            dec_dist = dec_dur * 0.5 * (cruise + v_end)
        cruise_time = max(2.0, (block - d_acc - dec_dist) / cruise)
        # grade change during the cruise
        g_dur = min(8.0, 0.8 * cruise_time)
        new_grade = float(np.clip(rng.normal(0, grade_std), -s.grade_max, s.grade_max))
        grade.add(t + 0.1 * cruise_time, g_dur, new_grade - grade.final_value())
        t += cruise_time
        if kind == "turn":
            t, _ = speed_to(t, v_end)
            turn_dur = 0.5 * np.pi * s.turn_radius_m / v_end * 1.2
            heading.add(t, turn_dur, rng.choice([-1.0, 1.0]) * np.pi / 2
                        + np.deg2rad(rng.normal(0.0, 5.0)))
            t += turn_dur
        elif kind == "stop":
            t, _ = speed_to(t, 0.0)
            dur = rng.uniform(s.stop_min_s, s.stop_max_s)
            segments.append((t_start, t, "drive"))
            segments.append((t, t + dur, "stop"))
            t += dur
            continue
        segments.append((t_start, t, "drive"))
    return speed, heading, grade, segments


def _vibration(rng, n_per_axis=3):
    """Random vibration sinusoids: frequencies (3, n) Hz, phases (3, n), unit weights (3, n)."""
    freqs = rng.uniform(8.0, 30.0, (3, n_per_axis))
    phases = rng.uniform(0.0, 2.0 * np.pi, (3, n_per_axis))
    weights = rng.uniform(0.5, 1.5, (3, n_per_axis))
    return freqs, phases, weights / np.sqrt(np.sum(weights**2, axis=1, keepdims=True))


def simulate_drive(
    settings: DriveSettings, rng: np.random.Generator, lat0_rad: float, h0_m: float
) -> DriveTruth:
    """Sampled land-vehicle truth and its IMU's device truth (module docstring)."""
    s = settings
    speed, heading, grade, segments = _plan(s, rng)
    mis = euler_zyx_to_quat(*(np.deg2rad(s.misalignment_std_deg) * rng.standard_normal(3)))
    lever = np.asarray(s.lever_arm_car_m, dtype=float)
    lin_f, lin_p, lin_w = _vibration(rng)
    ang_f, ang_p, ang_w = _vibration(rng)
    v_ref = 50.0 / 3.6

    def level(t):
        return s.vibration_idle_fraction + (1.0 - s.vibration_idle_fraction) * speed(t) / v_ref

    def car_angles(t):
        pitch = np.arctan(grade(t)) + np.deg2rad(s.pitch_per_accel_deg) * speed(t, 1)
        roll = -np.deg2rad(s.roll_per_lateral_accel_deg) * speed(t) * heading(t, 1)
        return heading(t), pitch, roll

    def sines(t, f, p, w, amp_of_deriv, order_to_disp):
        # displacement-like signal whose `order_to_disp`-th derivative has amplitude amp_of_deriv
        out = np.empty(np.shape(t) + (3,))
        for ax in range(3):
            om = 2.0 * np.pi * f[ax]
            out[..., ax] = np.sum(
                (w[ax] * amp_of_deriv / om**order_to_disp)
                * np.sin(np.multiply.outer(t, om) + p[ax]), axis=-1)
        return out * level(t)[..., None]

    def car_quat(t):
        yaw, pitch, roll = car_angles(t)
        return quat_multiply(quat_multiply(_qz(yaw), _qy(pitch)), _qx(roll))

    def quat_fn(t):
        vib = rotvec_to_quat(sines(t, ang_f, ang_p, ang_w, np.deg2rad(s.vibration_rate_dps), 1))
        return quat_multiply(quat_multiply(car_quat(t), vib), mis)

    def offset_fn(t):
        disp = sines(t, lin_f, lin_p, lin_w, s.vibration_accel_mps2, 2)
        return quat_rotate(car_quat(t), lever + disp)

    n = int(round(s.duration_s * s.rate_hz))
    t = np.arange(n) / s.rate_hz
    v0, v1 = speed(t), speed(t, 1)
    psi, psi1 = heading(t), heading(t, 1)
    gr, gr1 = grade(t), grade(t, 1)
    th = np.arctan(gr)
    th1 = gr1 / (1.0 + gr**2)
    cp, sp, cy, sy = np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    vel = np.stack([v0 * cp * cy, v0 * cp * sy, -v0 * sp], axis=-1)
    acc = np.stack(
        [
            v1 * cp * cy - v0 * (sp * th1 * cy + cp * sy * psi1),
            v1 * cp * sy - v0 * (sp * th1 * sy - cp * cy * psi1),
            -v1 * sp - v0 * cp * th1,
        ],
        axis=-1,
    )
    pos = cumulative_trapezoid(vel, t, axis=0, initial=0.0)
    device = device_truth_from_functions(t, quat_fn, offset_fn, pos, vel, acc, lat0_rad, h0_m)
    device.pose = np.zeros(n, np.int8)
    device.pose_names = ("car",)
    yaw, pitch, roll = car_angles(t)
    return DriveTruth(
        time_s=t, pos_ned_m=pos, vel_ned_mps=vel, acc_ned_mps2=acc, heading_rad=yaw,
        pitch_rad=pitch, roll_rad=roll, road_grade=gr, speed_mps=v0, is_stopped=v0 < 0.01,
        misalignment_quat_wxyz=mis, lever_arm_car_m=lever, segments=segments, device=device,
    )
