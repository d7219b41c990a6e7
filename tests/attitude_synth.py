"""Small synthetic IMU/magnetometer motions with known truth for the attitude tests.

Truth attitude from smooth Euler profiles; gyro = exact rotation increments (so a noiseless
strapdown reproduces the truth), specific force = R_n2b·(a_n − g_n), field = R_n2b·B_n plus
hard/soft iron, MTi-like sensor errors (thesis Tables 3.1/3.2: turn-on biases, white noise,
in-run Gauss–Markov bias) and magnetic disturbances with known intervals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators import frames as fr

G = 9.80665
DEG = np.pi / 180
B_TOTAL_T = 42921e-9  # Toulouse 2005 (THESIS_NOTES §3.2)
DIP_DEG = 58.73
DECL_DEG = -1.30


def field_ned_T(total_T=B_TOTAL_T, dip_deg=DIP_DEG, decl_deg=DECL_DEG):
    d, i = np.radians(decl_deg), np.radians(dip_deg)
    return total_T * np.array([np.cos(i) * np.cos(d), np.cos(i) * np.sin(d), np.sin(i)])


@dataclass
class Motion:
    t_s: np.ndarray
    quat_true: np.ndarray
    gyro_frd_radps: np.ndarray
    accel_frd_mps2: np.ndarray
    mag_frd_T: np.ndarray
    mag_clean_frd_T: np.ndarray
    disturbed: np.ndarray  # per-sample: 0 clean, 1 magnitude/dip change, 2 rotation only
    intervals: list = field(default_factory=list)
    hard_iron_T: np.ndarray = None
    soft_iron: np.ndarray = None

    @property
    def heading_true_deg(self):
        return fr.device_heading_deg(self.quat_true)


def _gm(rng, n, dt, sigma, tau):
    phi = np.exp(-dt / tau)
    w = rng.normal(size=(n, 3)) * sigma * np.sqrt(1 - phi**2)
    out = np.empty((n, 3))
    out[0] = rng.normal(size=3) * sigma
    for k in range(1, n):
        out[k] = phi * out[k - 1] + w[k]
    return out


def make_motion(
    seed=0,
    duration_s=120.0,
    rate_hz=100.0,
    rest_s=10.0,
    kind="walk",
    disturbances=(),
    noise=True,
    gyro_bias_dps=(0.122, -0.381, -0.622),
    iron=True,
):
    """Build a motion.

    kind: "walk" (hand-held-like: level-ish device, step oscillations ±5°, turns),
    "pocket" (device pitched 80° swinging ±20° with the leg, through the vertical — EASR active),
    "belt" (level device, small oscillations), "vehicle" (level, smooth turns),
    "tumble" (random slow 3-D rotation, for calibration).
    disturbances: iterable of (start_s, duration_s, type) with type "magnitude" (adds a field
    of 30 % of B in a random direction) or "rotation" (rotates the NED field by 25° about down).
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) * dt
    moving = np.clip((t - rest_s) / 2.0, 0.0, 1.0)  # ramps in over 2 s after the rest
    step_f = 1.8
    ph = 2 * np.pi * step_f * t
    # walking heading: sequence of turns
    head = np.radians(30.0) + np.zeros(n)
    k_turns = rng.uniform(-120, 120, size=int(duration_s // 15) + 2)
    for j, ang in enumerate(k_turns):
        t0 = rest_s + 5 + 15 * j
        head += np.radians(ang) * np.clip((t - t0) / 3.0, 0, 1) * (t0 < duration_s)
    if rest_s > 0:
        # calibration-like full turn right after the rest
        head += 2 * np.pi * np.clip((t - rest_s) / 8.0, 0, 1)
    acc_n = np.zeros((n, 3))
    if kind == "walk":
        roll = np.radians(5.0) * np.sin(ph) * moving + np.radians(3)
        pitch = np.radians(-10 + 4.0 * np.sin(2 * ph + 0.3)) * moving
        yaw = head + np.radians(4.0) * np.sin(ph + 1.0) * moving
        acc_n[:, 2] = -2.0 * np.sin(2 * ph) * moving
        acc_n[:, 0] = 1.0 * np.cos(2 * ph) * moving * np.cos(head)
        acc_n[:, 1] = 1.0 * np.cos(2 * ph) * moving * np.sin(head)
    elif kind == "pocket":
        roll = np.radians(8.0) * np.sin(ph + 0.5) * moving + np.radians(5)
        # 60°..100°: through the vertical, below the EASR virtual singularity at 105°
        pitch_phys = np.radians(80.0 + 20.0 * np.sin(ph) * moving)
        yaw = head + np.radians(6.0) * np.sin(ph) * moving
        acc_n[:, 2] = -3.0 * np.sin(2 * ph) * moving
        acc_n[:, 0] = 2.0 * np.cos(ph) * moving * np.cos(head)
        acc_n[:, 1] = 2.0 * np.cos(ph) * moving * np.sin(head)
        pitch = pitch_phys
    elif kind == "belt":
        roll = np.radians(2.0) * np.sin(ph) * moving
        pitch = np.radians(2.0) * np.sin(2 * ph) * moving
        yaw = head + np.radians(2.0) * np.sin(ph) * moving
        acc_n[:, 2] = -1.5 * np.sin(2 * ph) * moving
    elif kind == "vehicle":
        roll = np.radians(1.0) * np.sin(0.3 * t) * moving
        pitch = np.radians(1.0) * np.sin(0.2 * t + 1) * moving
        yaw = head
        acc_n[:, 0] = 0.5 * np.sin(0.1 * t) * moving
    elif kind == "tumble":
        roll = 2.5 * np.sin(0.11 * t + 0.3)
        pitch = 1.4 * np.sin(0.07 * t + 1.0)
        yaw = 0.3 * t
    else:
        raise ValueError(kind)
    # physical pitch beyond 90° handled by composing rotations (no Euler wrap)
    q_head = fr.euler_zyx_to_quat(0 * t, 0 * t, yaw)
    q_pitch = np.stack([np.cos(pitch / 2), 0 * t, np.sin(pitch / 2), 0 * t], -1)
    q_roll = fr.euler_zyx_to_quat(roll, 0 * t, 0 * t)
    q = fr.quat_multiply(fr.quat_multiply(q_head, q_pitch), q_roll)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    # exact body increments
    dq = fr.quat_multiply(fr.quat_conjugate(q[:-1]), q[1:])
    rate = np.zeros((n, 3))
    rate[1:] = fr.quat_to_rotvec(dq) / dt
    q_inv = fr.quat_conjugate(q)
    f_b = fr.quat_rotate(q_inv, acc_n - np.array([0, 0, G]))
    b_n = np.tile(field_ned_T(), (n, 1))
    disturbed = np.zeros(n, dtype=np.int8)
    intervals = []
    for start, dur, typ in disturbances:
        sel = (t >= start) & (t < start + dur)
        ramp = np.clip(np.minimum(t - start, start + dur - t) / 0.5, 0, 1)[sel, None]
        if typ == "magnitude":
            v = rng.normal(size=3)
            v *= 0.3 * B_TOTAL_T / np.linalg.norm(v)
            b_n[sel] += ramp * v
            disturbed[sel] = 1
        elif typ == "rotation":
            ang = np.radians(25.0) * ramp[:, 0]
            c, s = np.cos(ang), np.sin(ang)
            bn = b_n[sel].copy()
            b_n[sel, 0] = c * bn[:, 0] - s * bn[:, 1]
            b_n[sel, 1] = s * bn[:, 0] + c * bn[:, 1]
            disturbed[sel] = 2
        else:
            raise ValueError(typ)
        intervals.append((start, start + dur, typ))
    m_clean = fr.quat_rotate(q_inv, b_n)
    gyro = rate.copy()
    accel = f_b.copy()
    mag = m_clean.copy()
    hard = np.zeros(3)
    soft = np.eye(3)
    if iron:
        hard = rng.normal(size=3) * 0.15 * B_TOTAL_T
        a = rng.normal(size=(3, 3)) * 0.04
        soft = np.eye(3) + 0.5 * (a + a.T)
        mag = m_clean @ soft.T + hard
    if noise:
        gyro += np.radians(np.asarray(gyro_bias_dps))
        gyro += _gm(rng, n, dt, np.radians(0.05), 200.0)
        gyro += rng.normal(size=(n, 3)) * np.radians(0.1) * np.sqrt(rate_hz / 2)
        accel += np.array([-0.061, -0.005, 0.182]) * 0.5
        accel += _gm(rng, n, dt, 0.02, 300.0)
        accel += rng.normal(size=(n, 3)) * 0.001 * np.sqrt(rate_hz / 2)
        mag += rng.normal(size=(n, 3)) * 0.002 * B_TOTAL_T
    return Motion(t, q, gyro, accel, mag, m_clean, disturbed, intervals, hard, soft)


def heading_error_deg(est_deg, true_deg):
    return fr.wrap_deg(np.asarray(est_deg) - np.asarray(true_deg))
