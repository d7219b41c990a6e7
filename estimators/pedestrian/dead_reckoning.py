"""PNS dead reckoning and walking direction (thesis §3.5.1, §3.5.3–3.5.5, §6.3.2).

Dead reckoning: ``N_{k+1} = N_k + d_k·cos ψ_k``, ``E_{k+1} = E_k + d_k·sin ψ_k`` with
``d_k = v_k·(t_{k+1} − t_k)`` (m), ψ the walking azimuth (rad, from north clockwise).

Constrained mode (device fixed on the body): ψ = device heading + constant device-to-walking
offset, the offset estimated from the GPS course while walking (circular mean,
:func:`estimate_heading_offset`).

Unconstrained mode (device moving relative to the walker, §3.5.4) — method chosen here:

1. project the specific force into NED with the device attitude (quaternion body→NED, (w,x,y,z)):
   horizontal ``a_N, a_E`` and vertical up ``a_U = −(f_D + g)``;
2. demodulate every channel at the local step frequency f (phase ``φ_k = 2π Σ f/fs``) and average
   over a window (a lock-in amplifier, window means removed): complex amplitudes ``Z_N, Z_E, Z_U``
   of the step-frequency component. Lateral sway is at the stride frequency f/2 and drops out;
3. the principal horizontal direction of that component, ``θ = ½·atan2(2·Re(Z_N Z_E*),
   |Z_N|² − |Z_E|²)`` (axis of the acceleration ellipse), is the walking axis;
4. 180° ambiguity: in walking (inverted pendulum) the forward acceleration leads the vertical one
   by a quarter step — it is maximal a quarter period before the vertical peak of heel strike and
   negative (braking) after it. With ``Z_F`` the amplitude along θ, ``Im(Z_F·Z_U*) > 0`` for the
   forward sense; otherwise θ + π (``forward_leads_vertical=False`` flips the convention);
5. the device-to-walking offset ``wrap(θ − ψ_device)`` (device heading averaged over the same
   window) is averaged (circular running mean) since the last detected device move, and the
   walking azimuth is ``ψ_device + offset``: the gyro-stable heading follows turns immediately
   while the offset absorbs the noise of the acceleration estimate;
6. device moves: the gravity direction in the body frame (1 s mean of the specific force) turns by
   more than ``move_tilt_deg`` within ``move_compare_s``, or the current offset departs from the
   running offset by more than ``move_offset_deg`` — the device-to-walker relation jumped; the
   offset average restarts after ``offset_settle_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from estimators import frames

from .speed_model import LinearSpeedModel, SpeedClassTable
from .step_frequency import (
    DEFAULT_BAND_HZ,
    cumsum0,
    sliding_periodogram_frequency,
    window_bounds,
)

GRAVITY_MPS2 = 9.80665


# --------------------------------------------------------------------------- dead reckoning
def dead_reckon(time_s, speed_mps, azimuth_rad, north0_m: float = 0.0, east0_m: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Positions (m) at every epoch from speed (m/s) and walking azimuth (rad) (§3.5.1)."""
    t = np.asarray(time_s, float)
    v = np.asarray(speed_mps, float)
    psi = np.asarray(azimuth_rad, float)
    d = v[:-1] * np.diff(t)
    north = north0_m + cumsum0(d * np.cos(psi[:-1]))
    east = east0_m + cumsum0(d * np.sin(psi[:-1]))
    return north, east


