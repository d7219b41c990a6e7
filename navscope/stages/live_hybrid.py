"""Live hybrid stage: the causal pedestrian navigator of
:mod:`estimators.hybrid.live_navigator` (attitude filter → PNS features → hybrid EKF, one sample
at a time), so that ``navscope record --estimators`` shows a position on the map while recording.

The replay's ``attitude``, ``pns`` and ``hybrid`` stages are batch code over the whole recording
and run when the recording stops; this stage runs on every live window. It is off in replay by
default (it costs per-sample Python); ``--set live_hybrid.enabled=true`` runs it there too, on
one block, with the same result as on the live windows:

* samples and fixes are processed in device-time order up to ``hold_s`` before the newest IMU
  sample (a fix reaches the recorder after the IMU samples of its instant); the rest waits for
  the next window, or for :meth:`finish`;
* the IMU is averaged over groups of ``k`` samples to at most ``rate_hz`` (``k`` from the first
  64 sample intervals), the group phase carrying over from one window to the next; each sample
  takes the newest ``/imu/mag`` field at or before it (at most 0.1 s old);
* the attitude filter starts at the first samples with the field learnt from them and takes the
  WMM field (and normal gravity) of the first fix from that fix on;
* the magnetometer calibration of the attitude stage (calibration turn at the start) is tried on
  the samples so far every ``calibration_every_s`` once the WMM field is known (or after
  ``wait_fix_s``), and used from the next sample on once it succeeds.

The estimator reads only ``/imu``, ``/imu/mag`` and the ``gps`` stream (``hybrid.gps``): never
``/truth/*``, which is only scored.

Outputs, source ``hybrid_live`` (DESIGN.md sources), at ``log_rate_hz``: ``/map/hybrid_live``,
``/world/hybrid_live``, ``/hybrid_live/sigma_2d_m``, ``/hybrid_live/mode`` (0 GPS, 1 MEMS
standalone, 2 hybrid), ``/heading/filter_live`` (the streaming filter's device heading, deg);
per fix ``/hybrid_live/fix_accepted`` (1/0). With ``/truth/state``: ``/errors/hybrid_live_2d_m``
and static ``/metrics/hybrid_live/{p95_2d_m, max_2d_m, alignment_latency_s}`` (latency: from
the first fix to the first estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from estimators import frames as fr
from estimators.attitude import filter as af
from estimators.attitude.leveling import initial_attitude_quat
from estimators.earth import normal_gravity_mps2
from estimators.hybrid.live_navigator import (
    WALKING_MODES,
    LiveNavigator,
    LiveNavigatorSettings,
)
from estimators.pedestrian import dead_reckoning as dr
from navscope.pipeline import Block, require
from navscope.series import break_wraps_continued
from navscope.stages.attitude import (
    SYNTHETIC_FIELD_NED_T,
    AttitudeSettings,
    Reference,
    calibrate_mag,
    first_fix,
    imu_frd,
    learnt_reference,
    reference_mismatch,
    wmm_reference,
)
from navscope.stages.basic import COLORS, origin_of
from navscope.stages.hybrid import HybridStage, HybridStageSettings, gps_epochs
from navscope.stages.pns import PnsStageSettings, load_prior

RATE_SAMPLES = 64  # sample intervals that fix the IMU decimation
NO_MAG = "no magnetometer"  # calibrate_mag's note without a field: not retried
MAG_MAX_AGE_S = 0.1  # an IMU sample takes the newest field sample up to this old


@dataclass
class LiveHybridSettings:
    enabled: bool = field(default=False, metadata={
        "doc": "run the causal live navigator (on by default in `navscope record --estimators`; "
               "off in replay, where `hybrid` is the reference)"})
    rate_hz: float = field(default=100.0, metadata={
        "doc": "IMU rate of the navigator (Hz; higher rates are averaged down)"})
    hold_s: float = field(default=1.0, metadata={
        "doc": "samples within this many s of the newest IMU sample wait for late fixes (s)"})
    wait_fix_s: float = field(default=60.0, metadata={
        "doc": "the magnetometer calibration waits this long (s of data) for the first fix "
               "(its WMM field), then goes on without it"})
    log_rate_hz: float = field(default=5.0, metadata={
        "doc": "rate of the logged live track (Hz)"})
    calibration_every_s: float = field(default=10.0, metadata={
        "doc": "magnetometer calibration (the attitude stage's, on the samples so far) tried "
               "every this many s of data until it succeeds or attitude.calibration_max_s ends"})


def _synthetic_field(accel_frd_mps2) -> np.ndarray:
    """No magnetometer: a field consistent with heading 0 at the levelled attitude, for the
    filter's initialisation only (as the attitude stage's): the heading is then relative to the
    start, and the EKF's offset state, σ π at alignment, turns it to the GPS course."""
    q = initial_attitude_quat(accel_frd_mps2)
    return fr.quat_rotate(fr.quat_conjugate(q), SYNTHETIC_FIELD_NED_T)


