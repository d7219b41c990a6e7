"""Device placement on a walker: attitude, angular rate and specific force at the device.

Public API::

    simulate_placement(walk: WalkTruth, settings: PlacementSettings, rng,
                       lat0_rad: float, h0_m: float) -> DeviceTruth
    device_truth_from_functions(t, quat_fn, offset_fn, base_pos, base_vel, base_acc,
                                lat0_rad, h0_m) -> DeviceTruth       (also used by vehicle.py)
    static_device(duration_s, rate_hz, quat_nb_wxyz, lat0_rad, h0_m) -> DeviceTruth

Placements (``settings.kind``), all relative to the walking frame W (x along the walking
direction, y right, z down; THESIS_NOTES §2.5, §4.3.5):

- ``"pocket"`` — right trouser pocket: a random *fixed* attitude in the thigh frame (with
  probability ``pocket_vertical_x_probability`` the device x axis lies along the thigh, i.e. pitch
  near ±90° whenever the leg is near vertical — long stretches at the Euler singularity; otherwise
  the y axis lies along the thigh), plus the thigh swing (pitch about the walker's right axis,
  ±20–30° at the stride frequency) and the lever arm hip→pocket (its tangential and centripetal
  accelerations are in the specific force);
- ``"belt"`` — on the belt with one device axis exactly vertical (random axis/sign/azimuth in
  90° steps), pelvis yaw oscillation ±4° at the stride frequency;
- ``"handheld"`` — moved ``handheld_moves`` times between hand (texting), pocket and ear, each
  move a smooth 1–2 s transition (slerp of the mounting attitude, blended lever arm).

:class:`DeviceTruth`: ``time_s`` (N,), ``quat_nb_wxyz`` (N, 4) body(FRD)→NED Hamilton
quaternion, ``angrate_frd_radps`` (N, 3) ω of the body w.r.t. the local-level NED frame, in body
axes (no Earth rate: the IMU model adds it), ``specific_force_frd_mps2`` (N, 3)
``R_nbᵀ(a_ned − g_ned)`` (at rest ``f_z = −g``; Coriolis added by the IMU model),
``pos_ned_m``/``vel_ned_mps``/``acc_ned_mps2`` (N, 3) of the device, ``pose`` (N,) index into
``pose_names``, ``moves`` ((start_s, end_s, from, to), ...), ``lat0_rad``/``h0_m`` (origin used
for gravity). Angular rates and accelerations are exact derivatives (5-point stencils, h = 1 ms,
of the continuous-time attitude and position), so integrating them reproduces the truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.earth import gravity_ned_mps2, radii_of_curvature_m
from estimators.frames import (
    euler_zyx_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_to_rotvec,
    rotvec_to_quat,
)

from .gait import _smoothstep
from .pedestrian import WalkTruth, five_point_derivatives, rotate_w_to_ned

POSES = ("pocket", "belt", "hand", "ear")
"""Pose names (index = ``DeviceTruth.pose`` code)."""


@dataclass
class PlacementSettings:
    """Device placement on the walker (section ``placement``)."""

    kind: str = "pocket"
    """``"pocket"``, ``"belt"`` or ``"handheld"``."""
    pocket_vertical_x_probability: float = 0.5
    """Probability that the device x axis lies along the thigh (pitch ≈ ±90° at rest)."""
    pocket_attitude_deg: tuple[float, float, float] | None = None
    """Fixed device attitude in the thigh frame (roll, pitch, yaw in deg); None = random draw."""
    pocket_tilt_std_deg: float = 6.0
    """Std of the random tilt of the pocket attitude about each axis (deg)."""
    pocket_lever_m: tuple[float, float, float] = (0.0, 0.12, 0.25)
    """Pocket position from the hip centre in the thigh frame (m; FRD of the standing walker)."""
    belt_vertical_axis: str = "random"
    """Device axis that is vertical on the belt: ``"x"``, ``"y"``, ``"z"`` or ``"random"``."""
    belt_lever_m: tuple[float, float, float] = (0.0, 0.15, 0.0)
    """Belt clip position from the hip centre (m, walking frame)."""
    pelvis_yaw_deg: float = 4.0
    """Pelvis yaw oscillation amplitude (deg) felt by a belt device."""
    hand_pitch_deg: float = 30.0
    """Pitch of a hand-held device (texting posture, deg, nose up)."""
    hand_attitude_std_deg: float = 8.0
    """Std of the per-move random deviation of the hand/ear attitude (deg)."""
    hand_lever_m: tuple[float, float, float] = (0.35, 0.10, -0.35)
    """Hand-held device position from the hip centre (m, walking frame)."""
    hand_bob_deg: float = 2.0
    """Pitch bobbing of the hand at the step frequency (deg)."""
    ear_lever_m: tuple[float, float, float] = (0.05, 0.12, -0.75)
    """Device at the ear, position from the hip centre (m, walking frame)."""
    ear_pitch_deg: float = 65.0
    """Pitch of the device at the ear (deg, top pointing up)."""
    handheld_initial_pose: str = "hand"
    """First pose of the hand-held placement."""
    handheld_pose_cycle: tuple[str, ...] = ("pocket", "hand", "ear", "hand")
    """Poses visited in turn by the moves."""
    handheld_moves: int = 13
    """Number of moves (used when ``move_times_s`` is empty: spread evenly over the walk)."""
    move_times_s: tuple[float, ...] = ()
    """Start times of the moves (s); empty = evenly spread after the start manoeuvre."""
    move_duration_s: float = 1.5
    """Duration of one move (s)."""


@dataclass
class DeviceTruth:
    """Sampled device truth; fields and units in the module docstring."""

    time_s: np.ndarray
    quat_nb_wxyz: np.ndarray
    angrate_frd_radps: np.ndarray
    specific_force_frd_mps2: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    lat0_rad: float
    h0_m: float
    pose: np.ndarray = field(default=None)
    pose_names: tuple[str, ...] = POSES
    moves: tuple[tuple[float, float, str, str], ...] = ()


def _qx(a):
    a = 0.5 * np.asarray(a, dtype=float)
    z = np.zeros_like(a)
    return np.stack([np.cos(a), np.sin(a), z, z], axis=-1)


def _qy(a):
    a = 0.5 * np.asarray(a, dtype=float)
    z = np.zeros_like(a)
    return np.stack([np.cos(a), z, np.sin(a), z], axis=-1)


def _qz(a):
    a = 0.5 * np.asarray(a, dtype=float)
    z = np.zeros_like(a)
    return np.stack([np.cos(a), z, z, np.sin(a)], axis=-1)


def _rot_y(angle, vec):
    c, s = np.cos(angle), np.sin(angle)
    out = np.empty(np.shape(angle) + (3,))
    out[..., 0] = c * vec[0] + s * vec[2]
    out[..., 1] = vec[1]
    out[..., 2] = -s * vec[0] + c * vec[2]
    return out


def _rot_z(angle, vec):
    c, s = np.cos(angle), np.sin(angle)
    out = np.empty(np.shape(angle) + (3,))
    out[..., 0] = c * vec[0] - s * vec[1]
    out[..., 1] = s * vec[0] + c * vec[1]
    out[..., 2] = vec[2]
    return out


def gravity_at(pos_ned_m, lat0_rad: float, h0_m: float) -> np.ndarray:
    """Normal gravity (N, 3) in NED at curvilinear NED positions about the origin."""
    r_m, _ = radii_of_curvature_m(lat0_rad)
    lat = lat0_rad + pos_ned_m[..., 0] / (r_m + h0_m)
    return gravity_ned_mps2(lat, h0_m - pos_ned_m[..., 2])


def body_rate_from_quat(q, q_dot):
    """Body angular rate ``ω_b = 2·vec(q* ∘ q̇)`` (N, 3) rad/s."""
    return 2.0 * quat_multiply(quat_conjugate(q), q_dot)[..., 1:]


def device_truth_from_functions(
    t, quat_fn, offset_fn, base_pos, base_vel, base_acc, lat0_rad, h0_m, h_s: float = 1e-3
) -> DeviceTruth:
    """Device truth from a continuous attitude ``quat_fn(t) -> (N, 4)`` (continuous in sign) and a
    continuous NED offset ``offset_fn(t) -> (N, 3)`` added to sampled base kinematics."""
    qs = [quat_fn(t + j * h_s) for j in (-2, -1, 0, 1, 2)]
    q = qs[2]
    q_dot = (qs[0] - 8.0 * qs[1] + 8.0 * qs[3] - qs[4]) / (12.0 * h_s)
    omega = body_rate_from_quat(q, q_dot)
    off, off_d1, off_d2 = five_point_derivatives(offset_fn, t, h_s)
    pos = base_pos + off
    vel = base_vel + off_d1
    acc = base_acc + off_d2
    f_ned = acc - gravity_at(pos, lat0_rad, h0_m)
    f_b = quat_rotate(quat_conjugate(q), f_ned)
    return DeviceTruth(
        time_s=t, quat_nb_wxyz=q, angrate_frd_radps=omega, specific_force_frd_mps2=f_b,
        pos_ned_m=pos, vel_ned_mps=vel, acc_ned_mps2=acc, lat0_rad=lat0_rad, h0_m=h0_m,
    )


def static_device(
    duration_s: float, rate_hz: float, quat_nb_wxyz=(1.0, 0.0, 0.0, 0.0),
    lat0_rad: float = np.deg2rad(43.56), h0_m: float = 150.0,
) -> DeviceTruth:
    """A device at rest at the origin with a fixed attitude (for sensor characterisation)."""
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    q = np.tile(np.asarray(quat_nb_wxyz, dtype=float), (n, 1))
    zeros = np.zeros((n, 3))
    f_b = quat_rotate(quat_conjugate(q), -gravity_at(zeros, lat0_rad, h0_m))
    return DeviceTruth(t, q, zeros.copy(), f_b, zeros.copy(), zeros.copy(), zeros.copy(),
                       lat0_rad, h0_m, pose=np.zeros(n, np.int8), pose_names=("static",))


def _tilt(rng, std_deg):
    return rotvec_to_quat(np.deg2rad(std_deg) * rng.standard_normal(3))


def _pocket_mount(s: PlacementSettings, rng) -> np.ndarray:
    if s.pocket_attitude_deg is not None:
        r, p, y = np.deg2rad(s.pocket_attitude_deg)
        return euler_zyx_to_quat(r, p, y)
    azimuth = _qz(rng.uniform(-np.pi, np.pi))
    sign = rng.choice([-1.0, 1.0])
    along = _qy(sign * np.pi / 2) if rng.uniform() < s.pocket_vertical_x_probability else _qx(
        sign * np.pi / 2)
    return quat_multiply(quat_multiply(azimuth, along), _tilt(rng, s.pocket_tilt_std_deg))


def _belt_mount(s: PlacementSettings, rng) -> np.ndarray:
    axis = s.belt_vertical_axis
    if axis == "random":
        axis = str(rng.choice(["x", "y", "z"]))
    sign = rng.choice([-1.0, 1.0])
    vertical = {"x": _qy(sign * np.pi / 2), "y": _qx(sign * np.pi / 2),
                "z": _qx(np.pi) if sign < 0 else _qz(0.0)}[axis]
    azimuth = _qz(rng.integers(0, 4) * np.pi / 2)
    return quat_multiply(azimuth, vertical)


def _hand_mount(s: PlacementSettings, rng) -> np.ndarray:
    return quat_multiply(euler_zyx_to_quat(0.0, np.deg2rad(s.hand_pitch_deg), 0.0),
                         _tilt(rng, s.hand_attitude_std_deg))


def _ear_mount(s: PlacementSettings, rng) -> np.ndarray:
    return quat_multiply(euler_zyx_to_quat(-np.pi / 2, np.deg2rad(s.ear_pitch_deg), 0.0),
                         _tilt(rng, s.hand_attitude_std_deg))


def _schedule(walk: WalkTruth, s: PlacementSettings, rng):
    """Pose sequence, mounting quaternions and move start times."""
    if s.kind == "pocket":
        return ["pocket"], [_pocket_mount(s, rng)], np.zeros(0)
    if s.kind == "belt":
        return ["belt"], [_belt_mount(s, rng)], np.zeros(0)
    if s.kind != "handheld":
        raise ValueError(f"unknown placement {s.kind!r}; use pocket, belt or handheld")
    if s.move_times_s:
        times = np.sort(np.asarray(s.move_times_s, dtype=float))
    else:
        start = next((a for a, _, k in walk.segments if k == "walk"), 0.0) + 5.0
        end = walk.time_s[-1] - 5.0
        times = start + (np.arange(s.handheld_moves) + 0.5) * (end - start) / max(
            s.handheld_moves, 1)
    poses = [s.handheld_initial_pose]
    for i in range(len(times)):
        poses.append(s.handheld_pose_cycle[i % len(s.handheld_pose_cycle)])
    pocket = _pocket_mount(s, rng)  # the same pocket every time
    makers = {"hand": lambda: _hand_mount(s, rng), "ear": lambda: _ear_mount(s, rng),
              "pocket": lambda: pocket, "belt": lambda: _belt_mount(s, rng)}
    mounts = [makers[p]() for p in poses]
    return poses, mounts, times


def simulate_placement(
    walk: WalkTruth, settings: PlacementSettings, rng: np.random.Generator,
    lat0_rad: float, h0_m: float,
) -> DeviceTruth:
    """Device truth for a walker and a placement (see the module docstring)."""
    s = settings
    kin = walk.kinematics
    poses, mounts, move_times = _schedule(walk, s, rng)
    mounts = np.array(mounts)
    codes = np.array([POSES.index(p) for p in poses])
    dur = s.move_duration_s
    # shortest-path relative rotation of each move
    rel = np.array([quat_to_rotvec(quat_multiply(quat_conjugate(mounts[i]), mounts[i + 1]))
                    for i in range(len(move_times))]).reshape(-1, 3)
    pocket_lever = np.asarray(s.pocket_lever_m, float)
    belt_lever = np.asarray(s.belt_lever_m, float)
    hand_lever = np.asarray(s.hand_lever_m, float)
    ear_lever = np.asarray(s.ear_lever_m, float)

    def state(t):
        i = np.searchsorted(move_times, t, side="right")  # moves started
        frac = np.zeros(t.shape)
        a = i.copy()
        b = i.copy()
        if len(move_times):
            j = np.maximum(i - 1, 0)
            u = (t - move_times[j]) / dur
            moving = (i > 0) & (u < 1.0)
            a = np.where(moving, i - 1, i)
            frac = np.where(moving, _smoothstep(np.clip(u, 0.0, 1.0), 0), 0.0)
        mount = mounts[a]
        if len(move_times):
            k = np.minimum(a, len(move_times) - 1)
            step = rotvec_to_quat(frac[:, None] * rel[k])
            mount = np.where((frac > 0)[:, None], quat_multiply(mount, step), mount)

        def weight(name):
            code = POSES.index(name)
            return (1.0 - frac) * (codes[a] == code) + frac * (codes[np.minimum(b, len(codes) - 1)]
                                                                 == code) * (frac > 0)

        return mount, weight

    def weights(t):
        mount, weight = state(t)
        return mount, {p: weight(p) for p in POSES}

    def quat_fn(t):
        mount, w = weights(t)
        swing = kin.thigh_swing_rad(t) * w["pocket"]
        yaw = kin.pelvis_yaw_rad(t, np.deg2rad(s.pelvis_yaw_deg)) * w["belt"]
        bob = np.deg2rad(s.hand_bob_deg) * np.cos(kin.step_phase_rad(t)) * w["hand"]
        dyn = quat_multiply(quat_multiply(_qy(swing), _qz(yaw)), _qy(bob))
        head = _qz(kin.walking_heading(t))
        return quat_multiply(quat_multiply(head, dyn), mount)

    def offset_fn(t):
        _, w = weights(t)
        swing = kin.thigh_swing_rad(t) * w["pocket"]
        yaw = kin.pelvis_yaw_rad(t, np.deg2rad(s.pelvis_yaw_deg)) * w["belt"]
        lever = (
            w["pocket"][:, None] * _rot_y(swing, pocket_lever)
            + w["belt"][:, None] * _rot_z(yaw, belt_lever)
            + w["hand"][:, None] * hand_lever
            + w["ear"][:, None] * ear_lever
        )
        return rotate_w_to_ned(kin.walking_heading(t), kin.hip_offset_w_m(t) + lever)

    t = walk.time_s
    truth = device_truth_from_functions(
        t, quat_fn, offset_fn, walk.path_pos_ned_m, walk.path_vel_ned_mps, walk.path_acc_ned_mps2,
        lat0_rad, h0_m,
    )
    i = np.searchsorted(move_times, t - 0.5 * dur, side="right")
    truth.pose = codes[i].astype(np.int8)
    truth.moves = tuple(
        (float(m), float(m + dur), poses[k], poses[k + 1]) for k, m in enumerate(move_times)
    )
    return truth
