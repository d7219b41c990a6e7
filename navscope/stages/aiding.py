"""Aiding stage: sensor-aided acquisition (THESIS_NOTES §4, thesis §5) on the receiver epochs.

Runs after ``pns``. For every ``/gnss/raw`` epoch (GPS satellites with an ephemeris on
``/gnss/ephemeris``) and nothing from ``/truth/*`` in the estimation part:

1. assistance position: the latest valid ``/gps/fix`` (else the nearest one), time = the epoch
   tag; elevation/azimuth and the satellite Doppler from ephemeris there
   (:func:`estimators.gnss.doppler.predict_doppler`);
2. motion class (§5.3.1, 2 s variance of |accel| on ``/imu``; a vehicle wherever the latest
   fix is faster than a walker or the attitude filter runs in vehicle mode:
   :func:`estimators.aiding.user_doppler.classify_motion`) → user-Doppler span (±14 Hz
   pedestrian, ±250 Hz vehicle/unknown), logged on ``/aiding/motion_span_hz``;
3. **sensor prediction** (eq. 5.5/5.6, no satellite needed): direction of motion = the PNS walking
   direction (``products["pns"]["walking_heading_deg"]``, circular mean over ``average_s``
   centred on the epoch), path slope ``path_slope_deg``, speed = mean PNS speed over the same
   window (0 when not walking) → ``/aiding/prnNN/user_doppler_pred_hz``; none in a car (no
   speed sensor: the two-satellite method is the vehicle's);
   for a vehicle-mode attitude the direction of motion is the car axis — the IMU axes corrected
   for the IMU-to-car misalignment (``MisalignmentEstimator``, the vehicle stage's, on the
   first ``misalignment_epochs`` moving straight fixes) through the filter attitude, its
   heading corrected by the course of the latest moving fixes (the magnetic heading in a car is
   biased by hard iron and dashboard disturbances), its slope the road's;
4. **two-satellite method** (eq. 5.7) on the measured Dopplers (receiver clock unknown): the
   pair of tracked satellites with the largest ``|α1 − α2|`` (or the two strongest with
   ``two_sat_pair = "strongest"``), geometry criterion ``min_alpha_difference`` (off with
   ``geometry_criterion = false``) → along-track speed, LO Doppler and every satellite's user
   Doppler (``/aiding/prnNN/two_sat_pred_hz``, ``/aiding/two_sat/speed_mps``,
   ``/aiding/two_sat/lo_hz``, ``/aiding/two_sat/available``). When the criterion rejects every
   pair (docs/aiding.md): in a car at **rest** (IMU rest test over the last 1 s) zero speed,
   the residuals measuring the LO; else **LO hold** — the LO Doppler of the previous solutions
   (fixes' clock drift, accepted pairs; :class:`estimators.aiding.user_doppler.LoTracker`,
   random walk of the oscillator grade ``lo_random_walk_hz``) while its 1σ ≤
   ``lo_hold_max_sigma_hz`` leaves the speed alone to solve; else, in a car, **IMU hold** —
   the previous Doppler speed carried by the along-track acceleration (eq. 6.7) less its offset
   at the latest rest, restarted at zero at rest, for ≤ ``imu_hold_max_s`` on a straight road
   with a calibrated car direction (``/aiding/two_sat/held``).

Scoring (only here is truth read, when ``/truth/state`` and ``/truth/gnss`` exist): the reference
user Doppler is the walker's (or car's) **mean motion over 1 s** — the ``/truth/state`` NED
velocity averaged over ±0.5 s projected on the line of sight at the true position — and the
instantaneous antenna user Doppler (``/truth/gnss`` ``doppler_user_hz``) is reported separately.
Errors ``/aiding/prnNN/user_doppler_err_hz`` (sensor prediction − mean-motion truth) and
``/aiding/prnNN/two_sat_err_hz``.

Metrics (static, ``/metrics/aiding/...``, per satellite one level deeper ``prnNN/...``):
``user_doppler_err_p95_hz`` (|error| p95 over epochs × satellites, mean-motion reference),
``user_doppler_err_inst_p95_hz`` (instantaneous reference), ``user_doppler_err_max_hz``,
``availability`` (fraction of epochs with satellites where the sensor prediction exists),
``bins_unaided`` (user-Doppler bins at Tp = ``coherent_ms`` for the ±250 Hz span),
``bins_motion`` (for the span of the motion class, the median epoch), ``bins_aided`` (for the
p95 prediction error as half-width), ``two_sat_err_{p95,p99,max}_hz``,
``two_sat_availability`` (over epochs with ≥ 2 satellites; ``two_sat_pair_availability`` the
pair alone, ``two_sat_held_fraction`` the held epochs, ``two_sat_held_err_p95_hz`` and
``two_sat_held_speed_err_p95_mps`` their errors alone), ``two_sat_speed_err_p95_mps``,
``two_sat_lo_err_p95_hz`` (against ``doppler_rx_clock_hz``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimators.aiding import user_doppler as ud
from estimators.attitude.strapdown import detect_rest
from estimators.earth import normal_gravity_mps2
from estimators.frames import quat_rotate
from estimators.gnss.doppler import predict_doppler
from estimators.gnss.geodesy import geodetic_to_ecef
from estimators.gnss.orbit import EphemerisTable, select_index_table
from estimators.ins.along_track import MisalignmentEstimator
from navscope.pipeline import Block


@dataclass
class AidingSettings:
    enabled: bool = field(default=True, metadata={
        "doc": "predict the user Doppler of each satellite from the sensors (sensor-aided "
               "acquisition)"})
    average_s: float = field(default=1.0, metadata={
        "doc": "window (s, centred on the epoch) of the PNS speed and walking direction means"})
    path_slope_deg: float = field(default=0.0, metadata={
        "doc": "path slope of the user's motion (deg, positive climbing) in eq. 5.5/5.6"})
    coherent_ms: float = field(default=20.0, metadata={
        "doc": "coherent integration Tp (ms) of the bins metrics (bins of 1/(2·Tp))"})
    two_sat_pair: str = field(default="best", metadata={
        "doc": "two-satellite pair: best (largest |α1 − α2| of the tracked) or strongest "
               "(two highest C/N0)"})
    geometry_criterion: bool = field(default=True, metadata={
        "doc": "reject two-satellite pairs with |α1 − α2| below min_alpha_difference"})
    min_alpha_difference: float = field(default=0.2, metadata={
        "doc": "geometry protection criterion threshold on |α1 − α2| (dimensionless)"})
    lo_hold: bool = field(default=True, metadata={
        "doc": "when the criterion rejects every pair, solve the speed alone with the LO "
               "Doppler of the previous solutions (fixes, accepted pairs)"})
    lo_random_walk_hz: float = field(default=round(ud.TCXO_LO_RANDOM_WALK_HZ, 2), metadata={
        "doc": "oscillator random-walk FM as LO Doppler (Hz/√s; TCXO, Brown & Hwang "
               "h₋₂ = 2e-20: f_L1·sqrt(2π²·h₋₂) = 0.99)"})
    lo_hold_max_sigma_hz: float = field(default=5.0, metadata={
        "doc": "the held LO is used while its 1σ (Hz) is at most this"})
    fix_lo_sigma_hz: float = field(default=0.5, metadata={
        "doc": "1σ (Hz) of the LO Doppler from a fix's clock drift"})
    imu_hold_max_s: float = field(default=30.0, metadata={
        "doc": "vehicle: when the Doppler cannot give the speed (every projection small), carry "
               "the previous speed with the IMU along-track acceleration (zero at rest) for at "
               "most this many s (0: off)"})
    two_sat_residual_sigma_hz: float = field(default=1.0, metadata={
        "doc": "1σ (Hz) of a satellite's measured − predicted Doppler in the two-satellite "
               "LO (sets the weight of accepted pairs in the LO filter)"})
    max_ephemeris_age_s: float = field(default=7200.0, metadata={
        "doc": "an ephemeris is used within this many s of its reference time"})
    misalignment_epochs: int = field(default=30, metadata={
        "doc": "vehicle: moving, straight GNSS fixes used to estimate the IMU-to-car "
               "misalignment (then fixed, as the vehicle stage)"})


def _window_mean(t_ns, values, centres_ns, half_s, circular=False):
    """Mean of ``values`` over [c − half, c + half] for each centre (NaN-aware; degrees when
    ``circular``)."""
    t = np.asarray(t_ns, np.int64)
    lo = np.searchsorted(t, centres_ns - int(half_s * 1e9))
    hi = np.searchsorted(t, centres_ns + int(half_s * 1e9), side="right")
    v = np.asarray(values, float)
    if circular:
        z = np.exp(1j * np.radians(v))
        ok = np.isfinite(z)
        zc = np.concatenate([[0], np.cumsum(np.where(ok, z, 0))])
        nc = np.concatenate([[0], np.cumsum(ok)])
        s, n = zc[hi] - zc[lo], nc[hi] - nc[lo]
        return np.where(n > 0, np.degrees(np.angle(s)), np.nan)
    ok = np.isfinite(v)
    vc = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    nc = np.concatenate([[0], np.cumsum(ok)])
    s, n = vc[hi] - vc[lo], nc[hi] - nc[lo]
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


COURSE_FIXES = 10  # moving fixes whose course corrects the car heading (see _course_offset_deg)


def _fix_speed_at(spp, t_ns, n: int = 5) -> np.ndarray | None:
    """Horizontal speed (m/s) of the latest valid fixes at each of ``t_ns`` — the median of
    the last ``n``, so one noisy fix does not make a walker a car (NaN before the first) — or
    None without fixes."""
    if spp is None:
        return None
    v = np.asarray(spp.vel_enu_mps, float)
    ok = np.asarray(spp.valid, bool) & np.isfinite(v[:, :2]).all(axis=1)
    if not ok.any():
        return None
    ts = np.asarray(spp.stamp_ns, np.int64)[ok]
    sp = np.linalg.norm(v[ok, :2], axis=1)
    if sp.size >= n:
        win = np.lib.stride_tricks.sliding_window_view(sp, n)
        sp = np.concatenate([[np.median(sp[:k + 1]) for k in range(n - 1)],
                             np.median(win, axis=1)])
    else:
        sp = np.array([np.median(sp[:k + 1]) for k in range(sp.size)])
    j = np.searchsorted(ts, np.asarray(t_ns, np.int64), side="right") - 1
    return np.where(j >= 0, sp[np.maximum(j, 0)], np.nan)


def _car_direction(att, spp, imu, n_epochs: int, gravity_mps2: float = 9.80665
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Direction of motion (deg from north), path slope (deg, climbing positive), along-track
    acceleration ``a_fwd − g·sin θ`` (m/s², eq. 6.7, :mod:`estimators.ins.along_track`; NaN
    without IMU samples on the attitude times) and whether the direction is calibrated (the
    misalignment estimated and ``COURSE_FIXES`` moving fixes in the course correction) of a car
    on the attitude times: the car axis in
    IMU axes from :class:`estimators.ins.along_track.MisalignmentEstimator` (the vehicle
    stage's estimator: the fix velocity direction in IMU axes while moving straight, over the
    first ``n_epochs`` usable fixes, then fixed; the IMU x axis before) through the filter
    attitude FRD→NED."""
    t_att = np.asarray(att["t_ns"], np.int64)
    q = np.asarray(att["quat_wxyz_frd2ned"], float)
    mis = MisalignmentEstimator(min_epochs=min(10, n_epochs))
    axis_t, axis_v = [np.iinfo(np.int64).min], [np.array([1.0, 0.0, 0.0])]
    if spp is not None and imu is not None and len(imu["stamp_ns"]) > 50:
        ti = np.asarray(imu["stamp_ns"], np.int64)
        yaw_rate = np.convolve(np.asarray(imu["gyro_radps"], float)[:, 2], np.ones(50) / 50,
                               mode="same")
        ts = np.asarray(spp.stamp_ns, np.int64)
        v = np.asarray(spp.vel_enu_mps, float)
        for k in np.flatnonzero(np.asarray(spp.valid, bool) & np.isfinite(v).all(axis=1)):
            if mis.epochs_used >= n_epochs:
                break
            j = min(int(np.searchsorted(t_att, ts[k])), t_att.size - 1)
            m = min(int(np.searchsorted(ti, ts[k])), ti.size - 1)
            v_ned = np.array([v[k, 1], v[k, 0], -v[k, 2]])
            if mis.update(q[j], v_ned, float(yaw_rate[m]), ts[k] * 1e-9) and mis.ready:
                axis_t.append(int(ts[k]))
                axis_v.append(mis.car_axis.copy())
    axes = np.asarray(axis_v)[np.searchsorted(np.asarray(axis_t), t_att, side="right") - 1]
    ok = np.isfinite(q).all(axis=1)
    u = np.full((t_att.size, 3), np.nan)
    u[ok] = quat_rotate(q[ok], axes[ok])
    heading = np.degrees(np.arctan2(u[:, 1], u[:, 0]))
    accel_along = np.full(t_att.size, np.nan)
    if imu is not None and len(imu["stamp_ns"]):
        ti = np.asarray(imu["stamp_ns"], np.int64)
        m = np.clip(np.searchsorted(ti, t_att), 0, ti.size - 1)
        f_ned = np.full((t_att.size, 3), np.nan)
        f_ned[ok] = quat_rotate(q[ok], np.asarray(imu["accel_mps2"], float)[m[ok]])
        accel_along = np.einsum("ni,ni->n", u, f_ned) + gravity_mps2 * u[:, 2]
    offset, n_course = _course_offset_deg(t_att, heading, spp)
    calibrated = (n_course >= COURSE_FIXES) & (t_att >= axis_t[-1]) & (len(axis_t) > 1)
    return (heading + offset, np.degrees(np.arcsin(np.clip(-u[:, 2], -1.0, 1.0))), accel_along,
            calibrated)


