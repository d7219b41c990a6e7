"""Hybrid stage: the pedestrian GPS/PNS closed-loop loose EKF of thesis §6.3.3
(:mod:`estimators.hybrid.loose_ped_ekf`) with GPS quality monitoring
(:mod:`estimators.hybrid.gps_quality`). Runs after ``pns`` (``block.products["pns"]``) and
``attitude`` (``block.products["attitude"]``); the estimator never reads ``/truth/*``.

Inputs: the GPS stream ``gps`` (``/gps/...`` or ``/gps2/...``: ``fix`` with its covariance,
``velocity``, ``quality`` HDOP and per-satellite C/N0); the PNS features, walking flag, speed
coefficients and walking heading; the attitude stage's gyro-only heading and its mag-aided
heading, ``mag_trusted`` and the interference flag. The primary walking heading ψ_p is the PNS
walking heading with the gyro-only device heading in place of the filter heading (PNS heading +
the 2 s circular mean of ``wrap(gyro − filter)``), so the heading-bias states describe the
gyro drift and the attitude-filter walking heading (the PNS heading) aids them while the field is
clean. In the PNS unconstrained mode, or without a gyro-only source, ψ_p is the PNS walking
heading and there is no heading aiding. On the stairs the PNS found (barometric floor
changes) the features are scaled by the PNS ``feature_scale``, so the hybrid's speed model gives
the stair speed there. The filter starts at the PNS start position (replay:
the PNS anchors itself on the first fixes) with σ ``sigma_init_pos_m``.

Deviations from the thesis's filter (documented in :mod:`estimators.hybrid.loose_ped_ekf`):
time-correlated fix errors as Gauss–Markov states scaled by the fix's reported accuracy
(``gps_error_model``; ``white`` = the thesis; ``r_scale`` 1, was 2 to cover the correlation
with the white model), velocity σ from the reported accuracy, a 15°
course σ, the NIS-gate recovery (``nis_recovery_s``) and, off by default, the reported-accuracy
rule (``rule_accuracy``). The heading-bias rate noise during interference
(``q_bias_rate_interference``) is 2× the clean value: with 1e-7 rad²/s³ the bias rate grew to
≈ 0.2°/s from biased urban courses and was integrated through the outages (indoor-walk seed 3:
43–46 m p95 with either error model, 14 m with 1e-9).

Replay smoothing (``smoother``, on by default; :mod:`estimators.hybrid.smoother`): the filter also
runs backward over the reversed recording and the two tracks are combined by their covariances,
so that an outage is bridged from both ends. ``/map/hybrid`` is then the combined track and
``/map/hybrid_forward``, ``/world/hybrid_forward`` the forward (real-time) one; fix decisions,
modes, innovations, states and the NEES figures are the forward filter's. The live view's causal
navigator is the ``live_hybrid`` stage.

Outputs: ``/map/hybrid`` and ``/world/hybrid`` (+ ``/trail``) at ``log_rate_hz`` over the whole
walk; ``/hybrid/fix_accepted`` (1/0 per GPS epoch), ``/map/gps_rejected`` (GeoPoints of the
rejected fixes), ``/hybrid/mode`` (0 GPS, 1 MEMS standalone, 2 hybrid per epoch), ``/events``
lines on every mode change (INFO) and every rejected fix with its reason (WARN — a "no GPS
rejected" check is ``count("/events", level="WARN") == 0``), ``/hybrid/coefficients`` (A, B,
C), ``/hybrid/heading_bias_deg``, ``/hybrid/offset_deg``, ``/hybrid/innovations/{pos_ne_m,
speed_mps, course_deg, heading_deg}``, ``/hybrid/nis``, ``/hybrid/sigma_2d_m``.

With ``/truth/state`` (scoring only): ``/errors/hybrid_2d_m``, ``/errors/gps_2d_m`` (every valid
fix of the stream), and static ``/metrics/hybrid/{p95_2d_m, max_2d_m, rms_2d_m, path_p95_m,
path_max_m, pns_p95_2d_m, pns_max_2d_m, gps_p95_2d_m, gps_max_2d_m, nees_in_bounds_fraction,
nees_mean, outlier_rejection_recall, good_fix_rejection_rate, outliers, fixes}`` (with the
smoother also ``forward_{p95,max}_2d_m`` and ``smoothed_nees_in_bounds_fraction``, the combined
track's NEES at the sample before each epoch, where the forward filter has not used the fix):
``path_*`` is the distance of each hybrid position to the reference path (the nearest truth
position at any time — the thesis's "within X m of the reference" figure; exact, with the k-d
tree queried only for the points that can reach the percentile), ``pns_*`` the PNS-only track of
the same run, ``gps_*`` the GPS-only fixes. The simulator's outlier flags are not recorded, so an
**outlier** for scoring is a fix whose 2-D error against truth exceeds ``outlier_error_m`` (15
m); recall = rejected outliers / outliers, good-fix rejection rate = rejected good fixes / good
fixes. NEES: position (2 dof) at each epoch, in bounds when inside the two-sided 95 % χ²
interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d
from scipy.spatial import cKDTree
from scipy.stats import chi2

from estimators.hybrid.gps_quality import GpsEpoch, QualityRules
from estimators.hybrid.loose_ped_ekf import (
    GPS_ERROR_MODELS,
    HybridInputs,
    HybridSettings,
    run_hybrid,
)
from estimators.hybrid.smoother import smooth
from navscope.pipeline import Block, require
from navscope.stages.basic import COLORS, origin_of, to_enu

MODE_NAMES = {0: "GPS", 1: "MEMS standalone", 2: "hybrid"}


@dataclass
class HybridStageSettings:
    enabled: bool = field(default=True, metadata={"doc": "run the pedestrian GPS/PNS hybrid"})
    gps: str = field(default="gps", metadata={
        "doc": "GPS stream used: `gps` (/gps/..., primary) or `gps2` (/gps2/...)"})
    smoother: bool = field(default=True, metadata={
        "doc": "replay: also run the filter backward over the reversed recording and combine "
               "the two by their covariances (two-filter smoother): /map/hybrid is the combined "
               "track, /map/hybrid_forward the forward (real-time) one"})
    smoother_seeded: bool = field(default=True, metadata={
        "doc": "smoother: the backward run starts from the forward run's final heading-bias, "
               "offset and speed-coefficient states (false: from the initial σ)"})
    rule_hdop: bool = field(default=True, metadata={"doc": "reject fixes with HDOP >= hdop_max"})
    hdop_max: float = field(default=2.5, metadata={"doc": "HDOP threshold of rule_hdop"})
    rule_accuracy: bool = field(default=False, metadata={
        "doc": "reject fixes whose reported horizontal accuracy >= accuracy_max_m (not a thesis "
               "rule)"})
    accuracy_max_m: float = field(default=10.0, metadata={
        "doc": "rule_accuracy: largest reported horizontal accuracy √(½·trace C) (m)"})
    rule_cn0: bool = field(default=True, metadata={
        "doc": "reject fixes whose 4th-worst C/N0 of the used satellites <= cn0_4th_min_dbhz"})
    cn0_4th_min_dbhz: float = field(default=25.0, metadata={"doc": "C/N0 threshold (dB-Hz)"})
    rule_motion: bool = field(default=True, metadata={
        "doc": "reject fixes whose GPS motion disagrees with the accelerometer motion state"})
    moving_speed_mps: float = field(default=1.0, metadata={
        "doc": "rule_motion: GPS speed above this while standing rejects the fix (m/s)"})
    max_speed_mps: float = field(default=3.0, metadata={
        "doc": "rule_motion: GPS speed above this rejects the fix (m/s)"})
    rule_nis: bool = field(default=True, metadata={
        "doc": "χ² gate on the position innovation (2 dof)"})
    nis_probability: float = field(default=0.999, metadata={
        "doc": "rule_nis: χ² probability of the gate"})
    nis_recovery_s: float = field(default=3.0, metadata={
        "doc": "rule_nis: after this long with every pre-filtered fix failing the gate, inflate "
               "the position covariance and use the fix (s; 0 = never)"})
    rule_coefficients: bool = field(default=True, metadata={
        "doc": "speed-coefficient variability check (fall back to the previous minute's mean)"})
    coef_jump_mps: float = field(default=0.15, metadata={
        "doc": "rule_coefficients: largest modelled-speed change from the minute mean (m/s)"})
    q_pos_m2ps: float = field(default=0.02, metadata={
        "doc": "position driving noise while walking (m²/s)"})
    q_bias_rate_clean: float = field(default=1e-9, metadata={
        "doc": "heading-bias rate driving noise, clean field (rad²/s³)"})
    q_bias_rate_interference: float = field(default=2e-9, metadata={
        "doc": "heading-bias rate driving noise during magnetic interference (rad²/s³)"})
    q_coef: float = field(default=1e-7, metadata={
        "doc": "speed-coefficient random-walk driving noise (per s)"})
    sigma0_pos_m: float = field(default=3.0, metadata={
        "doc": "fix σ per axis at HDOP 1 when the fix has no covariance (m)"})
    min_fix_sigma_m: float = field(default=0.3, metadata={
        "doc": "floor of the reported fix σ per axis (m): the walker's position within a "
               "stride is not modelled below it (RTK-grade fixes)"})
    r_scale: float = field(default=1.0, metadata={
        "doc": "scale of the white part of the position measurement covariance (the white "
               "model's earlier tuning for correlated fix errors was 2)"})
    gps_error_model: str = field(default="gauss_markov", metadata={
        "doc": "fix error model: `gauss_markov` (time-correlated position/velocity error states "
               "scaled by the reported accuracy) or `white` (the thesis's 8-state filter)"})
    gps_error_tau_s: float = field(default=30.0, metadata={
        "doc": "gauss_markov: correlation time of the fix position error (s)"})
    gps_vel_tau_s: float = field(default=5.0, metadata={
        "doc": "gauss_markov: correlation time of the fix velocity error (s)"})
    gps_white_fraction: float = field(default=0.4, metadata={
        "doc": "gauss_markov: white part of the fix error, as a fraction of the correlated σ"})
    vel_sigma_per_pos_sigma: float = field(default=0.1, metadata={
        "doc": "GPS velocity σ per axis = max(sigma_speed_mps, this × reported position σ) (1/s)"})
    sigma_course_extra_deg: float = field(default=15.0, metadata={
        "doc": "extra σ of the GPS course vs the PNS walking direction (deg)"})
    sigma_speed_mps: float = field(default=0.2, metadata={"doc": "GPS speed σ (m/s)"})
    sigma_heading_deg: float = field(default=5.0, metadata={
        "doc": "σ of the attitude-filter walking heading measurement (deg)"})
    sigma_init_pos_m: float = field(default=10.0, metadata={
        "doc": "σ of the initial position (the PNS start) (m)"})
    log_rate_hz: float = field(default=10.0, metadata={
        "doc": "rate of the logged track, errors and covariance"})
    outlier_error_m: float = field(default=15.0, metadata={
        "doc": "scoring: a fix with a 2-D truth error above this is an outlier (m)"})


def _fourth_worst_cn0(q) -> float:
    cn0 = sorted(s.cn0_dbhz for s in q.satellites if s.used and np.isfinite(s.cn0_dbhz))
    return float(cn0[3]) if len(cn0) >= 4 else float("nan")


def _circ_smooth(a_rad, n):
    z = np.exp(1j * np.where(np.isfinite(a_rad), a_rad, 0.0)) * np.isfinite(a_rad)
    c = np.concatenate([[0], np.cumsum(z)])
    half = n // 2
    i = np.arange(a_rad.size)
    lo, hi = np.clip(i - half, 0, a_rad.size), np.clip(i + half + 1, 0, a_rad.size)
    return np.angle(c[hi] - c[lo])


def _path_distance_tail(ref_xy, ref_t_ns, xy, t_ns, q) -> np.ndarray:
    """Distances (m) of the points ``xy`` to the nearest reference point ``ref_xy`` with the
    same ``q``-th percentile (``np.percentile``, linear) and maximum as the exact
    nearest-neighbour distances, at a fraction of the k-d tree queries: exact for every point
    that can reach the percentile, 0 for the others (their distance is certainly below it).

    An upper bound ``u`` of each distance is the distance to the reference points at its time
    and ±1, ±2, ±3 s. For a level ``L`` (0.8 × the percentile of ``u``, lowered by 0.8 until it
    holds, finally 0), the points with ``u < L`` have distances below ``L``; when those plus the
    exact distances below ``L`` are fewer than ⌊q/100·(n − 1)⌋, the two order statistics that
    the percentile interpolates (and the maximum) are all ≥ ``L`` and exact."""
    n = len(xy)
    d = np.zeros(n)
    if n == 0:
        return d
    j0 = np.clip(np.searchsorted(ref_t_ns, t_ns), 0, len(ref_xy) - 1)
    dt_ref = float(np.median(np.diff(ref_t_ns))) if len(ref_t_ns) > 1 else 1e9
    w = max(1, int(round(1e9 / max(dt_ref, 1.0))))  # reference samples per second
    ub2 = np.full(n, np.inf)
    for off in range(-3 * w, 3 * w + 1, w):
        j = np.clip(j0 + off, 0, len(ref_xy) - 1)
        ub2 = np.minimum(ub2, (xy[:, 0] - ref_xy[j, 0]) ** 2 + (xy[:, 1] - ref_xy[j, 1]) ** 2)
    tree = cKDTree(ref_xy, leafsize=64)  # exact for any layout; 64: faster on dense paths
    rank = int(math.floor(q / 100.0 * (n - 1)))
    done = np.zeros(n, bool)
    level = 0.8 * float(np.sqrt(np.percentile(ub2, q)))
    while True:
        if level < 1e-3:
            level = 0.0
        new = ~done & (ub2 >= (level * (1.0 - 1e-9)) ** 2)  # margin for rounding
        d[new] = tree.query(xy[new])[0]
        done |= new
        if level == 0.0 or (n - done.sum()) + int(np.sum(d[done] < level)) < rank:
            return d
        level *= 0.8


def gps_epochs(block: Block, prefix: str) -> list[GpsEpoch]:
    """The valid fixes of a stream as :class:`GpsEpoch` (N/E from the shared origin)."""
    fix = block.columns.get(f"{prefix}/fix")
    origin = origin_of(block)
    if fix is None or origin is None:
        return []
    ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"]) & np.isfinite(fix["lon_deg"])
    t = np.asarray(fix["stamp_ns"][ok], np.int64)
    h = np.where(np.isfinite(fix["height_m"][ok]), fix["height_m"][ok], origin[2])
    e, n, _u = pymap3d.geodetic2enu(fix["lat_deg"][ok], fix["lon_deg"][ok], h, *origin)
    cov = np.asarray(fix["covariance_enu_m2"][ok], float).reshape(-1, 3, 3)
    ctype = np.asarray(fix["covariance_type"][ok])
    vel = block.columns.get(f"{prefix}/velocity")
    quality = {q.stamp_ns: q for q in block.messages.get(f"{prefix}/quality", [])}
    vmap = {}
    if vel is not None:
        for k, tv in enumerate(np.asarray(vel["stamp_ns"], np.int64).tolist()):
            vmap[tv] = vel["vel_enu_mps"][k]
    out = []
    for k in range(t.size):
        c = np.full((2, 2), np.nan)
        if ctype[k] > 0:
            c = np.array([[cov[k, 1, 1], cov[k, 1, 0]], [cov[k, 0, 1], cov[k, 0, 0]]])
        v = vmap.get(int(t[k]))
        vne = np.array([v[1], v[0]]) if v is not None else np.full(2, np.nan)
        q = quality.get(int(t[k]))
        out.append(GpsEpoch(int(t[k]), np.array([n[k], e[k]]), c, vne,
                            float(q.hdop) if q is not None else float("nan"),
                            _fourth_worst_cn0(q) if q is not None else float("nan")))
    return out


class HybridStage:
    """Pedestrian GPS/PNS loose hybrid (closed-loop EKF, 8 + 4 error states): ``/world/hybrid``."""

    name = "hybrid"
    after = ("attitude", "pns", "spp")  # stages whose products it reads
    Settings = HybridStageSettings

    def __init__(self, settings: HybridStageSettings):
        require(settings.gps in ("gps", "gps2"),
                f"hybrid.gps must be gps or gps2, got {settings.gps!r}")
        require(settings.gps_error_model in GPS_ERROR_MODELS,
                f"hybrid.gps_error_model must be one of {', '.join(GPS_ERROR_MODELS)}, "
                f"got {settings.gps_error_model!r}")
        self.settings = settings

    def wants(self, block: Block) -> bool:
        pns = block.products.get("pns")
        return (pns is not None and "pos_ned_m" in pns and "attitude" in block.products
                and block.has(f"/{self.settings.gps}/fix"))

    def filter_settings(self) -> HybridSettings:
        s = self.settings
        rules = QualityRules(hdop=s.rule_hdop, hdop_max=s.hdop_max, accuracy=s.rule_accuracy,
                             accuracy_max_m=s.accuracy_max_m, cn0=s.rule_cn0,
                             cn0_4th_min_dbhz=s.cn0_4th_min_dbhz, motion=s.rule_motion,
                             moving_speed_mps=s.moving_speed_mps, max_speed_mps=s.max_speed_mps,
                             nis=s.rule_nis, nis_probability=s.nis_probability,
                             nis_recovery_s=s.nis_recovery_s,
                             coefficients=s.rule_coefficients, coef_jump_mps=s.coef_jump_mps)
        return HybridSettings(q_pos_m2ps=s.q_pos_m2ps, q_bias_rate_clean=s.q_bias_rate_clean,
                              q_bias_rate_interference=s.q_bias_rate_interference,
                              q_coef=s.q_coef, sigma0_pos_m=s.sigma0_pos_m,
                              min_fix_sigma_m=s.min_fix_sigma_m, r_scale=s.r_scale,
                              sigma_speed_mps=s.sigma_speed_mps,
                              sigma_heading_rad=math.radians(s.sigma_heading_deg),
                              sigma_init_pos_m=s.sigma_init_pos_m,
                              gps_error_model=s.gps_error_model,
                              gps_error_tau_s=s.gps_error_tau_s, gps_vel_tau_s=s.gps_vel_tau_s,
                              gps_white_fraction=s.gps_white_fraction,
                              vel_sigma_per_pos_sigma=s.vel_sigma_per_pos_sigma,
                              sigma_course_extra_rad=math.radians(s.sigma_course_extra_deg),
                              rules=rules)

    def inputs(self, block: Block) -> tuple[HybridInputs, np.ndarray]:
        pns, att = block.products["pns"], block.products["attitude"]
        t_ns = np.asarray(pns["t_ns"], np.int64)
        psi_walk = np.radians(np.asarray(pns["walking_heading_deg"], float))
        sources = att.get("sources", {})
        att_t = np.asarray(att["t_ns"], np.int64)
        same = att_t.size == t_ns.size and np.array_equal(att_t, t_ns)
        clean = np.zeros(t_ns.size, bool)
        interf = np.zeros(t_ns.size, bool)
        psi_a = np.full(t_ns.size, np.nan)
        psi_p = psi_walk
        if same:
            interf = np.asarray(att["interference"], bool)
            clean = np.asarray(att["mag_trusted"], bool) & ~interf
            if "gyro" in sources and pns.get("mode") == "constrained":
                dt = float(np.median(np.diff(t_ns))) / 1e9
                diff = np.radians(np.asarray(sources["gyro"], float)
                                  - np.asarray(att["heading_deg"], float))
                d = _circ_smooth((diff + np.pi) % (2 * np.pi) - np.pi,
                                 max(3, int(round(2.0 / dt))))
                psi_p = psi_walk + d
                psi_a = psi_walk
        coefs = pns.get("coefficients")
        coef = (np.asarray(coefs, float) if isinstance(coefs, np.ndarray) and
                np.asarray(coefs).shape == (3,) else None)
        # on stairs the PNS speed is FREQ·going: the features scaled by its ratio to the
        # PNS model's speed give the hybrid's model that speed, its coefficient errors scaled too
        k = np.asarray(pns.get("feature_scale", np.ones(t_ns.size)), float)
        inp = HybridInputs((t_ns - t_ns[0]) / 1e9, np.asarray(pns["mean_mps2"]) * k,
                           np.asarray(pns["freq_hz"]) * k, np.asarray(pns["std_mps2"]) * k,
                           np.asarray(pns["walking"], bool),
                           np.where(np.isfinite(psi_p), psi_p, 0.0), psi_a, clean, interf, coef,
                           None if coef is not None else np.asarray(pns["speed_mps"], float))
        return inp, t_ns

    def process(self, block: Block, sink) -> None:
        s = self.settings
        events = block.products["events"]
        origin = origin_of(block)
        inp, t_ns = self.inputs(block)
        epochs = gps_epochs(block, f"/{s.gps}")
        pos0 = np.asarray(block.products["pns"]["pos_ned_m"])[0, :2]
        fs = self.filter_settings()
        res = run_hybrid(inp, fs, epochs, int(t_ns[0]), pos0)
        north, east, cov = res.north_m, res.east_m, None
        dec = max(1, int(round(1e9 / float(np.median(np.diff(t_ns))) / s.log_rate_hz)))
        if s.smoother:
            sm = smooth(inp, fs, epochs, int(t_ns[0]), res, s.smoother_seeded)
            north, east, cov = sm.north_m, sm.east_m, sm.cov_ne_m2
            self._log_track(sink, "hybrid_forward", t_ns, res.north_m, res.east_m, origin, dec)
            sig = np.sqrt(sm.cov_ne_m2[::dec, 0, 0] + sm.cov_ne_m2[::dec, 1, 1])
            fin = np.isfinite(sig)
            sink.scalars("/hybrid/sigma_2d_m", t_ns[::dec][fin], sig[fin])
        else:
            sig = np.sqrt(res.cov_ne_m2[:, 0, 0] + res.cov_ne_m2[:, 1, 1])
            sd = max(1, dec // max(1, int(np.median(np.diff(res.step_index))) if
                                   res.step_index.size > 1 else 1))
            sink.scalars("/hybrid/sigma_2d_m", t_ns[res.step_index][::sd], sig[::sd])
        block.products["hybrid"] = {"t_ns": t_ns, "north_m": north, "east_m": east,
                                    "forward_north_m": res.north_m,
                                    "forward_east_m": res.east_m, "result": res}
        self._log_track(sink, "hybrid", t_ns, north, east, origin, dec)
        recs = res.epochs
        if recs:
            te = np.array([r.t_ns for r in recs], np.int64)
            acc = np.array([r.decision.accepted for r in recs])
            mode = np.array([r.mode for r in recs], float)
            sink.scalars("/hybrid/fix_accepted", te, acc.astype(float))
            sink.scalars("/hybrid/mode", te, mode)
            sink.scalars("/hybrid/coefficients", te, np.array([r.coefficients for r in recs]),
                         ["A_mean_s", "B_freq_m", "C_std_s"])
            sink.scalars("/hybrid/heading_bias_deg", te, np.degrees([r.bias_rad for r in recs]))
            sink.scalars("/hybrid/offset_deg", te, np.degrees([r.offset_rad for r in recs]))
            inn = np.array([r.innovation_ne_m for r in recs])
            sink.scalars("/hybrid/innovations/pos_ne_m", te, inn, ["north", "east"])
            sink.scalars("/hybrid/nis", te, np.array([r.nis for r in recs]))
            sp = np.array([r.innov_speed_mps for r in recs])
            fin = np.isfinite(sp)
            if fin.any():
                sink.scalars("/hybrid/innovations/speed_mps", te[fin], sp[fin])
            co = np.degrees([r.innov_course_rad for r in recs])
            fin = np.isfinite(co)
            if fin.any():
                sink.scalars("/hybrid/innovations/course_deg", te[fin], co[fin])
            by_t = {e.t_ns: e for e in epochs}
            rej = [by_t[r.t_ns] for r in recs if not r.decision.accepted]
            if rej and origin is not None:
                ne = np.array([e.pos_ne_m for e in rej])
                lat, lon, _h = pymap3d.enu2geodetic(ne[:, 1], ne[:, 0], np.zeros(len(rej)),
                                                    *origin)
                sink.geopoints("/map/gps_rejected", [e.t_ns for e in rej],
                               np.column_stack([lat, lon]), (120, 120, 120))
            for r in recs:
                if not r.decision.accepted:
                    events.add(r.t_ns, f"hybrid: {s.gps} fix rejected: {r.decision.reason}",
                               "WARN")
                elif r.decision.reasons:  # NIS recovery
                    events.add(r.t_ns, f"hybrid: {s.gps} fix: {r.decision.reason}", "INFO")
            prev = None
            for r in recs:
                if r.mode != prev:
                    events.add(r.t_ns, f"hybrid: mode {MODE_NAMES[r.mode]}", "INFO")
                    prev = r.mode
            sink.metric("/metrics/hybrid/fixes_accepted_fraction", float(acc.mean()))
        if res.heading_index.size:
            sink.scalars("/hybrid/innovations/heading_deg", t_ns[res.heading_index],
                         np.degrees(res.heading_innov_rad))
        if block.has("/truth/state"):
            self.score(block, sink, t_ns, res, epochs, dec, north, east, cov)

    @staticmethod
    def _log_track(sink, source, t_ns, north_m, east_m, origin, dec) -> None:
        """``/map/<source>``, ``/world/<source>`` (+ trails) every ``dec``-th sample."""
        td, north, east = t_ns[::dec], north_m[::dec], east_m[::dec]
        ok = np.isfinite(north) & np.isfinite(east)
        if origin is None or not ok.any():
            return
        up = np.zeros(ok.sum())
        lat, lon, _h = pymap3d.enu2geodetic(east[ok], north[ok], up, *origin)
        enu = np.column_stack([east[ok], north[ok], up])
        color = COLORS[source]
        sink.geopoints(f"/map/{source}", td[ok], np.column_stack([lat, lon]), color)
        sink.geotrail(f"/map/{source}/trail", np.column_stack([lat, lon]), color)
        sink.points3d(f"/world/{source}", td[ok], enu, color=color)
        sink.trail(f"/world/{source}/trail", enu, color)

    def score(self, block, sink, t_ns, res, epochs, dec, north_m, east_m, cov_s=None) -> None:
        """Scoring against ``/truth/state`` (module doc)."""
        s = self.settings
        truth = block.columns["/truth/state"]
        ok = np.isfinite(truth["lat_deg"])
        if not ok.any():
            return
        enu = to_enu(block, truth["lat_deg"][ok], truth["lon_deg"][ok], truth["height_m"][ok])
        tt = np.asarray(truth["stamp_ns"], np.int64)[ok]
        tn = np.interp(t_ns, tt, enu[:, 1])
        te = np.interp(t_ns, tt, enu[:, 0])
        if cov_s is not None:  # smoothed: the forward (real-time) figures beside
            fwd = np.hypot(res.north_m - tn, res.east_m - te)
            fwd = fwd[np.isfinite(fwd)]
            if fwd.size:
                sink.metric("/metrics/hybrid/forward_p95_2d_m", float(np.percentile(fwd, 95)))
                sink.metric("/metrics/hybrid/forward_max_2d_m", float(fwd.max()))
        err = np.hypot(north_m - tn, east_m - te)
        fin = np.isfinite(err)
        sink.scalars("/errors/hybrid_2d_m", t_ns[::dec][fin[::dec]], err[::dec][fin[::dec]])
        if fin.any():
            e = err[fin]
            sink.metric("/metrics/hybrid/p95_2d_m", float(np.percentile(e, 95)))
            sink.metric("/metrics/hybrid/max_2d_m", float(e.max()))
            sink.metric("/metrics/hybrid/rms_2d_m", float(np.sqrt(np.mean(e**2))))
            sink.metric("/metrics/hybrid/covered_fraction", float(fin.mean()))
            # distance to the reference path (thesis §6.3.3.3: "within 10 m of the reference")
            d_path = _path_distance_tail(enu[:, :2], tt, np.column_stack(
                [east_m[fin], north_m[fin]]), t_ns[fin], 95.0)
            sink.metric("/metrics/hybrid/path_p95_m", float(np.percentile(d_path, 95)))
            sink.metric("/metrics/hybrid/path_max_m", float(d_path.max()))
        pns_pos = block.products["pns"].get("pos_ned_m")
        if pns_pos is not None and len(pns_pos) == t_ns.size:
            pe = np.hypot(pns_pos[:, 0] - tn, pns_pos[:, 1] - te)
            pe = pe[np.isfinite(pe)]
            if pe.size:
                sink.metric("/metrics/hybrid/pns_p95_2d_m", float(np.percentile(pe, 95)))
                sink.metric("/metrics/hybrid/pns_max_2d_m", float(pe.max()))
        if not epochs:
            return
        tg = np.array([e.t_ns for e in epochs], np.int64)
        gne = np.array([e.pos_ne_m for e in epochs])
        gerr = np.hypot(gne[:, 0] - np.interp(tg, tt, enu[:, 1]),
                        gne[:, 1] - np.interp(tg, tt, enu[:, 0]))
        sink.scalars("/errors/gps_2d_m", tg, gerr)
        sink.metric("/metrics/hybrid/gps_p95_2d_m", float(np.percentile(gerr, 95)))
        sink.metric("/metrics/hybrid/gps_max_2d_m", float(gerr.max()))
        acc = {r.t_ns: r.decision.accepted for r in res.epochs}
        accepted = np.array([acc.get(int(t), False) for t in tg])
        outlier = gerr > s.outlier_error_m
        sink.metric("/metrics/hybrid/fixes", float(len(epochs)))
        sink.metric("/metrics/hybrid/outliers", float(outlier.sum()))
        if outlier.any():
            sink.metric("/metrics/hybrid/outlier_rejection_recall",
                        float((~accepted[outlier]).mean()))
        if (~outlier).any():
            sink.metric("/metrics/hybrid/good_fix_rejection_rate",
                        float((~accepted[~outlier]).mean()))
        # NEES of the position at every epoch (2 dof, two-sided 95 %): dᵀ·C⁻¹·d at the epoch's
        # sample with C the covariance at the start of its propagation step
        idx = np.array([r.index for r in res.epochs], int)
        k = np.searchsorted(res.step_index, idx, side="right") - 1
        lo, hi = chi2.ppf(0.025, 2), chi2.ppf(0.975, 2)
        use = (idx >= 0) & (k >= 0)
        use[use] = np.isfinite(res.north_m[idx[use]])
        i, k = idx[use], k[use]
        if i.size:
            d = np.column_stack([res.north_m[i] - tn[i], res.east_m[i] - te[i]])
            x = np.linalg.solve(res.cov_ne_m2[k], d[:, :, None])[:, :, 0]
            nees = d[:, 0] * x[:, 0] + d[:, 1] * x[:, 1]
            sink.metric("/metrics/hybrid/nees_in_bounds_fraction",
                        float(np.mean((nees >= lo) & (nees <= hi))))
            sink.metric("/metrics/hybrid/nees_mean", float(nees.mean()))
        if cov_s is not None:  # the combined track, the sample before each epoch (module doc)
            j = idx[idx >= 1] - 1
            j = j[np.isfinite(north_m[j]) & np.isfinite(cov_s[j]).all(axis=(1, 2))]
            if j.size:
                d = np.column_stack([north_m[j] - tn[j], east_m[j] - te[j]])
                x = np.linalg.solve(cov_s[j], d[:, :, None])[:, :, 0]
                nees = d[:, 0] * x[:, 0] + d[:, 1] * x[:, 1]
                sink.metric("/metrics/hybrid/smoothed_nees_in_bounds_fraction",
                            float(np.mean((nees >= lo) & (nees <= hi))))

    def finish(self, sink) -> None:
        pass