class LiveHybridStage:
    """Causal GPS/PNS hybrid on the live windows (module doc): ``/map/hybrid_live``."""

    name = "live_hybrid"
    after = ()
    Settings = LiveHybridSettings
    uses = {"attitude": AttitudeSettings, "hybrid": HybridStageSettings,
            "pns": PnsStageSettings}

    def __init__(self, settings: LiveHybridSettings, attitude: AttitudeSettings | None = None,
                 hybrid: HybridStageSettings | None = None, pns: PnsStageSettings | None = None):
        require(settings.rate_hz > 0, "live_hybrid.rate_hz must be positive")
        require(settings.log_rate_hz > 0, "live_hybrid.log_rate_hz must be positive")
        self.settings = settings
        self.hybrid_settings = hybrid or HybridStageSettings()
        self.pns_settings = pns or PnsStageSettings()
        self.attitude_settings = attitude or AttitudeSettings()
        require(self.pns_settings.mode in WALKING_MODES,
                f"pns.mode must be one of {', '.join(WALKING_MODES)}, "
                f"got {self.pns_settings.mode!r}")
        self._filter_settings = HybridStage(self.hybrid_settings).filter_settings()  # checked
        self._ref = Reference()
        self._hist: list | None = []  # navigator inputs (t s, gyro, accel, mag) for calibration
        self._cal_next_s = self.attitude_settings.calibration_min_s
        self._events = None
        self._notes: list[tuple[int, str, str]] = []
        self.nav: LiveNavigator | None = None
        self._raw: list[np.ndarray] = []  # pending IMU rows: ns from the first, gyro, accel, mag
        self._mag: list[np.ndarray] = []  # pending field rows: ns from the first IMU sample, T
        self._fixes: list = []  # pending (t_ns, GpsEpoch)
        self._first_fix = None  # (lat, lon, h, t_ns)
        self._t_first_ns: int | None = None
        self._k: int | None = None  # IMU samples averaged per navigator sample
        self._rate_in_hz = float("nan")  # the IMU's own rate (Hz)
        self._last_heading = None  # (t_ns, deg) last logged, for the wraps between windows
        self._newest_ns = -(2**62)
        self._origin = None
        self._next_log_s = -math.inf
        self._track: list[tuple] = []  # logged (t_ns, north, east) arrays
        self._truth: list[dict] = []

    def wants(self, block: Block) -> bool:
        return "/imu" in block.columns or bool(self._raw)

    # -- inputs ---------------------------------------------------------------------------------
    def _take(self, block: Block) -> None:
        imu = block.columns.get("/imu")
        if imu is not None and len(imu["stamp_ns"]):
            t_ns, _t_s, gyro, accel, _mag = imu_frd(block)
            if self._t_first_ns is None:
                self._t_first_ns = int(t_ns[0])
            # ns from the first sample: exact in float64 (absolute ns would round to 256 ns)
            nan = np.full((len(t_ns), 3), np.nan)  # the field: _fill_field, at processing
            rows = np.column_stack([(t_ns - self._t_first_ns).astype(float), gyro, accel, nan])
            self._raw.append(rows)
            self._newest_ns = max(self._newest_ns, int(t_ns[-1]))
        mag = block.columns.get("/imu/mag")
        if mag is not None and len(mag["stamp_ns"]) and self._t_first_ns is not None:
            t = (np.asarray(mag["stamp_ns"], np.int64) - self._t_first_ns).astype(float)
            self._mag.append(np.column_stack([t, fr.flu_to_frd(mag["field_T"])]))
        if self._first_fix is None:
            pos = first_fix(block)
            if pos is not None:
                fix = block.columns["/gps/fix"]
                ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
                self._first_fix = (*pos, int(fix["stamp_ns"][np.flatnonzero(ok)[0]]))
        origin = origin_of(block)
        if self._origin is None:
            self._origin = origin
        prefix = f"/{self.hybrid_settings.gps}"
        if block.has(f"{prefix}/fix") and origin is not None:
            self._fixes += [(e.t_ns, e) for e in gps_epochs(block, prefix)]
        truth = block.columns.get("/truth/state")
        if truth is not None and len(truth["stamp_ns"]):
            self._truth.append(truth)

    def _start(self) -> None:
        """The navigator, at the first samples: the field reference is learnt from them until
        the first fix gives the WMM (:meth:`_set_reference`)."""
        p = self.pns_settings
        prior = load_prior(p.prior)
        coef = tuple(map(float, prior.mean)) if prior is not None else (0.0, 0.0, 0.0)
        cov = tuple(np.ravel(prior.cov).astype(float)) if prior is not None else None
        nav = LiveNavigatorSettings(
            attitude=af.Settings(), hybrid=self._filter_settings,
            pns=dr.PnsSettings(window_s=p.window_s,
                               walking_variance_min_m2ps4=p.walking_variance_min_m2ps4),
            coefficients=coef, coefficient_cov=cov, walking_mode=p.mode)
        self.nav = LiveNavigator(nav, self._rate_in_hz / self._k, self._t_first_ns)

    def _set_reference(self) -> None:
        """The WMM field and normal gravity at the first fix, from then on."""
        ref = wmm_reference(*self._first_fix[:3], self._t_first_ns)
        self._ref = ref
        gravity = float(normal_gravity_mps2(math.radians(ref.lat_deg), ref.height_m))
        self.nav.set_reference(ref.declination_deg, ref.total_T, ref.dip_deg, gravity)
        self._notes.append((self._first_fix[3], f"live_hybrid: reference field {ref.source}: "
                            f"{ref.total_T * 1e9:.0f} nT, dip {ref.dip_deg:.1f}°, declination "
                            f"{ref.declination_deg:.1f}°", "INFO"))

    # -- the run --------------------------------------------------------------------------------
    def _run(self, horizon_ns: float) -> None:
        raw = np.concatenate(self._raw) if self._raw else np.zeros((0, 10))
        if self._k is None:
            if raw.shape[0] <= RATE_SAMPLES and horizon_ns < math.inf:
                return
            dt = np.median(np.diff(raw[:RATE_SAMPLES + 1, 0])) / 1e9 if raw.shape[0] > 1 else 0
            self._rate_in_hz = 1.0 / dt if dt > 0 else self.settings.rate_hz
            self._k = max(1, int(round(self._rate_in_hz / self.settings.rate_hz)))
        if self.nav is None:
            self._start()
        k, t0 = self._k, self._t_first_ns
        n_ready = int(np.searchsorted(raw[:, 0], horizon_ns - t0, side="right"))
        n_groups = n_ready // k if horizon_ns < math.inf else -(-n_ready // k)
        used = min(n_groups * k, raw.shape[0])
        self._fill_field(raw[:used])
        groups = [raw[i:i + k] for i in range(0, used, k)]
        self._raw = [raw[used:]] if used < raw.shape[0] else []
        fixes = sorted(self._fixes, key=lambda x: x[0])
        j = 0
        for g in groups:
            t_rel_ns = g[-1, 0]
            while j < len(fixes) and fixes[j][0] - t0 <= t_rel_ns:
                self._fix(fixes[j][1])
                j += 1
            m = g[0, 1:] if k == 1 else g[:, 1:].mean(axis=0)
            t_s = t_rel_ns / 1e9
            mag = m[6:9]
            if not self.nav.att.initialised and not np.isfinite(mag).all():
                mag = _synthetic_field(m[3:6])
            self.nav.imu(t_s, m[0:3], m[3:6], mag)
            if self._hist is not None:
                self._hist.append((t_s, m[0:3], m[3:6], m[6:9]))
                if t_s >= self._cal_next_s and (np.isfinite(self._ref.total_T)
                                                or t_s >= self.settings.wait_fix_s):
                    self._calibrate(t_s)
        if horizon_ns == math.inf:
            for _t, ep in fixes[j:]:
                self._fix(ep)
            j = len(fixes)
        self._fixes = fixes[j:]

    def _fill_field(self, rows: np.ndarray) -> None:
        """The field at each IMU row: the newest ``/imu/mag`` sample at or before it, at most
        ``MAG_MAX_AGE_S`` old (the same in one block as on windows, whatever the two rates;
        the MTi's field at the IMU's own stamps is taken as is)."""
        if not len(rows):
            return
        if not self._mag:
            return  # no magnetometer (yet): the field stays NaN
        mags = np.concatenate(self._mag)
        if len(mags) > 1 and np.any(np.diff(mags[:, 0]) < 0):
            mags = mags[np.argsort(mags[:, 0], kind="stable")]
        j = np.searchsorted(mags[:, 0], rows[:, 0], side="right") - 1
        ok = (j >= 0) & (rows[:, 0] - mags[np.maximum(j, 0), 0] <= MAG_MAX_AGE_S * 1e9)
        rows[ok, 7:10] = mags[j[ok], 1:4]
        self._mag = [mags[max(int(j[-1]), 0):]]  # the newest used stays for the next rows

    def _fix(self, ep) -> None:
        if not np.isfinite(self._ref.total_T) and self._first_fix is not None and \
                ep.t_ns >= self._first_fix[3]:
            self._set_reference()
        self.nav.gps(ep)

    def _calibrate(self, t_s: float) -> None:
        """The attitude stage's calibration on the samples so far (module doc); on success the
        navigator's filter is calibrated from the next sample on."""
        a = self.attitude_settings
        t = np.array([h[0] for h in self._hist])
        gyro, accel, mag = (np.array([h[k] for h in self._hist]) for k in (1, 2, 3))
        t_ns = self._t_first_ns + int(round(t_s * 1e9))
        cal = calibrate_mag(t, gyro, accel, mag, self._ref, a) if a.calibrate_mag else None
        if cal is not None and cal.calibrated:
            total, dip = self._ref.total_T, self._ref.dip_deg
            learnt_total, learnt_dip = learnt_reference(t, gyro, accel, cal.apply(mag),
                                                        cal.window_s, a)
            if reference_mismatch(self._ref, learnt_total, learnt_dip, a):
                total, dip = learnt_total, learnt_dip
            self.nav.set_mag_calibration(cal.hard_iron_frd_T, cal.soft_iron_correction,
                                         total, dip)
            self._notes.append((t_ns, f"live_hybrid: {cal.note}, used from {t_s:.0f} s", "INFO"))
            self._hist = None
        elif t_s >= a.calibration_max_s or not a.calibrate_mag or cal.note == NO_MAG:
            self._notes.append((t_ns, "live_hybrid: magnetometer not calibrated"
                                + (f" ({cal.note})" if cal is not None else ""), "WARN"))
            self._hist = None
        else:
            self._cal_next_s = t_s + self.settings.calibration_every_s

    def process(self, block: Block, sink) -> None:
        self._events = block.products.get("events", self._events)
        self._take(block)
        self._run(self._newest_ns - self.settings.hold_s * 1e9)
        self._log(sink)

    def finish(self, sink) -> None:
        if self._raw or self._fixes:
            self._run(math.inf)
            self._log(sink)
        self._score(sink)

    # -- outputs --------------------------------------------------------------------------------
    def _log(self, sink) -> None:
        if self._events is not None:
            for note in self._notes:
                self._events.add(*note)
            self._notes = []
        nav = self.nav
        if nav is None:
            return
        fixes, nav.fixes = nav.fixes, []
        records, nav.records = nav.records, []
        if records:
            sink.scalars("/hybrid_live/fix_accepted", np.array([r.t_ns for r in records],
                                                                np.int64),
                         np.array([float(r.decision.accepted) for r in records]))
        step = 1.0 / self.settings.log_rate_hz
        keep = []
        for f in fixes:
            if f.t_s >= self._next_log_s - 1e-9:
                keep.append(f)
                self._next_log_s = f.t_s + step
        if not keep or self._origin is None:
            return
        t_ns = self._t_first_ns + np.round(np.array([f.t_s for f in keep]) * 1e9).astype(np.int64)
        north = np.array([f.north_m for f in keep])
        east = np.array([f.east_m for f in keep])
        up = np.zeros(len(keep))
        lat, lon, _h = pymap3d.enu2geodetic(east, north, up, *self._origin)
        color = COLORS["hybrid_live"]
        sink.geopoints("/map/hybrid_live", t_ns, np.column_stack([lat, lon]), color)
        sink.points3d("/world/hybrid_live", t_ns, np.column_stack([east, north, up]),
                      color=color)
        sink.scalars("/hybrid_live/sigma_2d_m", t_ns, np.array([f.sigma_2d_m for f in keep]))
        sink.scalars("/hybrid_live/mode", t_ns, np.array([float(f.mode) for f in keep]))
        t_h, heading, self._last_heading = break_wraps_continued(
            self._last_heading, t_ns, [f.heading_deg for f in keep])
        sink.scalars("/heading/filter_live", t_h, heading)  # NaN at ±180° wraps (DESIGN.md)
        self._track.append((t_ns, north, east))

    def _score(self, sink) -> None:
        if not self._truth or not self._track or self._origin is None:
            return
        truth = {k: np.concatenate([t[k] for t in self._truth])
                 for k in ("stamp_ns", "lat_deg", "lon_deg", "height_m")}
        ok = np.isfinite(truth["lat_deg"])
        if not ok.any():
            return
        e, n, _u = pymap3d.geodetic2enu(truth["lat_deg"][ok], truth["lon_deg"][ok],
                                        truth["height_m"][ok], *self._origin)
        tt = np.asarray(truth["stamp_ns"], np.int64)[ok]
        t_ns, north, east = (np.concatenate(x) for x in zip(*self._track, strict=True))
        err = np.hypot(north - np.interp(t_ns, tt, n), east - np.interp(t_ns, tt, e))
        sink.scalars("/errors/hybrid_live_2d_m", t_ns, err)
        sink.metric("/metrics/hybrid_live/p95_2d_m", float(np.percentile(err, 95)))
        sink.metric("/metrics/hybrid_live/max_2d_m", float(err.max()))
        if self._first_fix is not None:
            sink.metric("/metrics/hybrid_live/alignment_latency_s",
                        float((t_ns[0] - self._first_fix[3]) / 1e9))
