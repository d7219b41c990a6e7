"""Single-point positioning from raw GNSS measurements (stage ``spp``, thesis §2.1.3, §4.1.3).

Inputs: ``/gnss/raw`` epochs and ``/gnss/ephemeris`` (GPS LNAV), optionally ``/baro`` for the
barometer modes. Per epoch: GPS measurements with a valid broadcast ephemeris, on the chosen
signals (``signals``):

- ``"L1"``: L1 C/A pseudoranges, satellite clock with TGD, Klobuchar ionosphere with the
  settings' ``iono_alpha``/``iono_beta``, else the recording's broadcast ``/gnss/iono``
  (:func:`klobuchar_coefficients`), else none;
- ``"iono_free"``: the first-order ionosphere-free combination of L1 C/A with L5 (preferred) or
  L2C, ``P_IF = (f1² P1 − f2² P2)/(f1² − f2²)``, corrected by ``−c·TGD`` like L1 C/A
  (IS-GPS-705 §20.3.3.3.1.2.3 and IS-GPS-200 §30.3.3.3.1.1.2 with the CNAV inter-signal
  corrections ISC taken as zero: they are not decoded), no ionosphere model;
- ``"auto"``: ionosphere-free when at least ``min_satellites`` satellites have two
  frequencies, else L1.

Optional carrier smoothing (``smoothing_s`` > 0): a Hatch filter on each satellite's code with
its carrier phase (same combination, so the ionosphere-free case is divergence-free), reset on
loss of lock or a code/carrier jump larger than ``slip_threshold_m``.

Solver: :func:`estimators.gnss.pvt.solve_pvt` (iterative WLS, C/N0 weighting, elevation mask,
χ² test with fault exclusion, Doppler velocity), warm-started from the previous fix. Other
constellations (Galileo, BeiDou, GLONASS) are tracked by the X20 but their broadcast orbits are
not decoded, so they are not used.

Barometer modes (``baro_mode`` ``pseudorange`` / ``fixed_height``): the barometric altitude
(:mod:`estimators.baro`, 5 s moving average) is calibrated against this stage's own GNSS-only
heights (first ``baro_calibration_s`` of fixes, then the weather-drift bias filter) and enters
the solution as a fictitious pseudorange from the Earth's centre or as a fixed height.

Logged: ``/map/spp``, ``/world/spp`` (+ trail), ``/spp/residuals_m/<G..>``, ``/spp/sky/<G..>``
(elevation_deg, azimuth_deg), ``/spp/dop`` (gdop, pdop, hdop, vdop, tdop),
``/spp/satellites_used``, ``/spp/satellites_tracked``, ``/spp/velocity_enu_mps``,
``/spp/speed_mps``, ``/spp/clock_bias_m``, ``/spp/clock_drift_mps``, ``/spp/sigma_enu_m``,
``/spp/unit_variance``, exclusions on ``/events``; metrics ``/metrics/spp/...``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from estimators.baro import BaroBiasConfig, baro_heights
from estimators.gnss.geodesy import ecef_to_enu, geodetic_to_ecef
from estimators.gnss.pvt import BARO_MODES, PvtConfig, SppEstimator, observations_for_epochs
from estimators.gnss.time import C_MPS, F_L1_HZ, F_L2_HZ, F_L5_HZ
from estimators.receiver_analysis import interpolate_reference
from navscope.pipeline import Block
from navscope.stages.basic import log_track, origin_of

SIGNAL_MODES = ("L1", "iono_free", "auto")
_SECOND = (("5Q", F_L5_HZ), ("5I", F_L5_HZ), ("2L", F_L2_HZ), ("2S", F_L2_HZ))


@dataclass
class SppSettings:
    enabled: bool = field(default=True, metadata={"doc": "single-point positioning from /gnss/raw"})
    signals: str = field(default="auto", metadata={
        "doc": "L1 | iono_free (L1+L5, else L1+L2C) | auto (iono-free when enough satellites)"})
    elevation_mask_deg: float = field(default=10.0, metadata={"doc": "elevation mask (deg)"})
    sigma_pseudorange_m: float = field(default=3.0, metadata={
        "doc": "L1 pseudorange 1-sigma at 45 dB-Hz (m); iono-free: scaled by the combination"})
    sigma_doppler_hz: float = field(default=0.2, metadata={"doc": "Doppler 1-sigma at 45 dB-Hz"})
    cn0_weighting: bool = field(default=True, metadata={"doc": "weight by C/N0"})
    min_cn0_dbhz: float = field(default=20.0, metadata={"doc": "ignore signals below (dB-Hz)"})
    iono_alpha: tuple = field(default=(), metadata={
        "doc": "Klobuchar alpha (4 values, s, s/sc, s/sc^2, s/sc^3); empty: the recording's "
               "/gnss/iono (broadcast_iono), else no L1 iono model"})
    iono_beta: tuple = field(default=(), metadata={"doc": "Klobuchar beta (4 values, s, s/sc...)"})
    broadcast_iono: bool = field(default=True, metadata={
        "doc": "use the recording's /gnss/iono α/β when iono_alpha/iono_beta are empty"})
    apply_troposphere: bool = field(default=True, metadata={"doc": "Saastamoinen + Niell"})
    fault_exclusion: bool = field(default=True, metadata={"doc": "chi2 test + exclusion"})
    chi2_pfa: float = field(default=1e-3, metadata={"doc": "false-alarm probability of the test"})
    max_exclusions: int = field(default=3, metadata={"doc": "exclusions per epoch at most"})
    min_satellites: int = field(default=4, metadata={
        "doc": "satellites needed for the iono-free choice in auto mode"})
    smoothing_s: float = field(default=0.0, metadata={
        "doc": "Hatch carrier-smoothing window (s); 0 = raw code"})
    slip_threshold_m: float = field(default=20.0, metadata={
        "doc": "code-minus-carrier jump that resets the smoothing (m)"})
    baro_mode: str = field(default="none", metadata={
        "doc": "none | pseudorange (altitude as a fictitious range) | fixed_height"})
    sigma_baro_m: float = field(default=3.0, metadata={"doc": "barometric height 1-sigma (m)"})
    baro_calibration_s: float = field(default=60.0, metadata={
        "doc": "calibration window of the barometer against the GNSS-only heights (s)"})
    max_truth_gap_s: float = field(default=1.0, metadata={
        "doc": "scoring: largest reference gap bridged by interpolation (s)"})


@dataclass
class SppResult:
    """Per-epoch arrays (E epochs) of :func:`run_spp`."""

    stamp_ns: np.ndarray
    valid: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    height_m: np.ndarray
    pos_ecef_m: np.ndarray
    vel_enu_mps: np.ndarray
    sigma_enu_m: np.ndarray
    dop: np.ndarray  # (E, 5) gdop, pdop, hdop, vdop, tdop
    clock_bias_m: np.ndarray
    clock_drift_mps: np.ndarray
    n_used: np.ndarray
    n_tracked: np.ndarray
    unit_variance: np.ndarray
    iono_free: np.ndarray
    residuals: dict  # "G10" -> (t_ns list, residual m list)
    normalized: list  # normalised residuals of every used measurement
    sky: dict  # "G10" -> (t_ns list, [(el_deg, az_deg)])
    exclusions: list  # (t_ns, "G10", chi2, threshold)


class _Hatch:
    """Per-satellite Hatch filter state: smoothed code (m), last carrier (m), count, mode."""

    def __init__(self, window_epochs: float, slip_threshold_m: float):
        self.n_max = max(1.0, window_epochs)
        self.slip = slip_threshold_m
        self.state: dict = {}

    def __call__(self, key, code_m, carrier_m, lock_ok: bool):
        if not np.isfinite(carrier_m) or self.n_max <= 1.0:
            self.state.pop(key, None)
            return code_m
        prev = self.state.get(key)
        if prev is not None and lock_ok:
            sm, car, n = prev
            pred = sm + (carrier_m - car)
            if abs(code_m - pred) < self.slip:
                n = min(n + 1.0, self.n_max)
                sm = code_m / n + pred * (n - 1.0) / n
                self.state[key] = (sm, carrier_m, n)
                return sm
        self.state[key] = (code_m, carrier_m, 1.0)
        return code_m


def _epoch_measurements(raw, settings: SppSettings, hatch: _Hatch | None, last_lock: dict):
    """(prn, code m, doppler Hz (L1), cn0, iono_free flag, sigma scale) for one epoch."""
    sysv = np.asarray(raw.system)
    gps = (sysv == ord("G")) & np.isfinite(raw.pseudorange_m)
    gps &= np.asarray(raw.cn0_dbhz) >= settings.min_cn0_dbhz
    prn_of, signal = np.asarray(raw.prn).tolist(), raw.signal
    by_prn: dict[int, dict] = {}
    for i in np.flatnonzero(gps).tolist():
        by_prn.setdefault(int(prn_of[i]), {})[signal[i]] = i
    l1 = {p: s["1C"] for p, s in by_prn.items() if "1C" in s}
    dual = {}
    for p, i1 in l1.items():
        for code, f2 in _SECOND:
            if code in by_prn[p]:
                dual[p] = (i1, by_prn[p][code], f2)
                break
    mode = settings.signals
    use_if = mode == "iono_free" or (mode == "auto" and len(dual) >= settings.min_satellites)
    pr, car_cyc = np.asarray(raw.pseudorange_m).tolist(), raw.carrier_phase_cycles
    lock_s = np.asarray(raw.lock_time_s, np.float64).tolist()
    prns, codes, rows, scales = [], [], [], []
    lam1 = C_MPS / F_L1_HZ
    for p in sorted(dual if use_if else l1):
        i1 = l1[p]
        lock = lock_s[i1]
        lock_ok = lock >= last_lock.get(p, -1.0)
        last_lock[p] = lock
        if use_if:
            _, i2, f2 = dual[p]
            g1 = F_L1_HZ**2 / (F_L1_HZ**2 - f2**2)
            g2 = f2**2 / (F_L1_HZ**2 - f2**2)
            code = g1 * pr[i1] - g2 * pr[i2]
            lock_ok &= lock_s[i2] >= last_lock.get((p, 2), -1.0)
            last_lock[(p, 2)] = lock_s[i2]
            scale = float(np.hypot(g1, g2))
            if hatch is not None:
                car = (g1 * car_cyc[i1] * lam1 - g2 * car_cyc[i2] * (C_MPS / f2))
                code = hatch((p, use_if), float(code), float(car), lock_ok)
        else:
            code = pr[i1]
            scale = 1.0
            if hatch is not None:
                code = hatch((p, use_if), float(code), float(car_cyc[i1] * lam1), lock_ok)
        prns.append(p)
        codes.append(code)
        rows.append(i1)
        scales.append(scale)
    return (np.array(prns, int), np.array(codes, float),
            np.asarray(raw.doppler_hz, float)[rows], np.asarray(raw.cn0_dbhz, float)[rows],
            use_if, np.array(scales, float))


def run_spp(raw_epochs, ephemerides, settings: SppSettings | None = None,
            baro_time_ns=None, baro_height_m=None) -> SppResult:
    """SPP over a list of :class:`recorders.messages.GnssRaw` epochs (time order) with a list
    of GpsEphemeris. ``baro_time_ns``/``baro_height_m``: calibrated barometric ellipsoidal
    heights for the baro modes (NaN where unknown)."""
    s = settings or SppSettings()
    if s.signals not in SIGNAL_MODES:
        raise ValueError(f"spp.signals must be one of {SIGNAL_MODES}, got {s.signals!r}")
    if s.baro_mode not in BARO_MODES:
        raise ValueError(f"spp.baro_mode must be one of {BARO_MODES}, got {s.baro_mode!r}")
    alpha = tuple(float(v) for v in s.iono_alpha) if len(s.iono_alpha) == 4 else None
    beta = tuple(float(v) for v in s.iono_beta) if len(s.iono_beta) == 4 else None
    ephs = list(ephemerides)

    def cfg(mode, scale):
        return PvtConfig(elevation_mask_deg=s.elevation_mask_deg,
                         sigma_pseudorange_m=s.sigma_pseudorange_m * scale,
                         sigma_doppler_hz=s.sigma_doppler_hz, cn0_weighting=s.cn0_weighting,
                         apply_troposphere=s.apply_troposphere, baro_mode=mode,
                         sigma_baro_m=s.sigma_baro_m, chi2_pfa=s.chi2_pfa,
                         fault_exclusion=s.fault_exclusion, max_exclusions=s.max_exclusions)

    est = {}
    n = len(raw_epochs)
    out = SppResult(
        stamp_ns=np.array([r.stamp_ns for r in raw_epochs], np.int64), valid=np.zeros(n, bool),
        lat_deg=np.full(n, np.nan), lon_deg=np.full(n, np.nan), height_m=np.full(n, np.nan),
        pos_ecef_m=np.full((n, 3), np.nan), vel_enu_mps=np.full((n, 3), np.nan),
        sigma_enu_m=np.full((n, 3), np.nan), dop=np.full((n, 5), np.nan),
        clock_bias_m=np.full(n, np.nan), clock_drift_mps=np.full(n, np.nan),
        n_used=np.zeros(n, int), n_tracked=np.zeros(n, int), unit_variance=np.full(n, np.nan),
        iono_free=np.zeros(n, bool), residuals={}, normalized=[], sky={}, exclusions=[])
    hatch = None
    if s.smoothing_s > 0 and n > 1:
        dt = float(np.median(np.diff(out.stamp_ns))) * 1e-9
        hatch = _Hatch(s.smoothing_s / max(dt, 1e-3), s.slip_threshold_m)
    last_lock: dict = {}
    baro_t = None if baro_time_ns is None else np.asarray(baro_time_ns, np.int64)
    baro_h = None if baro_height_m is None else np.asarray(baro_height_m, np.float64)
    prepared = []  # measurements first (the carrier smoothing is sequential), orbits at once
    for k, raw in enumerate(raw_epochs):
        prn, code, dop, cn0, use_if, scales = _epoch_measurements(raw, s, hatch, last_lock)
        out.n_tracked[k] = len(prn)
        out.iono_free[k] = use_if
        hb = None
        if s.baro_mode != "none" and baro_t is not None and len(baro_t):
            v = float(np.interp(raw.stamp_ns, baro_t, baro_h))
            if np.isfinite(v) and baro_t[0] <= raw.stamp_ns <= baro_t[-1]:
                hb = v
        prepared.append((use_if, scales, hb, dict(
            rx_week=raw.week, rx_tow_s=raw.rcv_tow_s, prn=prn, pseudorange_m=code, doppler_hz=dop,
            cn0_dbhz=cn0, iono_alpha=None if use_if else alpha,
            iono_beta=None if use_if else beta, baro_height_m=hb)))
    all_obs = observations_for_epochs(ephs, [p[3] for p in prepared], tgd_scale=1.0)
    res_rows, sky_rows, normalized = [], [], []  # per valid epoch, grouped per satellite below
    for k, (raw, (use_if, scales, hb, _), obs) in enumerate(zip(raw_epochs, prepared, all_obs,
                                                                 strict=True)):
        mode = s.baro_mode if hb is not None else "none"
        key = (mode, use_if)
        if key not in est:
            scale = float(np.median(scales)) if len(scales) else 1.0
            est[key] = SppEstimator(cfg(mode, scale))
            prev = next((e for e in est.values() if e.last is not None), None)
            if prev is not None:
                est[key].last = prev.last
        if len(obs.prn) < (3 if mode == "fixed_height" else 4):
            continue
        sol = est[key].step(obs)
        for other in est.values():  # share the warm start between modes
            if sol.valid:
                other.last = sol
        if not sol.valid:
            continue
        out.valid[k] = True
        out.lat_deg[k] = np.degrees(sol.lat_rad)
        out.lon_deg[k] = np.degrees(sol.lon_rad)
        out.height_m[k] = sol.height_m
        out.pos_ecef_m[k] = sol.pos_ecef_m
        out.vel_enu_mps[k] = sol.vel_enu_mps
        out.sigma_enu_m[k] = np.sqrt(np.maximum(np.diag(sol.cov_pos_enu_m2), 0.0))
        d = sol.dop
        out.dop[k] = (d.gdop, d.pdop, d.hdop, d.vdop, d.tdop)
        out.clock_bias_m[k] = sol.clock_bias_m.get("G", np.nan)
        out.clock_drift_mps[k] = sol.clock_drift_mps
        out.n_used[k] = sol.num_used
        out.unit_variance[k] = sol.unit_variance_factor
        t = int(raw.stamp_ns)
        used = sol.used
        res_rows.append((t, obs.prn[used], sol.residual_m[used]))
        if sol.dof > 0:
            z = sol.normalized_residual[used]
            normalized.append(z[np.isfinite(z)])
        seen = np.isfinite(sol.el_rad)
        sky_rows.append((t, obs.prn[seen], sol.el_rad[seen], sol.az_rad[seen]))
        for _, p in sol.excluded:
            out.exclusions.append((t, f"G{p:02d}", sol.chi2, sol.chi2_threshold))
    out.residuals = _per_satellite(res_rows, lambda v: v[0].tolist())
    out.sky = _per_satellite(sky_rows, lambda v: list(zip(np.degrees(v[0]).tolist(),
                                                          np.degrees(v[1]).tolist(),
                                                          strict=True)))
    out.normalized = np.concatenate(normalized).tolist() if normalized else []
    return out


def _per_satellite(rows, values) -> dict:
    """{"G10": (t_ns list, values(...))} from per-epoch rows (t_ns, prn array, value arrays...),
    satellites in order of first appearance, each in epoch order."""
    if not rows:
        return {}
    n = [len(r[1]) for r in rows]
    t = np.repeat(np.array([r[0] for r in rows], np.int64), n)
    prn = np.concatenate([r[1] for r in rows])
    cols = [np.concatenate([r[k] for r in rows]) for k in range(2, len(rows[0]))]
    uniq, first = np.unique(prn, return_index=True)
    out = {}
    for p in uniq[np.argsort(first)]:
        sel = prn == p
        out[f"G{int(p):02d}"] = (t[sel].tolist(), values([c[sel] for c in cols]))
    return out


def calibrated_baro_heights(block: Block, spp: SppResult, settings: SppSettings):
    """Barometric ellipsoidal heights (t_ns, h_m) calibrated on the GNSS-only SPP heights
    (their first ``baro_calibration_s``, then the weather-drift bias filter)."""
    baro = block.columns.get("/baro")
    if baro is None or not len(baro["stamp_ns"]) or not spp.valid.any():
        return None, None
    t_ns = baro["stamp_ns"]
    t0 = int(t_ns[0])
    ok = spp.valid
    res = baro_heights((t_ns - t0) * 1e-9, baro["pressure_Pa"],
                       (spp.stamp_ns[ok] - t0) * 1e-9, spp.height_m[ok],
                       np.maximum(spp.sigma_enu_m[ok, 2], 1.0),
                       bias_config=BaroBiasConfig(calibration_window_s=settings.baro_calibration_s,
                                                  max_gps_sigma_m=30.0))
    return t_ns, res.height_filtered_m


def klobuchar_coefficients(block: Block, alpha, beta, use_broadcast: bool = True):
    """(α, β, origin) of the L1 Klobuchar model (IS-GPS-200 §20.3.3.5.2.5): the given ``alpha``/
    ``beta`` when both hold 4 values (origin ``"settings"``), else, with ``use_broadcast``, those
    of the last ``/gnss/iono`` message sent before the first ``/gnss/raw`` epoch (or the first
    one) (origin its source: ``lnav``, ``cnav``, ``rinex``, ``sim``), else (None, None, "none")."""
    if len(alpha) == 4 and len(beta) == 4:
        return tuple(map(float, alpha)), tuple(map(float, beta)), "settings"
    msgs = block.messages.get("/gnss/iono") if use_broadcast else None
    if not msgs:
        return None, None, "none"
    raw = block.messages.get("/gnss/raw") or []
    t0 = raw[0].stamp_ns if raw else msgs[0].stamp_ns
    before = [m for m in msgs if m.stamp_ns <= t0]
    m = before[-1] if before else msgs[0]
    return tuple(m.alpha), tuple(m.beta), m.source


class SppStage:
    """Single-point positioning from ``/gnss/raw`` + ``/gnss/ephemeris`` (optionally
    ``/baro``) as the ``spp`` source, with residuals, DOPs, sky plot and metrics."""

    name = "spp"
    Settings = SppSettings

    def __init__(self, settings: SppSettings):
        self.settings = settings
        self.metrics: dict = {}

    def wants(self, block: Block) -> bool:
        return block.has("/gnss/raw") and block.has("/gnss/ephemeris")

    def process(self, block: Block, sink) -> None:
        s = self.settings
        raw = block.messages["/gnss/raw"]
        ephs = [e.ephemeris for e in block.messages["/gnss/ephemeris"]]
        alpha, beta, origin = klobuchar_coefficients(block, s.iono_alpha, s.iono_beta,
                                                     s.broadcast_iono)
        if origin not in ("settings", "none"):
            s = dataclasses.replace(s, iono_alpha=alpha, iono_beta=beta)
            events = block.products.get("events")
            if events is not None:
                events.add(raw[0].stamp_ns, f"spp: Klobuchar α/β from /gnss/iono ({origin})")
        if s.baro_mode != "none" and block.has("/baro"):
            base = run_spp(raw, ephs, SppSettings(**{**s.__dict__, "baro_mode": "none"}))
            bt, bh = calibrated_baro_heights(block, base, s)
            res = run_spp(raw, ephs, s, bt, bh)
        else:
            res = run_spp(raw, ephs, s)
        block.products["spp"] = res
        self._log(block, sink, res)
        if block.has("/truth/state"):
            self._score(block, res)

    def _log(self, block: Block, sink, res: SppResult) -> None:
        ok = res.valid
        t = res.stamp_ns
        events = block.products.get("events")
        if ok.any():
            if origin_of(block) is None:
                i = np.flatnonzero(ok)[0]
                block.products["origin_lla"] = (res.lat_deg[i], res.lon_deg[i], res.height_m[i])
            log_track(sink, block, "spp", t[ok], res.lat_deg[ok], res.lon_deg[ok],
                      res.height_m[ok])
            sink.scalars("/spp/dop", t[ok], res.dop[ok], ["gdop", "pdop", "hdop", "vdop", "tdop"])
            sink.scalars("/spp/velocity_enu_mps", t[ok], res.vel_enu_mps[ok],
                         ["east", "north", "up"])
            sink.scalars("/spp/speed_mps", t[ok], np.hypot(res.vel_enu_mps[ok, 0],
                                                             res.vel_enu_mps[ok, 1]))
            sink.scalars("/spp/sigma_enu_m", t[ok], res.sigma_enu_m[ok], ["east", "north", "up"])
            sink.scalars("/spp/clock_bias_m", t[ok], res.clock_bias_m[ok])
            sink.scalars("/spp/clock_drift_mps", t[ok], res.clock_drift_mps[ok])
            sink.scalars("/spp/unit_variance", t[ok], res.unit_variance[ok])
            if events is not None:
                i = np.flatnonzero(ok)[0]
                events.add(t[i], f"spp: first fix with {res.n_used[i]} satellites"
                           f"{' (iono-free)' if res.iono_free[i] else ''}")
        sink.scalars("/spp/satellites_used", t, res.n_used)
        sink.scalars("/spp/satellites_tracked", t, res.n_tracked)
        for name in sorted(res.residuals):
            rt, rv = res.residuals[name]
            sink.scalars(f"/spp/residuals_m/{name}", rt, rv)
        for name in sorted(res.sky):
            st, sv = res.sky[name]
            sink.scalars(f"/spp/sky/{name}", st, sv, ["elevation_deg", "azimuth_deg"])
        if events is not None:
            for te, name, c2, thr in res.exclusions:
                events.add(te, f"spp: excluded {name} (chi2 residual test failed; after "
                           f"exclusion chi2 {c2:.1f}, threshold {thr:.1f})", "WARN")
        self.metrics = {"epochs": float(len(t)), "availability": float(ok.mean()) if len(t) else
                        np.nan, "exclusions": float(len(res.exclusions))}
        if res.normalized:
            z = np.asarray(res.normalized)
            self.metrics["normalized_residual_rms"] = float(np.sqrt(np.mean(z**2)))

    def _score(self, block: Block, res: SppResult) -> None:
        """Errors against ``/truth/state`` (the only truth read of this stage)."""
        truth = block.columns["/truth/state"]
        self.metrics.update(score_against_reference(
            res, truth["stamp_ns"], truth["lat_deg"], truth["lon_deg"], truth["height_m"],
            truth.get("vel_ned_mps"), self.settings.max_truth_gap_s))

    def finish(self, sink) -> None:
        for key, value in self.metrics.items():
            if np.isfinite(value):
                sink.metric(f"/metrics/spp/{key}", value)


def position_errors_enu_m(lat_deg, lon_deg, height_m, ref_lat_deg, ref_lon_deg, ref_height_m):
    """ENU errors (N, 3) m of positions against reference positions (exact, local frame of the
    reference point)."""
    pos = geodetic_to_ecef(np.radians(lat_deg), np.radians(lon_deg), height_m)
    ref = geodetic_to_ecef(np.radians(ref_lat_deg), np.radians(ref_lon_deg), ref_height_m)
    return ecef_to_enu(pos, ref)


def error_summary(values) -> dict:
    """rms, p95, max of absolute values (NaN ignored)."""
    v = np.abs(np.asarray(values, np.float64))
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"rms": np.nan, "p95": np.nan, "max": np.nan}
    return {"rms": float(np.sqrt(np.mean(v**2))), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


def score_against_reference(res: SppResult, ref_t_ns, ref_lat_deg, ref_lon_deg, ref_height_m,
                            ref_vel_ned_mps=None, max_gap_s: float = 1.0) -> dict:
    """Horizontal / vertical position and velocity errors of the valid SPP epochs against a
    reference interpolated at their times: ``horizontal_{rms,p95,max}_m``,
    ``vertical_{rms,p95,max}_m``, ``velocity_rms_mps`` (3-D), ``horizontal_velocity_rms_mps``,
    ``position_nees_rms`` (horizontal error / its 1-σ, RMS over both axes), ``scored_epochs``."""
    ok = res.valid
    rt = np.asarray(ref_t_ns, np.int64)
    t0 = int(rt[0])
    rs = (rt - t0) * 1e-9
    ts = (res.stamp_ns[ok] - t0) * 1e-9
    ref = interpolate_reference(rs, np.column_stack([ref_lat_deg, ref_lon_deg, ref_height_m]),
                                ts, max_gap_s)
    good = np.isfinite(ref).all(axis=1)
    out: dict = {"scored_epochs": float(np.count_nonzero(good))}
    if not good.any():
        return out
    err = position_errors_enu_m(res.lat_deg[ok][good], res.lon_deg[ok][good],
                                res.height_m[ok][good], ref[good, 0], ref[good, 1], ref[good, 2])
    for k, v in error_summary(np.hypot(err[:, 0], err[:, 1])).items():
        out[f"horizontal_{k}_m"] = v
    for k, v in error_summary(err[:, 2]).items():
        out[f"vertical_{k}_m"] = v
    sig = res.sigma_enu_m[ok][good][:, :2]
    z = err[:, :2] / np.where(sig > 0, sig, np.nan)
    if np.isfinite(z).any():
        out["position_nees_rms"] = float(np.sqrt(np.nanmean(z**2)))
    if ref_vel_ned_mps is not None:
        rv = interpolate_reference(rs, ref_vel_ned_mps, ts, max_gap_s)[good]
        v_enu = np.column_stack([rv[:, 1], rv[:, 0], -rv[:, 2]])
        dv = res.vel_enu_mps[ok][good] - v_enu
        fin = np.isfinite(dv).all(axis=1)
        if fin.any():
            out["velocity_rms_mps"] = float(np.sqrt(np.mean(np.sum(dv[fin] ** 2, axis=1))))
            out["horizontal_velocity_rms_mps"] = float(
                np.sqrt(np.mean(np.sum(dv[fin, :2] ** 2, axis=1))))
    return out