class _ImuSpeed:
    """Along-track speed carried by the IMU (eq. 6.7, ``v̇ = a_fwd − g·sin θ``) from the latest
    Doppler speed: the trapezoidal integral of the along-track acceleration on the attitude
    times less its offset at rest (the mean over the last ``bias_window_s`` of the latest rest —
    accelerometer bias and pitch error, which the car at rest shows directly), restarted at
    zero after a rest sample (:func:`estimators.attitude.strapdown.detect_rest`) while the
    carried speed is below ``max_rest_speed_mps`` (smooth cruising can pass a
    vibration-threshold rest test, as the loose EKF's ZUPT guard); only where the car direction
    is ``calibrated`` and on a straight road: the car heading ``heading_deg`` spans less than
    ``max_turn_deg`` from the Doppler speed to the time (in a turn the attitude filter's pitch
    and the Doppler speed itself are off), and the Doppler speed is only taken when the heading
    spans less than ``anchor_turn_deg`` over ±1 s."""

    def __init__(self, t_ns, accel_along_mps2, at_rest, calibrated, heading_deg,
                 max_rest_speed_mps: float = 5.0, bias_window_s: float = 5.0,
                 max_turn_deg: float = 10.0, anchor_turn_deg: float = 2.0):
        self.t_ns = np.asarray(t_ns, np.int64)
        self.acc = np.where(np.isfinite(accel_along_mps2), accel_along_mps2, 0.0)
        t_s = (self.t_ns - self.t_ns[0]) * 1e-9
        self.cum = np.concatenate([[0.0], np.cumsum(0.5 * (self.acc[1:] + self.acc[:-1])
                                                    * np.diff(t_s))])
        self.rest_idx = np.flatnonzero(np.asarray(at_rest, bool))
        self.calibrated = np.asarray(calibrated, bool)
        self.max_rest = max_rest_speed_mps
        self.bias_window_ns = int(bias_window_s * 1e9)
        self.anchor: tuple[int, float] | None = None  # (attitude sample, speed m/s)
        h = np.asarray(heading_deg, float)
        ok = np.isfinite(h)
        self.heading = np.full(h.size, np.nan)
        if ok.any():
            self.heading[ok] = np.degrees(np.unwrap(np.radians(h[ok])))
        self.max_turn, self.anchor_turn = max_turn_deg, anchor_turn_deg

    def _turn_deg(self, k0: int, k1: int) -> float:
        """Span (deg) of the car heading over samples k0..k1 (inf with a gap)."""
        h = self.heading[max(k0, 0):k1 + 1]
        return float(np.ptp(h)) if h.size and np.isfinite(h).all() else math.inf

    def _k(self, t_ns: int) -> int:
        return min(int(np.searchsorted(self.t_ns, t_ns)), self.t_ns.size - 1)

    def at_rest(self, t_ns: int, window_s: float = 1.0) -> bool:
        """Every attitude sample of the last ``window_s`` at rest, and the carried speed (if
        any) below ``max_rest_speed_mps``."""
        k = self._k(t_ns)
        k0 = self._k(t_ns - int(window_s * 1e9))
        j0 = int(np.searchsorted(self.rest_idx, k0))
        j1 = int(np.searchsorted(self.rest_idx, k, side="right"))
        if j1 - j0 < k - k0 + 1:
            return False
        v = self.speed(t_ns, math.inf, calibrated_only=False)
        return not (math.isfinite(v) and abs(v) >= self.max_rest)

    def _bias(self, k: int) -> float:
        """Along-track acceleration offset (m/s²) of the latest rest at or before sample k."""
        j = int(np.searchsorted(self.rest_idx, k, side="right"))
        if j == 0:
            return 0.0
        last = self.rest_idx[j - 1]
        i0 = int(np.searchsorted(self.rest_idx, self._k(int(self.t_ns[last]) -
                                                        self.bias_window_ns)))
        return float(self.acc[self.rest_idx[i0:j]].mean())

    def _carry(self, k0: int, v0: float, k: int) -> float:
        b = self._bias(k0)
        return v0 + self.cum[k] - self.cum[k0] - b * (self.t_ns[k] - self.t_ns[k0]) * 1e-9

    def set(self, t_ns: int, speed_mps: float) -> None:
        """A Doppler speed (m/s) at ``t_ns`` (ignored in a turn)."""
        if not math.isfinite(speed_mps):
            return
        k = self._k(t_ns)
        if self._turn_deg(self._k(t_ns - 1_000_000_000), self._k(t_ns + 1_000_000_000)) \
                < self.anchor_turn:
            self.anchor = (k, float(speed_mps))
        elif self.anchor is not None and self.anchor[0] < k:
            self.anchor = None  # a turn after the latest straight speed: nothing to carry

    def speed(self, t_ns: int, max_age_s: float, calibrated_only: bool = True) -> float:
        """Carried speed (m/s) at ``t_ns`` (NaN without a Doppler speed in ``max_age_s`` or,
        with ``calibrated_only``, a calibrated direction on a straight road)."""
        k = self._k(t_ns)
        if self.anchor is None or (calibrated_only and not self.calibrated[k]):
            return math.nan
        k0, v0 = self.anchor
        if (self.t_ns[k] - self.t_ns[k0]) * 1e-9 > max_age_s or (
                calibrated_only and self._turn_deg(k0, k) >= self.max_turn):
            return math.nan
        j0 = int(np.searchsorted(self.rest_idx, k0, side="right"))
        j1 = int(np.searchsorted(self.rest_idx, k, side="right"))
        if j1 > j0 and abs(self._carry(k0, v0, self.rest_idx[j0])) < self.max_rest:
            # at rest since the anchor (the first rest sample, carried speed near zero):
            # restart at zero from the latest rest sample
            k0, v0 = int(self.rest_idx[j1 - 1]), 0.0
        return self._carry(k0, v0, k)


