"""Frames, quaternions, Euler ZYX angles and the Euler angle singularity fix (EASR).

Conventions (THESIS_NOTES §2.2, DESIGN.md):

- navigation frame n = local NED (north, east, down); body frame b = FRD (forward, right, down);
- quaternion ``q = (w, x, y, z)`` (Hamilton), rotating body vectors into NED:
  ``v_ned = q ∘ v_frd ∘ q*``; ``R_b2n`` is the matching rotation matrix;
- Euler ZYX: ``R_b2n = Rz(heading) · Ry(pitch) · Rx(roll)`` with (thesis eq. 3.11–3.13)
  ``roll = atan2(2(q0q1+q2q3), 1−2(q1²+q2²))``, ``pitch = asin(2(q0q2−q3q1))``,
  ``heading = atan2(2(q0q3+q1q2), 1−2(q2²+q3²))``.

Every function is vectorised over leading axes: quaternions ``(..., 4)``, vectors ``(..., 3)``,
rotation matrices ``(..., 3, 3)``. Angles in radians unless the name says ``_deg``.

EASR (thesis §3.2.3, eq. 3.18, THESIS_NOTES §2.3): when ``|pitch| > θ_th`` the attitude is
virtually rotated about the body y (pitch) axis by ``θ' = −(θ − sign(θ)·θ_th)`` and the Euler
angles are taken from ``R_virtual = R_b2n · Ry(θ')`` (for a pure pitch ``θ`` the virtual pitch is
exactly ``sign(θ)·θ_th``). :func:`easr_euler` / :func:`device_heading_deg` are the one
implementation used for every heading source (truth included); the scalar kernel
:func:`easr_euler_scalar` is the same code, compiled, for use inside numba loops.

Because ``θ'`` depends only on ``θ = asin(−R20)`` (continuous) and ``R_b2n`` is continuous, the
virtual frame is continuous in the attitude, so the corrected heading stays continuous through
pitch ±90° (unlike the raw heading, which jumps by 180°). The corrected angles are singular only
where the *virtual* x axis is vertical: an upside-down attitude (roll ≈ 180°) with
``|θ| = (90° + θ_th)/2`` (75° for the default 60°), i.e. a body pitched 15° *past* the vertical.
This is topological (a pitch from 0° to 180° must cross a singular virtual attitude somewhere) and
is documented rather than hidden.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

EASR_THRESHOLD_DEG = 60.0
"""Default EASR pitch threshold θ_th in degrees (the thesis gives none; DESIGN.md fixes 60°)."""

_FLU_TO_FRD = np.array([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------------------------
# quaternion algebra
# --------------------------------------------------------------------------------------------
def quat_multiply(p_wxyz: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ∘ q`` (broadcast over leading axes)."""
    p = np.asarray(p_wxyz, dtype=float)
    q = np.asarray(q_wxyz, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate ``q* = (w, −x, −y, −z)`` (the inverse of a unit quaternion)."""
    q = np.array(q_wxyz, dtype=float, copy=True)
    q[..., 1:] *= -1.0
    return q


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (canonical sign)."""
    q = np.asarray(q_wxyz, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / norm
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vectors into the navigation frame: ``v_ned = q ∘ v_frd ∘ q*``.

    Uses ``v' = v + 2w(u×v) + 2u×(u×v)`` with ``u = (x, y, z)``; the quaternion must be unit.
    """
    q = np.asarray(q_wxyz, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rotvec_to_quat(rotvec_rad: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector Θ (axis·angle, rad): ``[cos(|Θ|/2), Θ/|Θ|·sin(|Θ|/2)]``.

    Uses the series ``sin(a/2)/a ≈ 1/2 − a²/48`` for tiny angles (thesis Appendix B).
    """
    r = np.asarray(rotvec_rad, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(0.5 * safe) / safe)
    return np.concatenate([np.cos(0.5 * angle), k * r], axis=-1)


def quat_to_rotvec(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, angle in [0, π]."""
    q = quat_normalize(q_wxyz)
    vec_norm = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vec_norm, q[..., :1])
    small = vec_norm < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, vec_norm))
    return scale * q[..., 1:]


# --------------------------------------------------------------------------------------------
# rotation matrices and Euler angles
# --------------------------------------------------------------------------------------------
def quat_to_rotmat(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R_b2n`` (..., 3, 3) of a unit quaternion (w, x, y, z)."""
    q = np.asarray(q_wxyz, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[..., 0, 1] = 2.0 * (x * y - w * z)
    rot[..., 0, 2] = 2.0 * (x * z + w * y)
    rot[..., 1, 0] = 2.0 * (x * y + w * z)
    rot[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[..., 1, 2] = 2.0 * (y * z - w * x)
    rot[..., 2, 0] = 2.0 * (x * z - w * y)
    rot[..., 2, 1] = 2.0 * (y * z + w * x)
    rot[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def rotmat_to_quat(rot_b2n: np.ndarray) -> np.ndarray:
    """Unit quaternion (w ≥ 0) of a rotation matrix ``R_b2n`` (Shepperd's method)."""
    rot = np.asarray(rot_b2n, dtype=float)
    r00, r11, r22 = rot[..., 0, 0], rot[..., 1, 1], rot[..., 2, 2]
    trace = r00 + r11 + r22
    cand = np.stack([trace, r00, r11, r22], axis=-1)
    pick = np.argmax(cand, axis=-1)
    q = np.empty(rot.shape[:-2] + (4,))
    # case 0: w largest
    s0 = 2.0 * np.sqrt(np.maximum(1.0 + trace, 1e-300))
    q0 = np.stack(
        [
            0.25 * s0,
            (rot[..., 2, 1] - rot[..., 1, 2]) / s0,
            (rot[..., 0, 2] - rot[..., 2, 0]) / s0,
            (rot[..., 1, 0] - rot[..., 0, 1]) / s0,
        ],
        axis=-1,
    )
    s1 = 2.0 * np.sqrt(np.maximum(1.0 + r00 - r11 - r22, 1e-300))
    q1 = np.stack(
        [
            (rot[..., 2, 1] - rot[..., 1, 2]) / s1,
            0.25 * s1,
            (rot[..., 0, 1] + rot[..., 1, 0]) / s1,
            (rot[..., 0, 2] + rot[..., 2, 0]) / s1,
        ],
        axis=-1,
    )
    s2 = 2.0 * np.sqrt(np.maximum(1.0 - r00 + r11 - r22, 1e-300))
    q2 = np.stack(
        [
            (rot[..., 0, 2] - rot[..., 2, 0]) / s2,
            (rot[..., 0, 1] + rot[..., 1, 0]) / s2,
            0.25 * s2,
            (rot[..., 1, 2] + rot[..., 2, 1]) / s2,
        ],
        axis=-1,
    )
    s3 = 2.0 * np.sqrt(np.maximum(1.0 - r00 - r11 + r22, 1e-300))
    q3 = np.stack(
        [
            (rot[..., 1, 0] - rot[..., 0, 1]) / s3,
            (rot[..., 0, 2] + rot[..., 2, 0]) / s3,
            (rot[..., 1, 2] + rot[..., 2, 1]) / s3,
            0.25 * s3,
        ],
        axis=-1,
    )
    sel = pick[..., None]
    q = np.where(sel == 0, q0, np.where(sel == 1, q1, np.where(sel == 2, q2, q3)))
    return quat_normalize(q)


def rotmat_to_euler_zyx(rot_b2n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw ZYX Euler angles (roll, pitch, heading) in rad of ``R_b2n``; heading in [−π, π]."""
    rot = np.asarray(rot_b2n, dtype=float)
    roll = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    pitch = np.arcsin(np.clip(-rot[..., 2, 0], -1.0, 1.0))
    heading = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    return roll, pitch, heading


def quat_to_euler_zyx(q_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw ZYX Euler angles (roll, pitch, heading) in rad of a unit quaternion (eq. 3.11–3.13)."""
    return rotmat_to_euler_zyx(quat_to_rotmat(q_wxyz))


def euler_zyx_to_rotmat(roll_rad, pitch_rad, heading_rad) -> np.ndarray:
    """``R_b2n = Rz(heading)·Ry(pitch)·Rx(roll)`` (..., 3, 3)."""
    return quat_to_rotmat(euler_zyx_to_quat(roll_rad, pitch_rad, heading_rad))


def euler_zyx_to_quat(roll_rad, pitch_rad, heading_rad) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles in rad: ``qz(ψ) ∘ qy(θ) ∘ qx(φ)``."""
    hr = 0.5 * np.asarray(roll_rad, dtype=float)
    hp = 0.5 * np.asarray(pitch_rad, dtype=float)
    hy = 0.5 * np.asarray(heading_rad, dtype=float)
    cr, sr = np.cos(hr), np.sin(hr)
    cp, sp = np.cos(hp), np.sin(hp)
    cy, sy = np.cos(hy), np.sin(hy)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def flu_to_frd(v) -> np.ndarray:
    """Convert device-frame vectors from FLU (ROS REP-103 / Xsens sensor frame: x forward,
    y left, z up) to FRD: ``diag(1, −1, −1)``. The same matrix converts FRD back to FLU."""
    return np.asarray(v, dtype=float) * _FLU_TO_FRD


frd_to_flu = flu_to_frd


def wrap_deg(angle_deg):
    """Wrap degrees into [−180, 180)."""
    return (np.asarray(angle_deg, dtype=float) + 180.0) % 360.0 - 180.0


def wrap_rad(angle_rad):
    """Wrap radians into [−π, π)."""
    return (np.asarray(angle_rad, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------
# EASR
# --------------------------------------------------------------------------------------------
@numba.njit(cache=True, fastmath=False)
def easr_euler_scalar(qw, qx, qy, qz, threshold_rad):
    """EASR Euler angles of one unit quaternion (compiled kernel, eq. 3.18).

    Returns ``(roll_rad, pitch_rad, heading_rad, active, virtual_pitch_rotation_rad)``; heading in
    [−π, π); ``active`` is True when |pitch| > threshold and the virtual rotation ``θ'`` was
    applied (``θ' = 0`` otherwise). Same code path as :func:`easr_euler`.
    """
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    s = -r20
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    pitch = math.asin(s)
    active = abs(pitch) > threshold_rad
    rot = 0.0
    if active:
        sign = 1.0 if pitch > 0.0 else -1.0
        rot = -(pitch - sign * threshold_rad)
        c = math.cos(rot)
        sn = math.sin(rot)
        # R_v = R · Ry(rot): column 0 ← c·col0 − s·col2, column 2 ← s·col0 + c·col2
        v00 = c * r00 - sn * r02
        v10 = c * r10 - sn * r12
        v20 = c * r20 - sn * r22
        v22 = sn * r20 + c * r22
        r00, r10, r20, r22 = v00, v10, v20, v22
        s = -r20
        if s > 1.0:
            s = 1.0
        elif s < -1.0:
            s = -1.0
        pitch = math.asin(s)
    roll = math.atan2(r21, r22)
    heading = math.atan2(r10, r00)
    if heading >= math.pi:
        heading -= 2.0 * math.pi
    return roll, pitch, heading, active, rot


@numba.njit(cache=True)
def _easr_batch(q, threshold_rad, out_angles, out_active, out_rot):
    for k in range(q.shape[0]):
        roll, pitch, heading, active, rot = easr_euler_scalar(
            q[k, 0], q[k, 1], q[k, 2], q[k, 3], threshold_rad
        )
        out_angles[k, 0] = roll
        out_angles[k, 1] = pitch
        out_angles[k, 2] = heading
        out_active[k] = active
        out_rot[k] = rot


class EasrEuler(NamedTuple):
    """EASR-corrected ZYX Euler angles (rad) and the flag ``active`` (virtual rotation applied)."""

    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heading_rad: np.ndarray
    active: np.ndarray


def _easr_arrays(quat_wxyz, threshold_deg):
    q = np.asarray(quat_wxyz, dtype=float)
    shape = q.shape[:-1]
    flat = np.ascontiguousarray(q.reshape(-1, 4))
    norm = np.linalg.norm(flat, axis=1, keepdims=True)
    flat = flat / norm
    angles = np.empty((flat.shape[0], 3))
    active = np.empty(flat.shape[0], dtype=np.bool_)
    rot = np.empty(flat.shape[0])
    _easr_batch(flat, math.radians(float(threshold_deg)), angles, active, rot)
    return angles.reshape(shape + (3,)), active.reshape(shape), rot.reshape(shape)


def easr_euler(quat_wxyz, threshold_deg: float = EASR_THRESHOLD_DEG) -> EasrEuler:
    """EASR Euler angles (thesis §3.2.3, eq. 3.18) of body→NED quaternions (..., 4).

    Returns ``EasrEuler(roll_rad, pitch_rad, heading_rad, active)``; heading in [−π, π). Below the
    threshold the angles equal the raw ZYX angles.
    """
    angles, active, _ = _easr_arrays(quat_wxyz, threshold_deg)
    return EasrEuler(angles[..., 0], angles[..., 1], angles[..., 2], active)


def easr_virtual_quat(quat_wxyz, threshold_deg: float = EASR_THRESHOLD_DEG) -> np.ndarray:
    """Quaternion of the EASR virtual frame: ``q ∘ qy(θ')`` (θ' = 0 where EASR is inactive).

    Its raw ZYX Euler angles are the EASR angles; use it to tilt-compensate the magnetometer in
    the same virtual frame as the heading it is compared with.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    _, _, rot = _easr_arrays(q, threshold_deg)
    q_rot = np.stack(
        [np.cos(0.5 * rot), np.zeros_like(rot), np.sin(0.5 * rot), np.zeros_like(rot)], axis=-1
    )
    return quat_multiply(q / np.linalg.norm(q, axis=-1, keepdims=True), q_rot)


def device_heading_deg(quat_wxyz, threshold_deg: float = EASR_THRESHOLD_DEG) -> np.ndarray:
    """Device heading in degrees, [−180, 180): the EASR heading of body→NED quaternions.

    The one function used for every heading source (filter, gyro, IKF, truth, peers).
    """
    heading = np.degrees(easr_euler(quat_wxyz, threshold_deg).heading_rad)
    return wrap_deg(heading)
