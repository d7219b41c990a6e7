"""Synthetic walking signals with known truth for the pedestrian (PNS) tests.

Gait model (inverted pendulum, the convention documented in ``estimators.pedestrian
.dead_reckoning``): step phase ``φ = 2π∫f dt``, heel strikes at ``φ = π + 2πk``;
vertical (up) acceleration ``A_v·(−cos φ) + 0.35·A_v·cos(2φ + 0.4)``, forward acceleration
``A_f·sin φ + 0.3·A_f·sin(2φ + 0.7)`` (forward leads vertical by a quarter step), lateral sway
``A_l·sin(φ/2)`` at the stride frequency. Amplitudes grow with the step frequency; the walking
speed is ``v = L(f)·f`` with step length ``L = L0 + L1·f`` (walker profile). The device sits at the
trunk (no lever arm); its attitude is the walking azimuth plus a device-to-walking offset, a tilt,
an optional swing at the stride frequency and optional device moves (offset/tilt changes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators import frames

GRAVITY_MPS2 = 9.80665


@dataclass
class WalkSignal:
    sample_rate_hz: float
    time_s: np.ndarray
    specific_force_frd_mps2: np.ndarray  # (N, 3) measured, noisy
    quat_b2n_wxyz: np.ndarray  # (N, 4) true device attitude
    accel_norm_mps2: np.ndarray
    step_freq_hz: np.ndarray
    speed_mps: np.ndarray
    walking: np.ndarray
    step_times_s: np.ndarray
    walking_azimuth_rad: np.ndarray
    device_heading_rad: np.ndarray
    offset_rad: np.ndarray  # walking azimuth − device heading
    north_m: np.ndarray
    east_m: np.ndarray
    move_times_s: np.ndarray


def _smooth_steps(t, times, values, ramp_s, initial):
    """Piecewise-constant profile with raised-cosine ramps of ``ramp_s`` at each change time."""
    out = np.full_like(t, float(initial))
    prev = float(initial)
    for tc, val in zip(times, values, strict=True):
        u = np.clip((t - tc) / ramp_s, 0.0, 1.0)
        out = out + (val - prev) * 0.5 * (1 - np.cos(np.pi * u))
        prev = val
    return out


def make_walk(duration_s: float = 120.0, sample_rate_hz: float = 100.0, seed: int = 0,
              freq_range_hz: tuple[float, float] = (1.5, 2.2), freq_period_s: float = 50.0,
              stops: tuple[tuple[float, float], ...] = ((30.0, 36.0),),
              step_length_m: tuple[float, float] = (0.25, 0.25),
              azimuth_fn=None, device: str = "pocket", offset_deg: float = 35.0,
              move_times_s: tuple[float, ...] = (), move_offsets_deg: tuple[float, ...] = (),
              noise_mps2: float = 0.03, bias_mps2: float = 0.03,
              start_delay_s: float = 2.0) -> WalkSignal:
    """Synthetic walk. ``device``: ``"pocket"`` (pitch ≈ −75°, leg swing ±15° at the stride
    frequency), ``"hand"`` (pitch ≈ −30°, small swing) or ``"flat"`` (no tilt, no swing)."""
    rng = np.random.default_rng(seed)
    fs = sample_rate_hz
    n = int(round(duration_s * fs))
    t = np.arange(n) / fs
    lo, hi = freq_range_hz
    jitter = np.cumsum(rng.normal(0, 0.002, n))
    jitter -= np.linspace(0, jitter[-1], n)
    freq = 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.sin(2 * np.pi * t / freq_period_s) + jitter
    # walking envelope: starts after start_delay_s, stops in the given intervals (0.5 s ramps)
    env = np.clip((t - start_delay_s) / 0.5, 0, 1)
    for a, b in stops:
        env = env * (1 - np.clip((t - a) / 0.5, 0, 1) * np.clip((b - t) / 0.5, 0, 1))
    walking = env > 0.5
    phase = 2 * np.pi * np.cumsum(freq) / fs
    l0, l1 = step_length_m
    speed = env * (l0 + l1 * freq) * freq
    amp_v = env * (2.0 + 3.0 * (freq - 1.5))
    amp_f = 0.6 * amp_v
    amp_l = env * 0.6
    a_up = amp_v * (-np.cos(phase)) + 0.35 * amp_v * np.cos(2 * phase + 0.4)
    a_fwd = amp_f * np.sin(phase) + 0.3 * amp_f * np.sin(2 * phase + 0.7)
    a_lat = amp_l * np.sin(phase / 2)
    # heel strikes: phase crosses π + 2πk while walking
    k = np.floor((phase - np.pi) / (2 * np.pi))
    idx = np.flatnonzero(np.diff(k) > 0) + 1
    idx = idx[walking[idx]]
    # sub-sample crossing time
    target = np.pi + 2 * np.pi * k[idx]
    frac = (target - phase[idx - 1]) / (phase[idx] - phase[idx - 1])
    step_times = t[idx - 1] + frac / fs

    if azimuth_fn is None:
        azimuth = np.deg2rad(20.0) + np.zeros(n)
    else:
        azimuth = np.asarray(azimuth_fn(t), dtype=float)
    north = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(azimuth[:-1]) / fs)])
    east = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(azimuth[:-1]) / fs)])
    # mean-motion acceleration (turns, speed changes)
    vel_n = np.stack([speed * np.cos(azimuth), speed * np.sin(azimuth)], axis=1)
    acc_mean = np.gradient(vel_n, 1 / fs, axis=0)
    acc_ned = np.zeros((n, 3))
    acc_ned[:, 0] = a_fwd * np.cos(azimuth) - a_lat * np.sin(azimuth) + acc_mean[:, 0]
    acc_ned[:, 1] = a_fwd * np.sin(azimuth) + a_lat * np.cos(azimuth) + acc_mean[:, 1]
    acc_ned[:, 2] = -a_up
    f_ned = acc_ned - np.array([0.0, 0.0, GRAVITY_MPS2])

    offset = _smooth_steps(t, move_times_s, np.deg2rad(move_offsets_deg), 1.0,
                           np.deg2rad(offset_deg))
    if device == "pocket":
        pitch0, roll0, swing = np.deg2rad(-75.0), np.deg2rad(10.0), np.deg2rad(15.0)
    elif device == "hand":
        pitch0, roll0, swing = np.deg2rad(-30.0), np.deg2rad(5.0), np.deg2rad(4.0)
    else:
        pitch0, roll0, swing = 0.0, 0.0, 0.0
    tilt_changes = np.deg2rad(rng.uniform(-20, 20, len(move_times_s)))
    pitch = _smooth_steps(t, move_times_s, pitch0 + tilt_changes, 1.0, pitch0)
    pitch = pitch + swing * env * np.sin(phase / 2 + 0.3)
    roll = roll0 + 0.3 * swing * env * np.cos(phase / 2)
    device_heading = frames.wrap_rad(azimuth - offset)
    quat = frames.euler_zyx_to_quat(roll, pitch, device_heading)
    f_body = frames.quat_rotate(frames.quat_conjugate(quat), f_ned)
    f_meas = f_body + rng.normal(0, bias_mps2, 3) + rng.normal(0, noise_mps2, (n, 3))
    return WalkSignal(fs, t, f_meas, quat, np.linalg.norm(f_meas, axis=1), freq, speed, walking,
                      step_times, azimuth, frames.quat_to_euler_zyx(quat)[2], offset, north, east,
                      np.asarray(move_times_s, float))


def square_azimuth(side_s: float, start_deg: float = 0.0, turn_s: float = 2.0):
    """Azimuth profile (rad) of a square-like walk: a smooth 90° right turn every ``side_s``."""
    def fn(t):
        m = np.floor(t / side_s)
        frac = np.clip((t - m * side_s) / turn_s, 0, 1)
        return np.deg2rad(start_deg + 90.0 * np.maximum(m - 1 + frac, 0.0))
    return fn