def _course_offset_deg(t_ns, heading_deg, spp, n_fixes: int = COURSE_FIXES,
                       min_speed_mps: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Correction (deg) of a car heading on ``t_ns``: the circular mean of (fix course −
    heading) over the latest ``n_fixes`` fixes moving faster than ``min_speed_mps`` strictly
    before each time (0 before the first): the magnetic heading in a car (hard iron, dashboard
    disturbances) is biased, the course of the previous fixes is not, and the offset is held
    through the fixless stretches the two-satellite method is for. Also returns the number of
    fixes averaged at each time."""
    out = np.zeros(np.asarray(t_ns).size)
    none = np.zeros(out.size, int)
    if spp is None:
        return out, none
    v = np.asarray(spp.vel_enu_mps, float)
    ok = np.asarray(spp.valid, bool) & np.isfinite(v[:, :2]).all(axis=1)
    ok &= np.linalg.norm(np.where(np.isfinite(v[:, :2]), v[:, :2], 0.0), axis=1) > min_speed_mps
    if not ok.any():
        return out, none
    ts = np.asarray(spp.stamp_ns, np.int64)[ok]
    course = np.arctan2(v[ok, 0], v[ok, 1])  # ENU velocity: east over north
    t = np.asarray(t_ns, np.int64)
    j = np.clip(np.searchsorted(t, ts), 0, t.size - 1)
    h = np.radians(np.asarray(heading_deg, float)[j])
    z = np.exp(1j * (course - h))
    z = np.where(np.isfinite(z), z, 0)
    zc = np.concatenate([[0], np.cumsum(z)])
    hi = np.searchsorted(ts, t, side="left")  # fixes strictly before t
    lo = np.maximum(hi - n_fixes, 0)
    s = zc[hi] - zc[lo]
    return np.where(hi > 0, np.degrees(np.angle(s)), 0.0), hi - lo


def _p95(x) -> float:
    x = np.abs(np.asarray(x, float))
    x = x[np.isfinite(x)]
    return float(np.percentile(x, 95)) if x.size else float("nan")


def _flat_doppler(ephs, rows, week, tow_s, pos_ecef_m):
    """predict_doppler for many (ephemeris row, time, position) at once: (doppler, el, az)."""
    table = EphemerisTable.from_list(ephs).take(rows)
    f, el, az = predict_doppler(table, week, tow_s, pos_ecef_m)
    return (np.asarray(a, float).reshape(-1) for a in (f, el, az))


def _gps_l1(r) -> np.ndarray:
    """Mask of the GPS L1 C/A signals of a ``/gnss/raw`` epoch (a receiver also tracking L2C or
    L5 lists the same satellite once per signal, each Doppler on its own carrier)."""
    gps = np.asarray(r.system) == ord("G")
    sig = getattr(r, "signal", None)
    if sig is None or len(sig) != gps.size:
        return gps
    return gps & np.array([str(x) == "1C" for x in sig], bool)


def _epoch_geometry(raw, ephs, fix_t, fix_llh, max_age_s):
    """Per ``/gnss/raw`` epoch: (kept mask over its GPS satellites, their PRNs, satellite
    Doppler Hz, elevation and azimuth rad at the assistance position, that position ECEF m, the
    selected rows of ``ephs``), or None without a usable ephemeris or fix. One vectorised
    orbit evaluation for all epochs."""
    if not raw:
        return []
    l1 = [_gps_l1(r) for r in raw]
    prn_all = sorted({int(p) for r, m in zip(raw, l1, strict=True) for p in np.asarray(r.prn)[m]})
    col = {p: j for j, p in enumerate(prn_all)}
    week = np.array([int(r.week) for r in raw])
    tow = np.array([float(r.rcv_tow_s) for r in raw])
    table = select_index_table(ephs, prn_all, week, tow, max_age_s)
    per = []
    for i, r in enumerate(raw):
        prns = np.asarray(r.prn, int)[l1[i]]
        rows = np.array([table[i, col[int(p)]] for p in prns], np.int64)
        keep = rows >= 0
        per.append((keep, prns, rows[keep]) if keep.any() and fix_t.size else None)
    used = [i for i, g in enumerate(per) if g is not None]
    if not used:
        return per
    j = np.maximum(np.searchsorted(fix_t, np.array([r.stamp_ns for r in raw], np.int64),
                                   side="right") - 1, 0)
    llh = fix_llh[j]
    pos = geodetic_to_ecef(np.radians(llh[:, 0]), np.radians(llh[:, 1]), llh[:, 2])
    f, el, az = _flat_geometry(ephs, [per[i][2] for i in used], week[used], tow[used],
                               pos[used])
    out = [None] * len(raw)
    for k, i in enumerate(used):
        keep, prns, rows = per[i]
        out[i] = (keep, prns, f[k], el[k], az[k], pos[i], rows)
    return out


def _flat_geometry(ephs, rows_per_epoch, week, tow_s, pos_ecef_m):
    """Satellite Doppler (Hz), elevation and azimuth (rad) of the selected ephemeris rows of
    each epoch at its time and ECEF position (m), evaluated at once and split per epoch."""
    n = [len(r) for r in rows_per_epoch]
    ep = np.repeat(np.arange(len(n)), n)
    f, el, az = _flat_doppler(ephs, np.concatenate(rows_per_epoch).astype(np.int64), week[ep],
                              tow_s[ep], pos_ecef_m[ep])
    cut = np.cumsum(n)[:-1]
    return np.split(f, cut), np.split(el, cut), np.split(az, cut)


class AidingStage:
    """User-Doppler prediction (sensors, two satellites), errors and bins: ``/aiding/...``."""

    name = "aiding"
    after = ("attitude", "pns", "spp")  # stages whose products it reads
    Settings = AidingSettings

    def __init__(self, settings: AidingSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return (self.settings.enabled and bool(block.messages.get("/gnss/raw"))
                and bool(block.messages.get("/gnss/ephemeris")) and block.has("/gps/fix"))

    # -- estimation (no truth) -------------------------------------------------------------
    def predict(self, block: Block) -> dict:
        s = self.settings
        raw = block.messages["/gnss/raw"]
        ephs = [e.ephemeris for e in block.messages["/gnss/ephemeris"]]
        fix = block.columns["/gps/fix"]
        ok_fix = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
        fix_t = np.asarray(fix["stamp_ns"], np.int64)[ok_fix]
        fix_llh = np.stack([fix["lat_deg"][ok_fix], fix["lon_deg"][ok_fix],
                            fix["height_m"][ok_fix]], -1)
        t_ep = np.array([r.stamp_ns for r in raw], np.int64)
        pns = block.products.get("pns")
        if pns is not None and "speed_mps" in pns:
            half = s.average_s / 2
            speed = _window_mean(pns["t_ns"], pns["speed_mps"], t_ep, half)
            walk = np.asarray(pns["walking"], float)
            walking = _window_mean(pns["t_ns"], walk, t_ep, half) > 0.5
            wh = np.where(np.asarray(pns["walking"], bool), pns["walking_heading_deg"], np.nan)
            heading = _window_mean(pns["t_ns"], wh, t_ep, half, circular=True)
            speed = np.where(walking, speed, 0.0)
        else:
            speed = heading = np.full(t_ep.size, np.nan)
            walking = np.zeros(t_ep.size, bool)
        att = block.products.get("attitude")
        imu = block.columns.get("/imu")
        spp = block.products.get("spp")
        slope = np.full(t_ep.size, math.radians(s.path_slope_deg))
        vehicle = att is not None and att.get("mode") == "vehicle"
        imu_speed = None
        if vehicle:
            # vehicle IMU: the direction of motion is the car's axis (the IMU axes corrected
            # for the IMU-to-car misalignment) through the filter attitude; its slope the road's
            g = 9.80665
            if fix_llh.size:
                g = float(normal_gravity_mps2(math.radians(fix_llh[0, 0]), fix_llh[0, 2]))
            car_deg, car_slope_deg, accel_along, calibrated = _car_direction(
                att, spp, imu, s.misalignment_epochs, g)
            if s.imu_hold_max_s > 0 and imu is not None and len(imu["stamp_ns"]) > 10:
                ti = np.asarray(imu["stamp_ns"], np.int64)
                rest = detect_rest(ti * 1e-9, imu["gyro_radps"], imu["accel_mps2"],
                                   gravity_mps2=g)
                t_att = np.asarray(att["t_ns"], np.int64)
                k = np.clip(np.searchsorted(ti, t_att), 0, ti.size - 1)
                smooth = _window_mean(t_att, car_deg, t_att, 0.5, circular=True)
                imu_speed = _ImuSpeed(t_att, accel_along, rest[k], calibrated, smooth)
            heading = _window_mean(att["t_ns"], car_deg, t_ep, s.average_s / 2, circular=True)
            slope = np.radians(_window_mean(att["t_ns"], car_slope_deg, t_ep, s.average_s / 2))
        span = np.full(t_ep.size, ud.USER_SPAN_VEHICLE_HZ)
        # a car (vehicle-mode attitude, or a fix faster than a walker): no sensor speed model,
        # so no sensor prediction (the two-satellite method is the one for vehicles)
        fix_speed_ep = _fix_speed_at(spp, t_ep)
        car = np.full(t_ep.size, vehicle)
        if fix_speed_ep is not None:
            car |= fix_speed_ep > ud.MAX_PEDESTRIAN_SPEED_MPS
        if imu is not None and len(imu["stamp_ns"]) > 10:
            ti = np.asarray(imu["stamp_ns"], np.int64)
            fs = 1e9 / float(np.median(np.diff(ti)))
            gnss_speed = _fix_speed_at(spp, ti)
            motion = ud.classify_motion(np.linalg.norm(imu["accel_mps2"], axis=1), fs,
                                        gnss_speed, vehicle=vehicle)
            k = np.clip(np.searchsorted(ti, t_ep), 0, ti.size - 1)
            span = ud.user_doppler_span_hz(motion[k])
        geo = _epoch_geometry(raw, ephs, fix_t, fix_llh, s.max_ephemeris_age_s)
        # LO Doppler of the fixes (their clock drift, Hz) for the LO hold
        lo_fix_t = lo_fix = np.zeros(0)
        if spp is not None and s.lo_hold:
            cd = np.asarray(spp.clock_drift_mps, float)
            okd = np.asarray(spp.valid, bool) & np.isfinite(cd)
            lo_fix_t = np.asarray(spp.stamp_ns, np.int64)[okd]
            lo_fix = -ud.HZ_PER_MPS * cd[okd]  # clock drift (m/s) → receiver-clock Doppler
        lo = ud.LoTracker(s.lo_random_walk_hz)
        n_fix = 0
        epochs = []
        for i, r in enumerate(raw):
            g = geo[i]
            if g is None:
                epochs.append(None)
                continue
            keep, prns, f_sat, el, az, pos, rows = g
            t_s = r.stamp_ns * 1e-9
            while n_fix < lo_fix_t.size and lo_fix_t[n_fix] <= r.stamp_ns:
                lo.update(lo_fix_t[n_fix] * 1e-9, float(lo_fix[n_fix]), s.fix_lo_sigma_hz)
                n_fix += 1
            gps = _gps_l1(r)
            meas = np.asarray(r.doppler_hz, float)[gps][keep]
            cn0 = np.asarray(r.cn0_dbhz, float)[gps][keep]
            psi = math.radians(heading[i]) if np.isfinite(heading[i]) else math.nan
            slope_i = float(slope[i]) if np.isfinite(slope[i]) else 0.0
            if car[i]:
                pred = np.full(el.size, np.nan)
            elif not walking[i] and np.isfinite(speed[i]):
                pred = np.zeros(el.size)  # idle pedestrian: no user motion
            else:
                pred = ud.predict_user_doppler_hz(el, az, speed[i], psi, slope_i)
            ep = {"t_ns": int(r.stamp_ns), "prn": prns[keep], "el": el, "az": az,
                  "f_sat": f_sat, "pred": pred, "span": float(span[i]), "pos": pos,
                  "rows": rows,
                  "two_sat": None, "two_sat_pred": np.full(el.size, np.nan)}
            if el.size >= 2 and np.isfinite(psi):
                alpha = ud.alpha_projection(el, az, psi, slope_i)
                resid = meas - f_sat
                if s.two_sat_pair == "strongest":
                    idx = np.argsort(-cn0)[:2]
                else:
                    idx = np.arange(el.size)
                sol = ud.two_satellite_solve(resid[idx], alpha[idx], s.min_alpha_difference,
                                             s.geometry_criterion)
                if sol.ok and s.lo_hold:
                    lo.update(t_s, sol.lo_hz, ud.two_satellite_lo_sigma_hz(
                        sol, alpha[idx], s.two_sat_residual_sigma_hz))
                elif s.geometry_criterion:
                    sol = self._hold(sol, resid[idx], alpha[idx], lo, t_s, int(r.stamp_ns),
                                     imu_speed)
                if imu_speed is not None and sol.ok and sol.method in ("pair", "lo_hold"):
                    imu_speed.set(int(r.stamp_ns), sol.speed_mps)
                ep["two_sat"] = sol
                ep["two_sat_pred"] = ud.two_satellite_predict(sol, alpha)
            epochs.append(ep)
        return {"epochs": epochs, "speed_mps": speed, "heading_deg": heading}

    def _hold(self, rejected, resid, alpha, lo, t_s, t_ns, imu_speed):
        """The criterion rejected every pair: a car at rest (IMU rest test over the last 1 s)
        has zero speed and its residuals measure the LO; else the speed with the LO of the
        previous solutions (when its 1σ is within ``lo_hold_max_sigma_hz`` and the projections
        condition it); else (vehicle) the previous Doppler speed carried by the IMU; else the
        rejected solution."""
        s = self.settings
        if imu_speed is not None and imu_speed.at_rest(t_ns):
            # a car at rest: zero speed, and the residuals measure the LO (ZUPT of the clock)
            r = np.asarray(resid, float)
            r = r[np.isfinite(r)]
            if r.size:
                sd = s.two_sat_residual_sigma_hz / math.sqrt(r.size)
                lo.update(t_s, float(r.mean()), sd)
                imu_speed.set(t_ns, 0.0)
                return ud.TwoSatSolution(0.0, float(r.mean()), rejected.pair,
                                         rejected.alpha_difference, True, "rest", sd)
        lo_hz, lo_sd = lo.predict(t_s)
        sol = rejected
        if s.lo_hold and lo_sd <= s.lo_hold_max_sigma_hz:
            sol = ud.two_satellite_solve_lo(resid, alpha, lo_hz, lo_sd, s.min_alpha_difference,
                                            rejected=rejected)
        if not sol.ok and imu_speed is not None:
            v = imu_speed.speed(t_ns, s.imu_hold_max_s)
            if math.isfinite(v):
                sol = ud.TwoSatSolution(v, lo_hz if lo_sd <= s.lo_hold_max_sigma_hz else math.nan,
                                        rejected.pair, rejected.alpha_difference, True,
                                        "imu_hold", lo_sd)
        return sol

    # -- logging and scoring ---------------------------------------------------------------
    def process(self, block: Block, sink) -> None:
        s = self.settings
        res = self.predict(block)
        block.products["aiding"] = res
        eps = [e for e in res["epochs"] if e is not None]
        if not eps:
            block.products["events"].add(block.start_ns, "aiding: no epoch with ephemeris",
                                         "WARN")
            return
        prns = sorted({int(p) for e in eps for p in e["prn"]})
        t_all = np.array([e["t_ns"] for e in eps], np.int64)
        pred = {p: np.full(t_all.size, np.nan) for p in prns}
        two = {p: np.full(t_all.size, np.nan) for p in prns}
        for k, e in enumerate(eps):
            for p, v, w in zip(e["prn"], e["pred"], e["two_sat_pred"], strict=True):
                pred[int(p)][k] = v
                two[int(p)][k] = w
        for p in prns:
            m = np.isfinite(pred[p])
            if m.any():
                sink.scalars(f"/aiding/prn{p:02d}/user_doppler_pred_hz", t_all[m], pred[p][m])
            m2 = np.isfinite(two[p])
            if m2.any():
                sink.scalars(f"/aiding/prn{p:02d}/two_sat_pred_hz", t_all[m2], two[p][m2])
        span = np.array([e["span"] for e in eps])
        sink.scalars("/aiding/motion_span_hz", t_all, span)
        avail = np.array([np.isfinite(e["pred"]).all() for e in eps], float)
        sink.scalars("/aiding/available", t_all, avail)
        sink.metric("/metrics/aiding/availability", float(avail.mean()))
        multi = np.array([e["prn"].size >= 2 for e in eps])
        sol_ok = np.array([e["two_sat"] is not None and e["two_sat"].ok for e in eps])
        held = np.array([e["two_sat"] is not None and e["two_sat"].ok and e["two_sat"].held
                         for e in eps])
        if multi.any():
            sink.metric("/metrics/aiding/two_sat_availability", float(sol_ok[multi].mean()))
            # the pair alone (eq. 5.7 with the criterion, no LO/IMU hold)
            sink.metric("/metrics/aiding/two_sat_pair_availability",
                        float((sol_ok & ~held)[multi].mean()))
            sink.metric("/metrics/aiding/two_sat_held_fraction", float(held[multi].mean()))
            sink.scalars("/aiding/two_sat/available", t_all[multi], sol_ok[multi].astype(float))
            sink.scalars("/aiding/two_sat/held", t_all[multi], held[multi].astype(float))
        if sol_ok.any():
            sink.scalars("/aiding/two_sat/speed_mps", t_all[sol_ok],
                         np.array([e["two_sat"].speed_mps for e, o in zip(eps, sol_ok,
                                                                          strict=True) if o]))
            sink.scalars("/aiding/two_sat/lo_hz", t_all[sol_ok],
                         np.array([e["two_sat"].lo_hz for e, o in zip(eps, sol_ok,
                                                                      strict=True) if o]))
        tp_s = s.coherent_ms / 1000.0
        sink.metric("/metrics/aiding/bins_unaided",
                    int(ud.doppler_bins_count(ud.USER_SPAN_VEHICLE_HZ, tp_s)))
        sink.metric("/metrics/aiding/bins_motion",
                    int(ud.doppler_bins_count(float(np.median(span)), tp_s)))
        if block.has("/truth/state") and block.messages.get("/truth/gnss"):
            self.score(block, sink, eps, t_all, prns, pred, two, tp_s)

    def score(self, block, sink, eps, t_all, prns, pred, two, tp_s) -> None:
        """Errors against the truth (the only place that reads ``/truth/*``)."""
        truth = block.columns["/truth/state"]
        tt = np.asarray(truth["stamp_ns"], np.int64)
        vel = np.asarray(truth["vel_ned_mps"], float)
        vmean = np.stack([_window_mean(tt, vel[:, a], t_all, 0.5) for a in range(3)], -1)
        lat = np.interp(t_all, tt, truth["lat_deg"])
        lon = np.interp(t_all, tt, truth["lon_deg"])
        hgt = np.interp(t_all, tt, truth["height_m"])
        tg = {int(g.stamp_ns): g for g in block.messages["/truth/gnss"]}
        ref = {p: np.full(t_all.size, np.nan) for p in prns}
        inst = {p: np.full(t_all.size, np.nan) for p in prns}
        lo_true = np.full(t_all.size, np.nan)
        speed_true = np.linalg.norm(vmean[:, :2], axis=1)
        ephs = [e.ephemeris for e in block.messages["/gnss/ephemeris"]]
        raw = {int(r.stamp_ns): r for r in block.messages["/gnss/raw"]}
        pos_true = geodetic_to_ecef(np.radians(lat), np.radians(lon), hgt)
        raws = [raw[e["t_ns"]] for e in eps]  # same ephemeris rows as the prediction
        _, el_true, az_true = _flat_geometry(ephs, [e["rows"] for e in eps],
                                             np.array([int(r.week) for r in raws]),
                                             np.array([float(r.rcv_tow_s) for r in raws]),
                                             pos_true)
        for k, e in enumerate(eps):
            u = ud.los_ned(el_true[k], az_true[k])
            f_ref = ud.HZ_PER_MPS * (u @ vmean[k])
            g = tg.get(e["t_ns"])
            row = {} if g is None else {int(q): j for j, q in reversed(list(enumerate(g.prn)))}
            for n, p in enumerate(e["prn"]):
                ref[int(p)][k] = f_ref[n]
                j = row.get(int(p))
                if j is not None:
                    inst[int(p)][k] = g.doppler_user_hz[j]
                    lo_true[k] = g.doppler_rx_clock_hz[j]
        all_err, all_inst, all_two = [], [], []
        for p in prns:
            err = pred[p] - ref[p]
            err_i = pred[p] - inst[p]
            err2 = two[p] - ref[p]
            m = np.isfinite(err)
            if m.any():
                sink.scalars(f"/aiding/prn{p:02d}/user_doppler_err_hz", t_all[m], err[m])
                sink.scalars(f"/aiding/prn{p:02d}/user_doppler_true_hz", t_all[m], ref[p][m])
                sink.metric(f"/metrics/aiding/prn{p:02d}/user_doppler_err_p95_hz", _p95(err))
                sink.metric(f"/metrics/aiding/prn{p:02d}/user_doppler_err_inst_p95_hz",
                            _p95(err_i))
            m2 = np.isfinite(err2)
            if m2.any():
                sink.scalars(f"/aiding/prn{p:02d}/two_sat_err_hz", t_all[m2], err2[m2])
                sink.metric(f"/metrics/aiding/prn{p:02d}/two_sat_err_p95_hz", _p95(err2))
            all_err.append(err)
            all_inst.append(err_i)
            all_two.append(err2)
        err = np.concatenate(all_err)
        p95 = _p95(err)
        sink.metric("/metrics/aiding/user_doppler_err_p95_hz", p95)
        sink.metric("/metrics/aiding/user_doppler_err_max_hz",
                    float(np.nanmax(np.abs(err))) if np.isfinite(err).any() else math.nan)
        sink.metric("/metrics/aiding/user_doppler_err_inst_p95_hz", _p95(np.concatenate(all_inst)))
        if np.isfinite(p95):
            sink.metric("/metrics/aiding/bins_aided", int(ud.doppler_bins_count(p95, tp_s)))
        two_all = np.abs(np.concatenate(all_two))
        sink.metric("/metrics/aiding/two_sat_err_p95_hz", _p95(two_all))
        if np.isfinite(two_all).any():  # the spikes of a bad pair geometry (thesis Fig. 5.20)
            sink.metric("/metrics/aiding/two_sat_err_max_hz", float(np.nanmax(two_all)))
            sink.metric("/metrics/aiding/two_sat_err_p99_hz",
                        float(np.nanpercentile(two_all, 99)))
        ok = [k for k, e in enumerate(eps) if e["two_sat"] is not None and e["two_sat"].ok]
        if ok:
            sink.metric("/metrics/aiding/two_sat_speed_err_p95_mps",
                        _p95([eps[k]["two_sat"].speed_mps - speed_true[k] for k in ok]))
            sink.metric("/metrics/aiding/two_sat_lo_err_p95_hz",
                        _p95([eps[k]["two_sat"].lo_hz - lo_true[k] for k in ok]))
        hk = [k for k in ok if eps[k]["two_sat"].held]
        if hk:  # the held epochs (rest, LO or IMU hold) alone
            sink.metric("/metrics/aiding/two_sat_held_speed_err_p95_mps",
                        _p95([eps[k]["two_sat"].speed_mps - speed_true[k] for k in hk]))
            sink.metric("/metrics/aiding/two_sat_held_err_p95_hz", _p95(np.concatenate(
                [np.asarray(two[p])[hk] - np.asarray(ref[p])[hk] for p in prns])))

    def finish(self, sink) -> None:
        pass
