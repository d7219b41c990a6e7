"""Levelling, tilt-compensated magnetic heading and six-position calibration (thesis §3.2, §3.3,
§4.2). FRD body frame, NED navigation frame.

The declination and the reference field come from the application (a geomagnetic model such as
the WMM); nothing here does I/O.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from estimators.frames import (
    EASR_THRESHOLD_DEG,
    easr_euler,
    euler_zyx_to_quat,
    quat_rotate,
    wrap_rad,
)

__all__ = [
    "SixPositionCalibration",
    "initial_attitude_quat",
    "level_from_accel",
    "magnetic_heading_rad",
    "six_position_calibration",
    "tilt_compensated_heading_rad",
]

GRAVITY_MPS2 = 9.80665


def level_from_accel(accel_frd_mps2) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) from specific force at rest, FRD form of eq. 3.16/3.17:
    ``φ = atan2(−f_y, −f_z)``, ``θ = atan2(f_x, sqrt(f_y² + f_z²))``."""
    f = np.asarray(accel_frd_mps2, dtype=float)
    roll = np.arctan2(-f[..., 1], -f[..., 2])
    pitch = np.arctan2(f[..., 0], np.hypot(f[..., 1], f[..., 2]))
    return roll, pitch


def tilt_compensated_heading_rad(mag_frd, roll_rad, pitch_rad, declination_rad=0.0):
    """True heading (rad, [−π, π)) from the magnetometer levelled with roll/pitch (§4.2):
    ``h = Ry(θ)·Rx(φ)·m``, ``ψ = atan2(−h_y, h_x) + declination``.

    Any magnetometer unit works (only the direction is used).
    """
    m = np.asarray(mag_frd, dtype=float)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    # Rx(φ)·m
    y1 = cr * m[..., 1] - sr * m[..., 2]
    z1 = sr * m[..., 1] + cr * m[..., 2]
    # Ry(θ)·(...)
    hx = cp * m[..., 0] + sp * z1
    return wrap_rad(np.arctan2(-y1, hx) + declination_rad)


def magnetic_heading_rad(
    mag_frd, quat_wxyz, declination_rad=0.0, threshold_deg: float = EASR_THRESHOLD_DEG
):
    """Magnetic device heading (rad, [−π, π)) in the EASR virtual frame of an attitude estimate.

    The field is rotated into NED with the attitude ``q``; its azimuth error relative to
    magnetic north is the heading error of ``q``:
    ``ψ_mag = ψ_EASR(q) − (atan2(m_E, m_N) − declination)``. Below the EASR threshold this equals
    :func:`tilt_compensated_heading_rad` with the roll/pitch of ``q``; above it, the heading is
    that of the same virtual axis as :func:`estimators.frames.device_heading_deg`.
    """
    m_ned = quat_rotate(quat_wxyz, mag_frd)
    azimuth = np.arctan2(m_ned[..., 1], m_ned[..., 0])
    heading = easr_euler(quat_wxyz, threshold_deg).heading_rad
    return wrap_rad(heading - azimuth + declination_rad)


def initial_attitude_quat(accel_frd_mps2, mag_frd=None, declination_rad=0.0) -> np.ndarray:
    """Attitude quaternion from (averaged) specific force and magnetic field at rest.

    Heading 0 when ``mag_frd`` is None.
    """
    roll, pitch = level_from_accel(accel_frd_mps2)
    heading = (
        0.0 * roll
        if mag_frd is None
        else tilt_compensated_heading_rad(mag_frd, roll, pitch, declination_rad)
    )
    return euler_zyx_to_quat(roll, pitch, heading)


class SixPositionCalibration(NamedTuple):
    """Accelerometer bias (m/s²) and scale factor (dimensionless, ``out = (1+SF)·true + b``)."""

    bias_frd_mps2: np.ndarray
    scale_factor_frd: np.ndarray


def six_position_calibration(
    mean_axis_up_frd_mps2, mean_axis_down_frd_mps2, gravity_mps2: float = GRAVITY_MPS2
) -> SixPositionCalibration:
    """Six-position calibration (§3.3): per axis, the mean reading with that axis pointing up
    (m1, reads +g) and down (m2): ``b = (m1 + m2)/2``, ``SF = (m1 − m2 − 2g)/(2g)``.

    Inputs are (3,) arrays: element i is the mean of axis i in its own up (resp. down) position.
    """
    m1 = np.asarray(mean_axis_up_frd_mps2, dtype=float)
    m2 = np.asarray(mean_axis_down_frd_mps2, dtype=float)
    return SixPositionCalibration(
        bias_frd_mps2=0.5 * (m1 + m2),
        scale_factor_frd=(m1 - m2 - 2.0 * gravity_mps2) / (2.0 * gravity_mps2),
    )