def dead_reckon_steps(step_length_m, azimuth_rad, north0_m: float = 0.0, east0_m: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Step-tagged dead reckoning: one position per step (first = start), m."""
    d = np.asarray(step_length_m, float)
    psi = np.asarray(azimuth_rad, float)
    return north0_m + cumsum0(d * np.cos(psi)), east0_m + cumsum0(d * np.sin(psi))


def circular_mean_rad(angles_rad, weights=None) -> tuple[float, float]:
    """Circular mean (rad, [−π, π)) and circular standard deviation ``sqrt(−2 ln R)`` (rad)."""
    a = np.asarray(angles_rad, float)
    w = np.ones_like(a) if weights is None else np.asarray(weights, float)
    ok = np.isfinite(a) & np.isfinite(w)
    if not np.any(ok):
        return float("nan"), float("nan")
    c = np.sum(w[ok] * np.cos(a[ok])) / np.sum(w[ok])
    s = np.sum(w[ok] * np.sin(a[ok])) / np.sum(w[ok])
    r = min(math.hypot(c, s), 1.0)
    std = math.sqrt(max(-2 * math.log(max(r, 1e-300)), 0.0))
    return float(frames.wrap_rad(math.atan2(s, c))), float(std)


def estimate_heading_offset(gps_course_rad, device_heading_rad, gps_speed_mps=None,
                            walking=None, min_speed_mps: float = 0.5) -> tuple[float, float, int]:
    """Constant device-to-walking offset ``wrap(course − device heading)`` (rad) from GPS course
    while walking (speed ≥ ``min_speed_mps``): circular mean, circular std (rad), epochs used."""
    off = frames.wrap_rad(np.asarray(gps_course_rad, float) - np.asarray(device_heading_rad, float))
    sel = np.isfinite(off)
    if gps_speed_mps is not None:
        sel &= np.asarray(gps_speed_mps, float) >= min_speed_mps
    if walking is not None:
        sel &= np.asarray(walking, bool)
    mean, std = circular_mean_rad(off[sel])
    return mean, std, int(np.count_nonzero(sel))


# --------------------------------------------------------------------------- walking direction
@dataclass
class PnsSettings:
    """Settings of :class:`PnsNavigator` / :func:`pns_batch` (window lengths in s)."""

    window_s: float = 2.0  # speed-model features and FREQ window (causal)
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ
    walking_window_s: float = 1.0
    walking_variance_min_m2ps4: float = 0.25
    unconstrained: bool = False
    direction_window_s: float = 2.0
    forward_leads_vertical: bool = True
    tilt_window_s: float = 1.0
    move_compare_s: float = 1.0
    move_tilt_deg: float = 20.0
    move_offset_deg: float = 45.0
    move_holdoff_s: float = 2.0
    offset_settle_s: float = 1.0
    offset_min_s: float = 2.0  # before this much averaged offset, use the raw direction
    gravity_mps2: float = GRAVITY_MPS2


def _nav_accel(specific_force_frd_mps2, quat_b2n_wxyz, gravity_mps2):
    """(N, E, Up) acceleration (m/s²) from FRD specific force and the body→NED quaternion."""
    f_n = frames.quat_rotate(np.asarray(quat_b2n_wxyz, float),
                             np.asarray(specific_force_frd_mps2, float))
    return np.stack([f_n[..., 0], f_n[..., 1], -(f_n[..., 2] + gravity_mps2)], axis=-1)


def _direction_from_amplitudes(z_n, z_e, z_u, forward_leads_vertical=True):
    """Walking axis, sign-resolved (rad), and the two quality figures (linearity ∈ [0, 1],
    phase-sign coherence ∈ [−1, 1]) from step-frequency complex amplitudes (module doc, 3–4)."""
    c_nn = np.abs(z_n) ** 2
    c_ee = np.abs(z_e) ** 2
    c_ne = np.real(z_n * np.conj(z_e))
    theta = 0.5 * np.arctan2(2 * c_ne, c_nn - c_ee)
    z_f = np.cos(theta) * z_n + np.sin(theta) * z_e
    cross = z_f * np.conj(z_u)
    s = np.imag(cross)
    if not forward_leads_vertical:
        s = -s
    theta = np.where(s < 0, theta + np.pi, theta)
    tr = c_nn + c_ee
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.sqrt((c_nn - c_ee) ** 2 + 4 * c_ne**2)
        linearity = np.where(tr > 0, lam / tr, 0.0)
        coherence = np.where(np.abs(cross) > 0, np.abs(s) / np.abs(cross), 0.0)
    return frames.wrap_rad(theta), linearity, coherence


@dataclass(frozen=True)
class WalkingDirection:
    """Per-sample unconstrained walking-direction estimate (rad) and its quality figures."""

    azimuth_rad: np.ndarray
    linearity: np.ndarray
    coherence: np.ndarray


def walking_direction(specific_force_frd_mps2, quat_b2n_wxyz, sample_rate_hz: float,
                      step_freq_hz, window_s: float = 2.0, centred: bool = False,
                      forward_leads_vertical: bool = True,
                      gravity_mps2: float = GRAVITY_MPS2) -> WalkingDirection:
    """Raw unconstrained walking direction at every sample (module doc, steps 1–4)."""
    acc = _nav_accel(specific_force_frd_mps2, quat_b2n_wxyz, gravity_mps2)
    n = acc.shape[0]
    f = np.asarray(step_freq_hz, float)
    f = np.where(np.isfinite(f), f, 0.0)
    phase = 2 * np.pi * np.cumsum(f) / sample_rate_hz
    ph = np.exp(-1j * phase)
    lo, hi = window_bounds(n, max(int(round(window_s * sample_rate_hz)), 2), centred)
    cnt = (hi - lo).astype(float)
    s_ph = cumsum0(ph)
    sum_ph = s_ph[hi] - s_ph[lo]
    z = []
    for c in range(3):
        x = acc[:, c] - acc[:, c].mean()
        sx = cumsum0(x)
        m = (sx[hi] - sx[lo]) / cnt
        sz = cumsum0(x * ph)
        z.append(((sz[hi] - sz[lo]) - m * sum_ph) / cnt)
    az, lin, coh = _direction_from_amplitudes(*z, forward_leads_vertical)
    return WalkingDirection(az, lin, coh)


@numba.njit(cache=True)
def _causal_features(ring, pos, count, n_walk, ph_re, ph_im, grid_hz):
    """MEAN, STD (population) of the ``count`` newest samples of the ring buffer (``pos``: the
    next write index), the variance of the ``n_walk`` newest and FREQ: the peak of the
    mean-removed DFT power on the ``grid_hz`` phasors (window-start phase), refined by a
    parabola on log power (:func:`estimators.pedestrian.step_frequency._parabolic_offset`)."""
    size = ring.size
    start = (pos - count) % size
    mean = 0.0
    for i in range(count):
        mean += ring[(start + i) % size]
    mean /= count
    var = 0.0
    for i in range(count):
        d = ring[(start + i) % size] - mean
        var += d * d
    std = math.sqrt(var / count)
    nw = min(n_walk, count)
    mw = 0.0
    for i in range(count - nw, count):
        mw += ring[(start + i) % size]
    mw /= nw
    vw = 0.0
    for i in range(count - nw, count):
        d = ring[(start + i) % size] - mw
        vw += d * d
    vw /= nw
    n_grid = grid_hz.size
    power = np.empty(n_grid)
    for g in range(n_grid):
        xr = 0.0
        xi = 0.0
        for i in range(count):
            y = ring[(start + i) % size] - mean
            xr += ph_re[g, i] * y
            xi += ph_im[g, i] * y
        power[g] = (xr * xr + xi * xi) / count
    k = int(np.argmax(power))
    if power[k] <= 0.0:
        return mean, std, vw, np.nan
    off = 0.0
    if 0 < k < n_grid - 1:
        ym1 = math.log(max(power[k - 1], 1e-300))
        y0 = math.log(power[k])
        yp1 = math.log(max(power[k + 1], 1e-300))
        den = ym1 - 2.0 * y0 + yp1
        if den < 0.0:
            o = 0.5 * (ym1 - yp1) / den
            if np.isfinite(o):
                off = min(max(o, -0.5), 0.5)
    return mean, std, vw, grid_hz[k] + off * (grid_hz[1] - grid_hz[0])


@numba.njit(cache=True)
def _unconstrained_step(dirbuf, fbuf, gbuf, st, f_b, q, gravity, phase, psi_dev, fwd):
    """One sample of the streaming unconstrained direction (:meth:`PnsNavigator._unconstrained`)
    on ring buffers: ``dirbuf`` rows (acc N, E, Up m/s², phasor re, im, device heading rad),
    ``fbuf`` the specific force, ``gbuf`` the normalised gravity directions; ``st`` = [dir
    next, dir count, f next, f count, g next, g count]. Returns (raw azimuth, raw offset, tilt
    change), rad."""
    # navigation-frame acceleration: v' = v + w·t + u×t, t = 2·u×v (frames.quat_rotate)
    w, ux, uy, uz = q[0], q[1], q[2], q[3]
    tx = 2.0 * (uy * f_b[2] - uz * f_b[1])
    ty = 2.0 * (uz * f_b[0] - ux * f_b[2])
    tz = 2.0 * (ux * f_b[1] - uy * f_b[0])
    fn = f_b[0] + w * tx + (uy * tz - uz * ty)
    fe = f_b[1] + w * ty + (uz * tx - ux * tz)
    fd = f_b[2] + w * tz + (ux * ty - uy * tx)
    n_dir = dirbuf.shape[0]
    k = int(st[0])
    dirbuf[k, 0], dirbuf[k, 1], dirbuf[k, 2] = fn, fe, -(fd + gravity)
    dirbuf[k, 3], dirbuf[k, 4], dirbuf[k, 5] = math.cos(phase), -math.sin(phase), psi_dev
    st[0] = (k + 1) % n_dir
    st[1] = min(st[1] + 1, n_dir)
    cnt = int(st[1])
    start = (int(st[0]) - cnt) % n_dir
    z = np.zeros(3, np.complex128)
    sum_ph = 0j
    sc = 0.0
    ss = 0.0
    for c in range(3):
        sx = 0.0
        sxp = 0j
        for i in range(cnt):
            r = (start + i) % n_dir
            ph = complex(dirbuf[r, 3], dirbuf[r, 4])
            sx += dirbuf[r, c]
            sxp += dirbuf[r, c] * ph
            if c == 0:
                sum_ph += ph
                sc += math.cos(dirbuf[r, 5])
                ss += math.sin(dirbuf[r, 5])
        z[c] = (sxp - sx / cnt * sum_ph) / cnt
    c_nn = z[0].real ** 2 + z[0].imag ** 2
    c_ee = z[1].real ** 2 + z[1].imag ** 2
    c_ne = (z[0] * np.conj(z[1])).real
    theta = 0.5 * math.atan2(2.0 * c_ne, c_nn - c_ee)
    z_f = math.cos(theta) * z[0] + math.sin(theta) * z[1]
    s_im = (z_f * np.conj(z[2])).imag
    if not fwd:
        s_im = -s_im
    if s_im < 0:
        theta += np.pi
    raw_az = (theta + np.pi) % (2.0 * np.pi) - np.pi
    psi_win = math.atan2(ss, sc)
    raw_off = (raw_az - psi_win + np.pi) % (2.0 * np.pi) - np.pi
    # tilt change of the body-frame gravity direction over move_compare_s
    n_f = fbuf.shape[0]
    k = int(st[2])
    fbuf[k, 0], fbuf[k, 1], fbuf[k, 2] = f_b[0], f_b[1], f_b[2]
    st[2] = (k + 1) % n_f
    st[3] = min(st[3] + 1, n_f)
    gx = gy = gz = 0.0
    for i in range(int(st[3])):
        r = (int(st[2]) - 1 - i) % n_f
        gx += fbuf[r, 0]
        gy += fbuf[r, 1]
        gz += fbuf[r, 2]
    norm = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-12)
    n_g = gbuf.shape[0]
    k = int(st[4])
    gbuf[k, 0], gbuf[k, 1], gbuf[k, 2] = gx / norm, gy / norm, gz / norm
    st[4] = (k + 1) % n_g
    st[5] = min(st[5] + 1, n_g)
    old = (int(st[4]) - int(st[5])) % n_g  # lag_tilt samples ago (the first one until then)
    dot = gbuf[k, 0] * gbuf[old, 0] + gbuf[k, 1] * gbuf[old, 1] + gbuf[k, 2] * gbuf[old, 2]
    return raw_az, raw_off, math.acos(max(-1.0, min(1.0, dot)))


# OffsetTracker state vector (float64, so one compiled kernel serves batch and streaming)
_SUM_C, _SUM_S, _COUNT, _SETTLE, _HOLDOFF, _OFFSET, _MOVES = range(7)


@numba.njit(cache=True)
def _track_offsets(raw_off, tilt, walk, psi_dev, raw_az, state, min_count, move_offset_rad,
                   move_tilt_rad, settle_n, holdoff_n, az_out, off_out, moved_out):
    """Steps 5–6 of the module doc over samples, updating ``state`` in place: after a holdoff,
    a tilt turn or an offset jump restarts the circular running mean (after ``settle_n``); the
    azimuth is device heading + offset once ``min_count`` samples are averaged, else the raw."""
    for k in range(raw_off.size):
        r = raw_off[k]
        usable = walk[k] and np.isfinite(r)
        moved = False
        if state[_HOLDOFF] > 0:
            state[_HOLDOFF] -= 1
        elif usable:
            d = (r - state[_OFFSET] + np.pi) % (2.0 * np.pi) - np.pi
            jump = state[_COUNT] >= min_count and abs(d) > move_offset_rad
            if tilt[k] > move_tilt_rad or jump:
                moved = True
                state[_MOVES] += 1
                state[_SUM_C] = 0.0
                state[_SUM_S] = 0.0
                state[_COUNT] = 0
                state[_OFFSET] = np.nan
                state[_SETTLE] = settle_n
                state[_HOLDOFF] = holdoff_n
        if state[_SETTLE] > 0:
            state[_SETTLE] -= 1
        elif usable:
            state[_SUM_C] += math.cos(r)
            state[_SUM_S] += math.sin(r)
            state[_COUNT] += 1
            state[_OFFSET] = math.atan2(state[_SUM_S], state[_SUM_C])
        moved_out[k] = moved
        off_out[k] = state[_OFFSET]
        if state[_COUNT] >= min_count and np.isfinite(state[_OFFSET]):
            az_out[k] = (psi_dev[k] + state[_OFFSET] + np.pi) % (2.0 * np.pi) - np.pi
        else:
            az_out[k] = raw_az[k]


class OffsetTracker:
    """Device-to-walking offset: circular running mean since the last device move, with move
    detection (module doc, steps 5–6). Batch (:meth:`run`) and streaming (:meth:`step`) share
    one compiled kernel and its state."""

    def __init__(self, sample_rate_hz: float, settings: PnsSettings):
        s = settings
        self.state = np.zeros(7)
        self.state[_OFFSET] = np.nan
        self._params = (float(s.offset_min_s * sample_rate_hz), math.radians(s.move_offset_deg),
                        math.radians(s.move_tilt_deg), float(int(s.offset_settle_s
                                                                  * sample_rate_hz)),
                        float(int(s.move_holdoff_s * sample_rate_hz)))

    @property
    def offset_rad(self) -> float:
        return float(self.state[_OFFSET])

    @property
    def moves(self) -> int:
        return int(self.state[_MOVES])

    def run(self, raw_offset_rad, tilt_change_rad, walking, device_heading_rad,
            raw_azimuth_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per sample: raw offset and body-gravity turn over ``move_compare_s`` (rad), walking
        flag, device heading and raw walking azimuth (rad) → (azimuth, offset, moved)."""
        raw = np.ascontiguousarray(raw_offset_rad, np.float64)
        n = raw.size
        az, off, moved = np.empty(n), np.empty(n), np.zeros(n, np.bool_)
        _track_offsets(raw, np.ascontiguousarray(tilt_change_rad, np.float64),
                       np.ascontiguousarray(walking, np.bool_),
                       np.ascontiguousarray(device_heading_rad, np.float64),
                       np.ascontiguousarray(raw_azimuth_rad, np.float64), self.state,
                       *self._params, az, off, moved)
        return az, off, moved

    def step(self, raw_offset_rad: float, tilt_change_rad: float, walking: bool,
             device_heading_rad: float, raw_azimuth_rad: float) -> tuple[float, bool]:
        """One sample of :meth:`run`: (walking azimuth rad, device moved)."""
        az, _, moved = self.run([raw_offset_rad], [tilt_change_rad], [walking],
                                [device_heading_rad], [raw_azimuth_rad])
        return float(az[0]), bool(moved[0])


def _circular_window_mean(angle_rad, lo, hi):
    sc, ss = cumsum0(np.cos(angle_rad)), cumsum0(np.sin(angle_rad))
    return np.arctan2(ss[hi] - ss[lo], sc[hi] - sc[lo])


def _tilt_change(specific_force_frd_mps2, sample_rate_hz, settings):
    """Angle (rad) between the body-frame gravity direction (mean specific force over
    ``tilt_window_s``, causal) now and ``move_compare_s`` earlier."""
    f = np.asarray(specific_force_frd_mps2, float)
    n = f.shape[0]
    lo, hi = window_bounds(n, max(int(round(settings.tilt_window_s * sample_rate_hz)), 1), False)
    s_f = cumsum0(f, axis=0)
    g = s_f[hi] - s_f[lo]
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    lag = max(int(round(settings.move_compare_s * sample_rate_hz)), 1)
    prev = g[np.maximum(np.arange(n) - lag, 0)]
    return np.arccos(np.clip(np.einsum("ij,ij->i", g, prev), -1.0, 1.0))


@dataclass(frozen=True)
class UnconstrainedDirection:
    """Walking azimuth (rad) of the unconstrained mode, the raw estimate, offset and moves."""

    azimuth_rad: np.ndarray
    raw_azimuth_rad: np.ndarray
    offset_rad: np.ndarray
    move_indices: np.ndarray


def unconstrained_walking_azimuth(specific_force_frd_mps2, quat_b2n_wxyz, sample_rate_hz: float,
                                  step_freq_hz, walking, device_heading_rad=None,
                                  settings: PnsSettings | None = None) -> UnconstrainedDirection:
    """Batch unconstrained walking azimuth (module doc, steps 1–6), causal like the streaming
    :class:`PnsNavigator`. ``device_heading_rad`` defaults to the EASR heading of the quaternion."""
    s = settings or PnsSettings()
    q = np.asarray(quat_b2n_wxyz, float)
    if device_heading_rad is None:
        device_heading_rad = np.deg2rad(frames.device_heading_deg(q))
    psi_dev = np.asarray(device_heading_rad, float)
    wd = walking_direction(specific_force_frd_mps2, q, sample_rate_hz, step_freq_hz,
                           s.direction_window_s, False, s.forward_leads_vertical, s.gravity_mps2)
    n = psi_dev.size
    lo, hi = window_bounds(n, max(int(round(s.direction_window_s * sample_rate_hz)), 2), False)
    psi_dev_win = _circular_window_mean(psi_dev, lo, hi)
    raw_off = frames.wrap_rad(wd.azimuth_rad - psi_dev_win)
    tilt = _tilt_change(specific_force_frd_mps2, sample_rate_hz, s)
    az, off, moved = OffsetTracker(sample_rate_hz, s).run(raw_off, tilt, walking, psi_dev,
                                                          wd.azimuth_rad)
    return UnconstrainedDirection(az, wd.azimuth_rad, off, np.flatnonzero(moved))


# --------------------------------------------------------------------------- navigator
SpeedModel = LinearSpeedModel | SpeedClassTable


@dataclass(frozen=True)
class PnsOutput:
    """Navigator output at one epoch (position before integrating this epoch's step)."""

    time_s: float
    north_m: float
    east_m: float
    speed_mps: float
    walking_azimuth_rad: float
    step_freq_hz: float
    walking: bool
    device_moved: bool
    mean_mps2: float = float("nan")
    """MEAN of the causal feature window (m/s²), as the speed model saw it."""
    std_mps2: float = float("nan")
    """STD of the causal feature window (m/s²)."""


class PnsNavigator:
    """Streaming PNS (§3.5.5, §6.3: speed model every sample over a causal window, walking by the
    variance threshold). ``update`` takes one IMU sample: FRD specific force (m/s²), the device
    attitude quaternion body→NED (needed in unconstrained mode) and/or the device heading (rad,
    e.g. the attitude filter's; defaults to the quaternion's EASR heading).

    Constrained: azimuth = device heading + ``heading_offset_rad``. Unconstrained
    (``settings.unconstrained``): :class:`OffsetTracker` on the acceleration-derived direction.
    """

    def __init__(self, sample_rate_hz: float, speed_model: SpeedModel,
                 settings: PnsSettings | None = None, north0_m: float = 0.0,
                 east0_m: float = 0.0, heading_offset_rad: float = 0.0):
        self.s = settings or PnsSettings()
        self.fs = float(sample_rate_hz)
        self.speed_model = speed_model
        self.heading_offset_rad = float(heading_offset_rad)
        self.north_m, self.east_m = float(north0_m), float(east0_m)
        self.n_feat = max(int(round(self.s.window_s * self.fs)), 2)
        self.n_walk = max(int(round(self.s.walking_window_s * self.fs)), 1)
        self.n_dir = max(int(round(self.s.direction_window_s * self.fs)), 2)
        self.n_tilt = max(int(round(self.s.tilt_window_s * self.fs)), 1)
        self.lag_tilt = max(int(round(self.s.move_compare_s * self.fs)), 1)
        self.grid_hz = np.arange(self.s.band_hz[0], self.s.band_hz[1] + 0.5 * self._grid_step(),
                                 self._grid_step())
        self.phasor = np.exp(-2j * np.pi * np.outer(self.grid_hz, np.arange(self.n_feat))
                             / self.fs)
        self._ring = np.zeros(self.n_feat)  # |f| of the feature window (ring buffer)
        self._ring_pos = 0
        self._ring_count = 0
        self._ph_re = np.ascontiguousarray(self.phasor.real)
        self._ph_im = np.ascontiguousarray(self.phasor.imag)
        self._dirbuf = np.zeros((self.n_dir, 6))  # ring buffers of _unconstrained_step
        self._fbuf = np.zeros((self.n_tilt, 3))
        self._gbuf = np.zeros((self.lag_tilt + 1, 3))
        self._ring_state = np.zeros(6)
        self.phase_rad = 0.0
        self.first = True
        self.tracker = OffsetTracker(self.fs, self.s)
        self.prev: tuple[float, float, float] | None = None  # (time, speed, azimuth)

    def _grid_step(self) -> float:
        return min(0.4 / self.s.window_s, 0.2)

    def update(self, time_s: float, specific_force_frd_mps2, quat_b2n_wxyz=None,
               device_heading_rad: float | None = None) -> PnsOutput:
        s = self.s
        f_b = np.asarray(specific_force_frd_mps2, float)
        # integrate the previous epoch (rectangle rule, as dead_reckon)
        if self.prev is not None:
            t0, v0, psi0 = self.prev
            d = v0 * (time_s - t0)
            self.north_m += d * math.cos(psi0)
            self.east_m += d * math.sin(psi0)
        north, east = self.north_m, self.east_m
        self._ring[self._ring_pos] = math.sqrt(float(f_b @ f_b))
        self._ring_pos = (self._ring_pos + 1) % self.n_feat
        self._ring_count = min(self._ring_count + 1, self.n_feat)
        mean, std, var_w, freq = _causal_features(self._ring, self._ring_pos, self._ring_count,
                                                  self.n_walk, self._ph_re, self._ph_im,
                                                  self.grid_hz)
        walking = var_w > s.walking_variance_min_m2ps4
        if isinstance(self.speed_model, LinearSpeedModel):
            c = self.speed_model
            v = max(c.coef_mean_s * mean + c.coef_freq_m * freq + c.coef_std_s * std, 0.0)
        else:
            v = float(self.speed_model.speed_mps([mean], [freq], [std])[0])
        v = v if walking and math.isfinite(v) else 0.0
        if device_heading_rad is None:
            if quat_b2n_wxyz is None:
                raise ValueError("need the device heading or the attitude quaternion")
            device_heading_rad = math.radians(float(frames.device_heading_deg(
                np.asarray(quat_b2n_wxyz, float))))
        moved = False
        if s.unconstrained:
            if quat_b2n_wxyz is None:
                raise ValueError("unconstrained mode needs the attitude quaternion")
            psi, moved = self._unconstrained(f_b, np.asarray(quat_b2n_wxyz, float),
                                             float(device_heading_rad), freq, walking)
        else:
            psi = float(frames.wrap_rad(device_heading_rad + self.heading_offset_rad))
        self.prev = (float(time_s), v, psi)
        return PnsOutput(float(time_s), north, east, v, psi, freq, walking, moved, mean, std)

    def _unconstrained(self, f_b, q, psi_dev, freq, walking) -> tuple[float, bool]:
        s = self.s
        self.phase_rad += 2 * math.pi * (freq if math.isfinite(freq) else 0.0) / self.fs
        raw_az, raw_off, tilt = _unconstrained_step(
            self._dirbuf, self._fbuf, self._gbuf, self._ring_state,
            np.ascontiguousarray(f_b, np.float64), np.ascontiguousarray(q, np.float64),
            float(s.gravity_mps2), self.phase_rad, float(psi_dev), bool(s.forward_leads_vertical))
        return self.tracker.step(raw_off, tilt, walking, psi_dev, raw_az)


@dataclass(frozen=True)
class PnsTrack:
    """Batch PNS output arrays (per IMU sample)."""

    time_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    speed_mps: np.ndarray
    walking_azimuth_rad: np.ndarray
    step_freq_hz: np.ndarray
    walking: np.ndarray
    move_indices: np.ndarray


def pns_batch(time_s, specific_force_frd_mps2, speed_model: SpeedModel, sample_rate_hz: float,
              quat_b2n_wxyz=None, device_heading_rad=None, settings: PnsSettings | None = None,
              north0_m: float = 0.0, east0_m: float = 0.0, heading_offset_rad: float = 0.0
              ) -> PnsTrack:
    """Batch form of :class:`PnsNavigator` (same causal windows, same results), vectorised."""
    from .features import accel_norm_mps2, time_window_features
    from .steps import sliding_variance

    s = settings or PnsSettings()
    t = np.asarray(time_s, float)
    f_b = np.asarray(specific_force_frd_mps2, float)
    a = accel_norm_mps2(f_b)
    feat = time_window_features(a, sample_rate_hz, s.window_s, False, with_freq=False)
    freq = sliding_periodogram_frequency(a, sample_rate_hz, s.window_s, False, s.band_hz)
    walking = sliding_variance(a, sample_rate_hz, s.walking_window_s) > s.walking_variance_min_m2ps4
    v = speed_model.speed_mps(feat.mean_mps2, freq, feat.rms1_mps2)
    v = np.where(walking & np.isfinite(v), v, 0.0)
    if device_heading_rad is None:
        if quat_b2n_wxyz is None:
            raise ValueError("need the device heading or the attitude quaternion")
        device_heading_rad = np.deg2rad(frames.device_heading_deg(np.asarray(quat_b2n_wxyz)))
    psi_dev = np.asarray(device_heading_rad, float)
    moves = np.empty(0, int)
    if s.unconstrained:
        if quat_b2n_wxyz is None:
            raise ValueError("unconstrained mode needs the attitude quaternion")
        u = unconstrained_walking_azimuth(f_b, quat_b2n_wxyz, sample_rate_hz, freq, walking,
                                          psi_dev, s)
        psi, moves = u.azimuth_rad, u.move_indices
    else:
        psi = frames.wrap_rad(psi_dev + heading_offset_rad)
    north, east = dead_reckon(t, v, psi, north0_m, east0_m)
    return PnsTrack(t, north, east, v, psi, freq, walking, moves)
