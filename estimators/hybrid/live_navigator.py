"""Causal pedestrian navigator for the live view: attitude filter → PNS features → hybrid EKF.

The replay chain (attitude stage, PNS stage, :func:`estimators.hybrid.loose_ped_ekf.run_hybrid`)
is batch code: it calibrates the magnetometer and the speed model on the whole walk and averages
over centred windows. This navigator runs the thesis's real-time system (§6.3.3) one IMU sample
and one GPS epoch at a time, with only what is known at that instant:

* :class:`estimators.attitude.filter.AttitudeFilter` (streaming) gives the device heading and
  the magnetic-interference flag;
* :class:`estimators.pedestrian.dead_reckoning.PnsNavigator` gives the causal features MEAN,
  FREQ, STD (m/s², Hz, m/s²) and the walking flag; the device heading is averaged over the last
  stride (two steps at the current FREQ), as the replay's PNS does over a centred stride;
* :class:`estimators.hybrid.loose_ped_ekf.PedestrianHybridEkf` propagates every ``step_s``
  with the speed model ``v = A·MEAN + B·FREQ + C·STD`` (coefficients starting from the prior
  and estimated online from the GPS speed) and updates with each GPS epoch that passes the
  quality monitor. The stride-averaged filter heading is the primary walking heading ψ_p (plus
  the offset state); while the filter trusts the magnetometer and sees no interference it also
  measures the heading-bias state at ``heading_rate_hz`` (``z = wrap(ψ_p − (ψ_p − b̂)) = b̂``:
  the primary is then unbiased), so that the bias cannot drift through an outage; during
  interference it drifts with ``q_bias_rate_interference``. Without that aiding, a bias rate
  learnt from noisy courses ran on through indoor-walk seed 0's first outage: 36 m instead of
  12 m.
* Device moves (PNS ``auto`` mode): the offset σ is re-opened at the first accepted fix after
  each move the PNS detects (``walking_mode``).

Alignment: the EKF starts at the first fix that passes the quality monitor (its position, σ from
the fix). The device-to-walking offset is then unknown, so its state starts with
σ = ``sigma_offset_unknown_rad`` (π: any offset); the first GPS course updates while walking
estimate it (the course measurement is linear in the offset). A fix that arrives after IMU
samples of later times (receiver and serial latency) is moved to the navigator's time along its
GPS velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from estimators.attitude import filter as af
from estimators.hybrid.gps_quality import GpsEpoch, QualityMonitor
from estimators.hybrid.loose_ped_ekf import (
    MODE_MEMS,
    EpochRecord,
    HybridSettings,
    PedestrianHybridEkf,
    alignment_sigma_m,
    unaligned_record,
)
from estimators.pedestrian import dead_reckoning as dr
from estimators.pedestrian.speed_model import LinearSpeedModel

MAX_SHIFT_S = 2.0
"""A late fix is moved along its velocity by at most this much (s); older ones are used as is."""
WALKING_MODES = ("auto", "constrained", "unconstrained")
I_OFFSET = 4  # the offset's index in the EKF's error state (loose_ped_ekf module doc)
I_COEF = slice(5, 8)  # the coefficients' (δA, δB, δC)
OUTAGE_S = 2.5
"""No accepted fix for this long (s): the mode is MEMS standalone."""


@dataclass
class LiveNavigatorSettings:
    """The chain's settings: the attitude filter's, the hybrid EKF's, the PNS feature windows,
    the prior speed coefficients (A s, B m, C s) and the offset σ at alignment (rad)."""

    attitude: af.Settings = field(default_factory=af.Settings)
    hybrid: HybridSettings = field(default_factory=HybridSettings)
    pns: dr.PnsSettings = field(default_factory=dr.PnsSettings)
    coefficients: tuple = (0.0, 0.0, 0.0)
    coefficient_cov: tuple | None = None
    """Covariance (3×3, row-major) of the prior coefficients, e.g. the stored walker-population
    prior's: the EKF's initial coefficient block (None: ``hybrid.sigma_init_coef``, which suits
    coefficients already calibrated on the walk, as the replay's are)."""
    sigma_offset_unknown_rad: float = math.pi
    sigma_offset_move_rad: float = math.radians(30.0)
    """Offset σ re-opened after a device move (``auto``). Not π, with which the one course right
    after it sets the offset wholesale: on indoor-walk seed 5 an outage starting there kept a
    38° walking-direction error (p95 78.7 m); with 30°, 30° (61.3 m), handheld-walk seeds 0 and
    3 within 0.2 m of π. The rest of seed 5's error is not explained: the device heading stays
    within 4°, the replay's unconstrained direction gets 2.7 m."""
    walking_gap_fill_s: float = 0.6
    """Standing shorter than this (s) stays walking: the causal half of the replay's gap filling
    (:func:`estimators.pedestrian.steps.detect_walking`), so that a variance dipping under its
    threshold between steps neither stops the speed model nor rejects the fixes of a walker."""
    walking_mode: str = "auto"
    """``constrained``: device heading + the offset state; ``unconstrained``: the PNS's
    acceleration-derived direction (:class:`estimators.pedestrian.dead_reckoning.
    OffsetTracker`); ``auto``: constrained, the offset σ reset to ``sigma_offset_move_rad``
    at the first accepted fix after a device move the PNS detects, so that the next GPS
    courses learn the new offset. Not the tracker: on the simulated pocket walks its causal
    direction scatters 5× more than the device heading (72° vs 14° RMS; the replay's centred
    one works)."""


@dataclass(frozen=True)
class LiveFix:
    """The navigator's estimate after a propagation step: time (s), N, E (m from the origin),
    2-D σ (m), walking direction ψ̂ (rad from north), speed (m/s), device heading (deg),
    mode (``loose_ped_ekf`` MODE_*)."""

    t_s: float
    north_m: float
    east_m: float
    sigma_2d_m: float
    psi_rad: float
    speed_mps: float
    heading_deg: float
    mode: int


@numba.njit(cache=True)
def _circular_mean_newest(cos_ring, sin_ring, pos, n):
    """Circular mean (rad) of the ``n`` newest angles of a cos/sin ring (``pos``: next write)."""
    c = 0.0
    s = 0.0
    size = cos_ring.size
    for i in range(1, n + 1):
        k = (pos - i) % size
        c += cos_ring[k]
        s += sin_ring[k]
    return math.atan2(s, c)


class LiveNavigator:
    """One :meth:`imu` call per IMU sample (FRD gyro rad/s, specific force m/s², field T) and one
    :meth:`gps` per fix, in arrival order; estimates accumulate in :attr:`fixes` (drained by the
    caller) and GPS decisions in :attr:`records`."""

    def __init__(self, settings: LiveNavigatorSettings, sample_rate_hz: float, t0_ns: int = 0):
        """``t0_ns``: the instant IMU time 0 s stands for, on the clock of the fixes' ``t_ns``."""
        s = settings
        self.t0_ns = int(t0_ns)
        self.s = s
        self.hybrid = replace(s.hybrid, sigma_init_offset_rad=s.sigma_offset_unknown_rad)
        self._next_heading_s = -math.inf
        self._walked_s = -math.inf  # last sample the PNS called walking (s)
        if s.walking_mode not in WALKING_MODES:
            raise ValueError(f"walking_mode must be one of {WALKING_MODES}, "
                             f"got {s.walking_mode!r}")
        self.att = af.AttitudeFilter(s.attitude)
        self.pns = dr.PnsNavigator(sample_rate_hz, LinearSpeedModel(*map(float, s.coefficients)),
                                   replace(s.pns, unconstrained=s.walking_mode != "constrained"))
        self.unconstrained = s.walking_mode == "unconstrained"
        self.moves = 0  # device moves detected by the PNS
        self._offset_suspect = False  # a move since the last accepted fix
        self.fs = float(sample_rate_hz)
        n_dir = max(int(round(s.pns.window_s * self.fs)), 2)
        self._cos = np.zeros(n_dir)  # ring buffers of the device heading's cos and sin
        self._sin = np.zeros(n_dir)
        self._ring_pos = 0
        self._ring_count = 0
        self.monitor = QualityMonitor(self.hybrid.rules)
        self.ekf: PedestrianHybridEkf | None = None
        self._buf: list[tuple] = []  # (dt, MEAN, FREQ, STD, walking, ψ_p, interference)
        self._last: tuple | None = None  # (t, features, walking, ψ_p, interference)
        self._step_t0 = float("nan")
        self.heading_deg = float("nan")
        self.mode = MODE_MEMS
        self._accepted_t = -math.inf  # time of the last accepted fix (s)
        self.fixes: list[LiveFix] = []
        self.records: list[EpochRecord] = []

    # -- inputs ---------------------------------------------------------------------------------
    def imu(self, t_s: float, gyro_frd_radps, accel_frd_mps2, mag_frd_T) -> None:
        out = self.att.update(t_s, gyro_frd_radps, accel_frd_mps2, mag_frd_T)
        if not out.flags.initialised or not math.isfinite(out.heading_deg):
            return
        self.heading_deg = out.heading_deg
        psi_dev = math.radians(out.heading_deg)
        p = self.pns.update(t_s, accel_frd_mps2, out.quat_wxyz, psi_dev)
        size = self._cos.size
        self._cos[self._ring_pos] = math.cos(psi_dev)
        self._sin[self._ring_pos] = math.sin(psi_dev)
        self._ring_pos = (self._ring_pos + 1) % size
        self._ring_count = n = min(self._ring_count + 1, size)
        if p.walking and math.isfinite(p.step_freq_hz) and p.step_freq_hz > 0:
            n = min(n, max(2, int(round(2.0 * self.fs / p.step_freq_hz))))
        psi_p = _circular_mean_newest(self._cos, self._sin, self._ring_pos, n)
        if p.device_moved:
            self._device_moved()
        if self.unconstrained:
            psi_p = p.walking_azimuth_rad
        f = np.array([p.mean_mps2, p.step_freq_hz, p.std_mps2])
        f = np.where(np.isfinite(f), f, 0.0)
        if p.walking:
            self._walked_s = float(t_s)
        walking = float(t_s) - self._walked_s < self.s.walking_gap_fill_s
        if self._last is not None:
            t0, f0, w0, psi0, i0 = self._last
            self._buf.append((float(t_s) - t0, f0, w0, psi0, i0))
        self._last = (float(t_s), f, walking, psi_p,
                      bool(out.flags.interference_detected))
        if not math.isfinite(self._step_t0):
            self._step_t0 = float(t_s)
        if float(t_s) - self._step_t0 >= self.hybrid.step_s - 1e-9:
            self._propagate()
        clean = out.flags.mag_trusted and not out.flags.interference_detected
        if self.hybrid.use_heading and self.ekf is not None and t_s >= self._next_heading_s:
            self._next_heading_s = float(t_s) + 1.0 / self.hybrid.heading_rate_hz
            if clean:
                self._propagate()
                self.ekf.heading_update(psi_p, psi_p)

    def gps(self, ep: GpsEpoch) -> EpochRecord | None:
        """One fix: the quality monitor, then (aligning the EKF at the first accepted one) the
        EKF update at the navigator's time; None before the attitude filter has started."""
        if self._last is None:
            return None
        self._propagate()
        t_now, f, walking, psi_p, _i = self._last
        ep = self._shifted(ep, t_now)
        if self.ekf is None:
            dec = self.monitor.screen(ep, walking)
            if not dec.accepted:
                rec = unaligned_record(ep, -1, dec, self.s.coefficients)
                self.records.append(rec)
                return rec
            self.ekf = PedestrianHybridEkf(self.hybrid, ep.pos_ne_m,
                                           np.asarray(self.s.coefficients, float),
                                           alignment_sigma_m(ep, self.hybrid))
            if self.s.coefficient_cov is not None:
                self.ekf.P[I_COEF, I_COEF] = np.reshape(self.s.coefficient_cov, (3, 3))
        rec = self.ekf.gps_epoch(ep, t_now, f, walking, psi_p, 0.0)
        self.records.append(rec)
        if rec.decision.accepted:
            self.mode, self._accepted_t = rec.mode, t_now
            if self._offset_suspect:
                self._forget_offset(self.s.sigma_offset_move_rad)
                self._offset_suspect = False
        self._emit(t_now, self.ekf.pos[0], self.ekf.pos[1], psi_p, f, walking)
        return rec

    def set_mag_calibration(self, hard_iron_frd_T, soft_iron_correction,
                            reference_field_T: float | None = None,
                            reference_dip_deg: float | None = None) -> None:
        """A magnetometer calibration found in flight, from the next sample on
        (:meth:`estimators.attitude.filter.AttitudeFilter.set_mag_calibration`)."""
        self.att.set_mag_calibration(hard_iron_frd_T, soft_iron_correction, reference_field_T,
                                     reference_dip_deg)

    def set_reference(self, declination_deg: float, field_T: float, dip_deg: float,
                      gravity_mps2: float) -> None:
        """The site's field (declination, magnitude T, dip deg) and gravity (m/s²) from now on
        (:meth:`estimators.attitude.filter.AttitudeFilter.set_reference`)."""
        self.att.set_reference(declination_deg, field_T, dip_deg, gravity_mps2)

    # -- internals ------------------------------------------------------------------------------
    def _device_moved(self) -> None:
        """A device move (PNS): in the constrained direction the offset is unknown again, from
        the next accepted fix on (re-opened during an outage it would only widen the position
        σ until the NIS gate lets the first outlier in)."""
        self.moves += 1
        self._offset_suspect = not self.unconstrained

    def _forget_offset(self, sigma_rad: float) -> None:
        """The offset state keeps its value, uncorrelated, with σ ``sigma_rad``."""
        ekf = self.ekf
        if ekf is None:
            return
        ekf.P[I_OFFSET, :] = 0.0
        ekf.P[:, I_OFFSET] = 0.0
        ekf.P[I_OFFSET, I_OFFSET] = sigma_rad ** 2

    def _shifted(self, ep: GpsEpoch, t_now_s: float) -> GpsEpoch:
        """``ep`` moved along its velocity to ``t_now_s`` when it lags (at most MAX_SHIFT_S)."""
        lag = t_now_s - (ep.t_ns - self.t0_ns) / 1e9
        if not 0 < lag <= MAX_SHIFT_S or not np.isfinite(ep.vel_ne_mps).all():
            return ep
        return replace(ep, pos_ne_m=ep.pos_ne_m + ep.vel_ne_mps * lag)

    def _propagate(self) -> None:
        if not self._buf:
            return
        buf, self._buf = self._buf, []
        self._step_t0 = self._last[0]
        if self.ekf is None:
            return
        dt = np.array([b[0] for b in buf])
        f = np.array([b[1] for b in buf])
        walking = np.array([b[2] for b in buf])
        psi_p = np.array([b[3] for b in buf])
        interference = np.array([b[4] for b in buf])
        pos, psi, v = self.ekf.propagate(dt, f, walking, psi_p, interference)
        self._emit(self._last[0], pos[-1, 0], pos[-1, 1], psi_p[-1], f[-1], walking[-1],
                   float(psi[-1]), float(v[-1]))

    def _emit(self, t_s, north, east, psi_p, f, walking, psi=None, v=None) -> None:
        if t_s - self._accepted_t > OUTAGE_S:
            self.mode = MODE_MEMS
        P = self.ekf.P
        if psi is None:
            psi = float(self.ekf.heading(psi_p, 0.0))
            v = float(self.ekf.speed(f[None, :], np.array([walking]))[0])
        self.fixes.append(LiveFix(float(t_s), float(north), float(east),
                                  math.sqrt(max(P[0, 0] + P[1, 1], 0.0)), psi, v,
                                  self.heading_deg, self.mode))
