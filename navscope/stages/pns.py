"""PNS stage: the pedestrian navigation system of thesis §3.5 / §6.3.2 in replay.

Runs after ``attitude`` (its ``block.products["attitude"]`` gives the device heading and the
body FRD → NED attitude); never reads ``/truth/*`` or simulator settings.

1. **Features** of the acceleration magnitude ``|f|`` (m/s²) over ``window_s`` windows at every
   IMU sample (centred in replay, ``centred = false`` for the causal live form): MEAN, STD (RMS1)
   and the periodogram FREQ (:mod:`estimators.pedestrian.features`).
2. **Steps** (:func:`estimators.pedestrian.steps.detect_steps`): cumulative count on
   ``/pns/steps`` (Scalars at every step time) and one ``step N`` line per step on the
   ``/pns/step_events`` TextLog (too many for ``/events``); walking/standing from the windowed
   variance, the §5.3.1 motion class (idle / walking / vehicle-or-unknown) on ``/pns/motion``.
3. **Reliable GPS** epochs of the primary receiver: a fix (status ≥ 0), HDOP < ``gps_hdop_max``
   and the 4th-worst C/N0 of the satellites used > ``gps_cn0_4th_min_dbhz`` (when
   ``/gps/quality`` is recorded), speed below ``gps_max_speed_mps``, and walking at that epoch.
4. **Speed model** ``v = A·MEAN + B·FREQ + C·STD`` calibrated (``calibration``) on the GPS speed
   over ground of the reliable epochs (``gps``: all of them within ``calibration_window_s`` of the
   first; ``gps_fraction``: the first ``calibration_fraction`` of that span) or taken from the
   stored per-FREQ-class table of the user profile (``stored``; also the fallback when there is no
   reliable GPS). ``save_profile = true`` stores the per-class fit of a GPS calibration in
   ``<profile_dir>/<profile>.json`` (:mod:`navscope.profiles`). Method 1 is, by default
   (``prior = "default"``), the Bayesian update of the stored coefficients shipped in
   ``datasets/pns_speed_prior.json`` (whole-walk calibrations of two simulated walkers on seeds
   that are not the evaluation seeds): a calibration walked at one pace fixes the speed at that
   pace and the prior the slope (:func:`estimators.pedestrian.speed_model.
   fit_linear_speed_model_prior`); ``prior_weight`` scales the data against the prior,
   ``prior = "none"`` is the unregularised fit. Without GPS and without a user profile the prior
   mean is the speed model (``prior = "none"``: no PNS track).
   **Placement** (``placement_aware``, :mod:`estimators.pedestrian.placement`): the MEAN and STD
   of ``|f|`` depend on where the device is carried (the thigh's lever arm), FREQ does not, so
   pocket coefficients overestimate the hand / ear speed by ≈ 20 %. The placement class (leg =
   pocket, trunk = hand / ear / belt) is recognised per sample from the gyro's rotation-rate
   spread (leg swing); classes under ``placement_min_share`` of the walking samples are merged
   into the dominant one (a pocket walk stays one class: the single-placement path above). With
   two classes, each has its own prior (``prior`` of the file for the leg, ``placements.trunk``
   for the trunk), updated by the calibration epochs recognised in that class (none ⇒ its prior
   mean); profiles are stored and read per placement (``<profile>`` leg, ``<profile>.trunk``),
   a placement without a profile using its stored default.
   **Stairs** (not in the thesis): inside the barometer stage's floor changes
   (``block.products["baro"]["floor_changes_ns"]``) the walking speed is ``FREQ·stairs_going_m``
   (:func:`estimators.pedestrian.speed_model.stair_speed_mps`: one tread per step), and those
   samples are left out of the calibration; the level-walking model reads the stair gait as a
   brisk walk (≈ 1.2 m/s while climbing at 0.5 m/s). ``feature_scale`` (product) is the ratio of
   the stair speed to the model's there (1 elsewhere) for the hybrid's own speed model. Limit: a
   street steep enough for a floor change (|v_z| > 0.15 m/s over ≥ 2 m, e.g. 12 % at 1.3 m/s)
   is taken as stairs too (``stairs_going_m = 0`` switches the model off); the barometer cannot
   tell the two apart, its 5 s average flattens the flights (rise per step measured
   0.12–0.18 m on the simulator's 0.24 m risers; a 15 % street walked at 1.3 m/s rises
   0.11 m per step).
5. **Walking direction**: constrained — device heading (``heading_source``, the attitude filter by
   default) + the constant device-to-walking offset, the circular mean of ``GPS course − device
   heading`` (device heading averaged over the feature window) at the reliable epochs with speed
   ≥ ``offset_min_speed_mps``. Unconstrained — the acceleration-derived direction of
   :func:`estimators.pedestrian.dead_reckoning.unconstrained_walking_azimuth` (step-frequency
   lock-in of the navigation-frame acceleration, 180° ambiguity from the forward/vertical phase)
   with device-move detection (``pns: device move`` events). ``mode = "auto"`` switches to the
   unconstrained mode when at least ``auto_min_moves`` device moves are detected.
6. **Dead reckoning** from the initial position: the track is the integrated speed along the
   walking azimuth from the recording start, translated so that it best matches the reliable GPS
   fixes of the first ``anchor_window_s`` (least squares on a translation only = the initial
   position). GPS is used for nothing else (calibration, offset, initial position: the thesis's
   protocol), so ``/world/pns`` drifts freely after the calibration.

Outputs: ``/map/pns``, ``/world/pns`` (+ ``/trail``; ``pns_constrained`` too when the
unconstrained mode is on), ``/walking/heading`` (deg, [−180, 180), NaN at wraps, walking only),
``/pns/speed_mps``, ``/pns/features/{mean_mps2,freq_hz,std_mps2}``, ``/pns/walking``,
``/pns/motion``, ``/pns/placement`` (0 trunk, 1 leg), ``/pns/coefficients`` (A, B, C at the
calibration end; per placement ``/metrics/pns/{leg,trunk}_coef_*``), ``/pns/device_offset_deg``
(unconstrained), static ``/metrics/pns/coef_{mean_s,freq_m,std_s}`` and
``/metrics/pns/heading_offset_deg``; tracks and series at ``log_rate_hz``.
``block.products["pns"]`` (per IMU sample): ``t_ns``, ``speed_mps``, ``walking_heading_deg``,
``walking``, ``mean_mps2``, ``freq_hz``, ``std_mps2``, ``placement``, ``coefficients`` (A, B, C
or the class table / per-placement model), ``pos_ned_m`` (N, 3: north, east from the ENU origin,
down NaN — the PNS is 2-D), plus
``step_times_ns``, ``move_times_ns``, ``mode``, ``constrained_pos_ned_m``, ``calibration``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from estimators import frames as fr
from estimators.pedestrian import dead_reckoning as dr
from estimators.pedestrian import features as fe
from estimators.pedestrian import placement as pl
from estimators.pedestrian import speed_model as sm
from estimators.pedestrian import steps as st
from estimators.pedestrian.step_frequency import cumsum0
from navscope import profiles
from navscope.pipeline import Block, require
from navscope.series import break_wraps
from navscope.stages.basic import COLORS, origin_of


@dataclass
class PnsStageSettings:
    enabled: bool = field(default=True, metadata={"doc": "run the pedestrian navigation system"})
    force: bool = field(default=False, metadata={
        "doc": "also run on a vehicle recording (the attitude stage's mode); by default the "
               "PNS, and with it the pedestrian hybrid, is skipped there with an event"})
    window_s: float = field(default=2.0, metadata={
        "doc": "feature window (MEAN, STD, FREQ) of the speed model (s)"})
    centred: bool = field(default=True, metadata={
        "doc": "centred feature windows (replay); false = causal, as live"})
    calibration: str = field(default="gps", metadata={
        "doc": "speed-model calibration: `gps`, `gps_fraction` or `stored` (profile table)"})
    calibration_window_s: float = field(default=float("inf"), metadata={
        "doc": "`gps`: use the reliable GPS epochs within this many s of the first one"})
    calibration_fraction: float = field(default=0.2, metadata={
        "doc": "`gps_fraction`: fraction of the reliable-GPS time span used"})
    method: str = field(default="global", metadata={
        "doc": "least squares: `global` (method 1) or `per_feature` (method 2)"})
    prior: str = field(default="default", metadata={
        "doc": "method 1 regularised toward stored coefficients: `default` (the shipped "
               "datasets/pns_speed_prior.json), `none` (plain least squares) or a prior JSON "
               "path; also the no-GPS, no-profile fallback"})
    prior_weight: float = field(default=1.0, metadata={
        "doc": "weight of the calibration data against the prior (∞ = no prior, → 0 = prior "
               "only)"})
    placement_aware: bool = field(default=True, metadata={
        "doc": "recognise the device placement (leg = pocket, trunk = hand / ear / belt) from "
               "the gyro and use one prior-based speed model per placement (needs the prior "
               "and method `global`)"})
    leg_rotation_spread_min_radps: float = field(default=1.0, metadata={
        "doc": "placement: leg-mounted when the 2 s rotation-rate spread is at least this "
               "(rad/s; thigh swing ≈ 1–3, hand / ear / belt ≈ 0.03–0.8)"})
    placement_min_share: float = field(default=0.05, metadata={
        "doc": "placement classes holding less than this share of the walking samples are "
               "merged into the dominant one"})
    min_calibration_speed_mps: float = field(default=0.3, metadata={
        "doc": "GPS epochs slower than this are not used for calibration"})
    gps_hdop_max: float = field(default=2.5, metadata={
        "doc": "GPS reliable only with HDOP below this (when /gps/quality exists)"})
    gps_cn0_4th_min_dbhz: float = field(default=25.0, metadata={
        "doc": "GPS reliable only when the 4th-worst C/N0 of the used satellites exceeds this"})
    gps_max_speed_mps: float = field(default=3.0, metadata={
        "doc": "GPS epochs faster than this (m/s) are rejected for a pedestrian"})
    mode: str = field(default="auto", metadata={
        "doc": "walking direction: `auto`, `constrained` (heading + offset) or `unconstrained`"})
    auto_min_moves: int = field(default=2, metadata={
        "doc": "auto: device moves detected before switching to the unconstrained mode"})
    heading_source: str = field(default="filter", metadata={
        "doc": "device heading of the constrained mode (an attitude source: filter, gyro, ...)"})
    offset_min_speed_mps: float = field(default=0.5, metadata={
        "doc": "GPS course used for the device-to-walking offset above this speed"})
    anchor_window_s: float = field(default=10.0, metadata={
        "doc": "initial position: reliable GPS fixes of the first this many s"})
    class_edges_hz: tuple = field(default=(1.6, 1.8, 2.0), metadata={
        "doc": "FREQ class boundaries (Hz) of the stored coefficient table"})
    profile: str = field(default="default", metadata={"doc": "user profile name"})
    profile_dir: str = field(default=profiles.DEFAULT_DIR, metadata={
        "doc": "directory of the user-profile JSON files"})
    save_profile: bool = field(default=False, metadata={
        "doc": "store the per-class coefficients of a GPS calibration in the profile"})
    walking_variance_min_m2ps4: float = field(default=0.25, metadata={
        "doc": "walking when the 1 s variance of |f| exceeds this (m/s²)²"})
    motion_idle_variance_max_m2ps4: float = field(default=0.02, metadata={
        "doc": "motion class: idle below this 2 s variance of |f| (m/s²)²"})
    motion_walking_variance_min_m2ps4: float = field(default=0.5, metadata={
        "doc": "motion class: walking above this 2 s variance (between: vehicle or unknown)"})
    stairs_going_m: float = field(default=sm.STAIR_GOING_M, metadata={
        "doc": "stair speed model: inside the barometer's floor changes the speed is the step "
               "frequency × this tread depth (m; 0 = the level-walking model there too)"})
    log_rate_hz: float = field(default=10.0, metadata={
        "doc": "rate of the logged tracks, speed, features and walking direction"})


# ---------------------------------------------------------------------------------------------
# GPS reference
# ---------------------------------------------------------------------------------------------
@dataclass
class GpsReference:
    """Primary-receiver epochs (device time ns), ENU positions from the shared origin, ENU
    velocity (m/s) and the reliability mask with its reasons."""

    t_ns: np.ndarray
    enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    reliable: np.ndarray
    rejected: dict


def _fourth_worst_cn0(q) -> float:
    cn0 = sorted(s.cn0_dbhz for s in q.satellites if s.used and np.isfinite(s.cn0_dbhz))
    return float(cn0[3]) if len(cn0) >= 4 else float("nan")


def gps_reference(block: Block, s: PnsStageSettings) -> GpsReference | None:
    fix = block.columns.get("/gps/fix")
    origin = origin_of(block)
    if fix is None or origin is None:
        return None
    ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"]) & np.isfinite(fix["lon_deg"])
    if ok.sum() < 2:
        return None
    t = np.asarray(fix["stamp_ns"][ok], np.int64)
    h = np.where(np.isfinite(fix["height_m"][ok]), fix["height_m"][ok], origin[2])
    e, n, u = pymap3d.geodetic2enu(fix["lat_deg"][ok], fix["lon_deg"][ok], h, *origin)
    enu = np.column_stack([e, n, u])
    vel = block.columns.get("/gps/velocity")
    v = np.full((len(t), 3), np.nan)
    if vel is not None and len(vel["stamp_ns"]):
        tv = np.asarray(vel["stamp_ns"], np.int64)
        j = np.clip(np.searchsorted(tv, t), 1, len(tv) - 1) if len(tv) > 1 else np.zeros(
            len(t), int)
        if len(tv) > 1:
            j = np.where(np.abs(tv[j - 1] - t) < np.abs(tv[j] - t), j - 1, j)
        close = np.abs(tv[j] - t) < 0.2e9
        v[close] = vel["vel_enu_mps"][j[close]]
    else:  # differenced fixes, centred
        dt = np.gradient(t / 1e9)
        for k in range(3):
            v[:, k] = np.gradient(enu[:, k]) / np.maximum(dt, 1e-3)
    reliable = np.ones(len(t), bool)
    rejected = {}
    quality = block.messages.get("/gps/quality")
    if quality:
        tq = np.array([q.stamp_ns for q in quality], np.int64)
        hdop = np.array([q.hdop for q in quality], float)
        cn0 = np.array([_fourth_worst_cn0(q) for q in quality], float)
        jq = np.clip(np.searchsorted(tq, t), 0, len(tq) - 1)
        near = np.abs(tq[jq] - t) < 0.5e9
        bad_hdop = near & np.isfinite(hdop[jq]) & ~(hdop[jq] < s.gps_hdop_max)  # NaN: not reported
        bad_cn0 = near & (cn0[jq] <= s.gps_cn0_4th_min_dbhz)
        rejected["HDOP"] = int(bad_hdop.sum())
        rejected["4th-worst C/N0"] = int((bad_cn0 & ~bad_hdop).sum())
        reliable &= ~bad_hdop & ~bad_cn0
    speed = np.hypot(v[:, 0], v[:, 1])
    fast = ~(speed <= s.gps_max_speed_mps)
    rejected["speed"] = int((fast & reliable).sum())
    reliable &= ~fast
    return GpsReference(t, enu, v, reliable, rejected)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _circular_interp(t_new, t_old, angle_rad):
    ok = np.isfinite(angle_rad)
    c = np.interp(t_new, t_old[ok], np.cos(angle_rad[ok]))
    sn = np.interp(t_new, t_old[ok], np.sin(angle_rad[ok]))
    return np.arctan2(sn, c)


def _circular_window_mean(angle_rad, window_samples, centred):
    """Circular mean over a window at every sample; ``window_samples`` may vary per sample."""
    n = angle_rad.size
    w = np.broadcast_to(np.maximum(np.asarray(window_samples, int), 1), (n,))
    k = np.arange(n)
    lo = k - w // 2 if centred else k - w + 1
    lo = np.clip(lo, 0, n)
    hi = np.clip(lo + w, 0, n)
    ok = np.isfinite(angle_rad)
    sc = cumsum0(np.where(ok, np.cos(angle_rad), 0.0))
    ss = cumsum0(np.where(ok, np.sin(angle_rad), 0.0))
    return np.arctan2(ss[hi] - ss[lo], sc[hi] - sc[lo])


def _fill_nan_nearest(x):
    """Angles before the attitude initialisation: the first valid value (no position step)."""
    x = np.asarray(x, float).copy()
    ok = np.isfinite(x)
    if not ok.any():
        return x
    idx = np.where(ok, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.flatnonzero(ok)[0])
    idx[:first] = first
    return x[idx]


def _decimation(t_s, rate_hz):
    fs = 1.0 / max(float(np.median(np.diff(t_s))), 1e-6)
    return max(1, int(round(fs / max(rate_hz, 1e-6))))


def _model_note(m) -> str:
    return (f"v = {m.coef_mean_s:.4f}·MEAN + {m.coef_freq_m:.4f}·FREQ + "
            f"{m.coef_std_s:.4f}·STD")


def _placement_note(model, counts) -> str:
    return "; ".join(f"{pl.PLACEMENT_NAMES[c]} ({counts.get(c, 0)} epochs): {_model_note(m)}"
                     for c, m in model.models.items())


def profile_name(profile: str, placement: int) -> str:
    """User-profile file name of a placement class: ``<profile>`` for the leg (pocket; the
    single-placement profiles of earlier versions), ``<profile>.trunk`` for the trunk."""
    return profile if placement == pl.LEG else f"{profile}.{pl.PLACEMENT_NAMES[placement]}"


def recognised_placement(gyro_radps, fs, walking, s: PnsStageSettings) -> np.ndarray:
    """Placement class per IMU sample (:func:`estimators.pedestrian.placement.
    classify_placement`); classes with less than ``placement_min_share`` of the walking samples
    are merged into the dominant class (a slow start or a device move, not a placement)."""
    cls = pl.classify_placement(gyro_radps, fs, pl.PlacementSettings(
        leg_min_radps=s.leg_rotation_spread_min_radps, window_s=s.window_s), s.centred)
    w = np.asarray(walking, bool)
    if not w.any():
        return np.full(cls.size, pl.TRUNK, np.int8)
    share = {c: float(np.mean(cls[w] == c)) for c in (pl.LEG, pl.TRUNK)}
    dominant = max(share, key=share.get)
    for c, f in share.items():
        if c != dominant and f < s.placement_min_share:
            cls[cls == c] = dominant
    return cls


PRIOR_FILE = "pns_speed_prior.json"
PRIOR_FORMAT = "navscope-pns-speed-prior"


def load_prior(spec: str) -> sm.SpeedModelPrior | None:
    """The speed-model prior of ``pns.prior``: ``default`` (shipped file), ``none`` or a path."""
    import json
    from pathlib import Path

    from navscope import datasets
    from navscope.errors import UserError

    if spec == "none":
        return None
    path = datasets.path(PRIOR_FILE) if spec == "default" else Path(spec).expanduser()
    if not path.is_file():
        raise UserError(f"pns.prior: no such file: {path}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != PRIOR_FORMAT:
            raise ValueError(f"not a {PRIOR_FORMAT} file")
        return sm.SpeedModelPrior.from_dict(data["prior"])
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"pns.prior: unreadable prior {path}: {exc}") from None


def load_placement_priors(spec: str) -> dict[int, sm.SpeedModelPrior] | None:
    """Per placement class (``pl.LEG``, ``pl.TRUNK``) the prior of ``pns.prior``: the file's
    ``prior`` (pocket walks) for the leg and its ``placements.trunk`` (hand / ear walks) for the
    trunk; a file without ``placements`` gives its one prior to both classes."""
    import json
    from pathlib import Path

    from navscope import datasets
    from navscope.errors import UserError

    leg = load_prior(spec)
    if leg is None:
        return None
    path = datasets.path(PRIOR_FILE) if spec == "default" else Path(spec).expanduser()
    data = json.loads(path.read_text(encoding="utf-8"))
    try:
        trunk = data.get("placements", {}).get("trunk")
        trunk = leg if trunk is None else sm.SpeedModelPrior.from_dict(trunk)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UserError(f"pns.prior: unreadable trunk prior in {path}: {exc}") from None
    return {pl.LEG: leg, pl.TRUNK: trunk}


@dataclass
class Calibration:
    model: object  # LinearSpeedModel | SpeedClassTable
    source: str
    n_epochs: int
    end_ns: int
    note: str


# ---------------------------------------------------------------------------------------------
# the stage
# ---------------------------------------------------------------------------------------------
class PnsStage:
    """Pedestrian navigation (speed model + walking direction dead reckoning): ``/world/pns``."""

    name = "pns"
    after = ("attitude", "spp", "baro")  # stages whose products it reads
    Settings = PnsStageSettings

    def __init__(self, settings: PnsStageSettings):
        s = settings
        require(s.calibration in ("gps", "gps_fraction", "stored"),
                f"pns.calibration must be gps, gps_fraction or stored, got {s.calibration!r}")
        require(s.mode in ("auto", "constrained", "unconstrained"),
                f"pns.mode must be auto, constrained or unconstrained, got {s.mode!r}")
        require(s.method in (sm.METHOD_GLOBAL, sm.METHOD_PER_FEATURE),
                f"pns.method must be global or per_feature, got {s.method!r}")
        require(0.0 < s.calibration_fraction <= 1.0, "pns.calibration_fraction must be in (0, 1]")
        require(s.window_s > 0, "pns.window_s must be positive")
        require(s.prior_weight > 0, "pns.prior_weight must be positive")
        self.settings = s
        self.prior = load_prior(s.prior)
        self.priors = load_placement_priors(s.prior) if s.placement_aware else None

    def wants(self, block: Block) -> bool:
        imu = block.columns.get("/imu")
        if imu is None or len(imu["stamp_ns"]) <= 10:
            return False
        att = block.products.get("attitude")
        if not self.settings.force and att is not None and att.get("mode") == "vehicle":
            events = block.products.get("events")
            if events is not None:
                events.add(int(imu["stamp_ns"][0]), "pns: not run (the attitude stage found a "
                           "vehicle recording; pns.force = true runs it)", "INFO")
            return False
        return True

    # -- calibration ---------------------------------------------------------------------------
    def _stored(self, name: str | None = None):
        s = self.settings
        loaded = profiles.load_profile(s.profile_dir, name or s.profile)
        return None if loaded is None else loaded[0]

    def _save_tables(self, x, v, sel=None, name=None) -> str:
        """Fit the per-FREQ-class table on the epochs ``sel`` and merge it into profile
        ``name``; returns the note (empty when no class had enough epochs)."""
        s = self.settings
        if sel is not None:
            x, v = x[sel], v[sel]
        name = name or s.profile
        table = sm.SpeedClassTable.fit(list(s.class_edges_hz), x[:, 0], x[:, 1], x[:, 2], v,
                                       s.method, profile=name)
        counts = profiles.class_sample_counts(table, x[:, 1])
        counts = [c if m is not None else 0 for c, m in zip(counts, table.models, strict=True)]
        if not any(counts):
            return ""
        merged, n = profiles.merge(profiles.load_profile(s.profile_dir, name), table, counts)
        return f"; class coefficients stored in {profiles.save_profile(s.profile_dir, merged, n)}"

    def calibrate(self, t_s, t0_ns, feats, freq, walking, gps: GpsReference | None, events,
                  placement=None):
        """Speed model of ``calibration`` (module docstring, step 4). ``placement`` (per sample,
        :mod:`estimators.pedestrian.placement` codes, only the classes present while walking):
        with ``placement_aware`` and a prior, one prior-based model per class."""
        s = self.settings
        mean, std = feats.mean_mps2, feats.rms1_mps2
        classes = (sorted(set(np.unique(placement[walking]).tolist()))
                   if placement is not None else [])
        prior = (self.priors[classes[0]] if self.priors is not None and classes
                 else self.prior)
        by_placement = (self.priors is not None and s.method == sm.METHOD_GLOBAL
                        and len(classes) > 1)
        if s.calibration in ("gps", "gps_fraction") and gps is not None and gps.reliable.any():
            rel = gps.reliable
            tg = (gps.t_ns[rel] - t0_ns) / 1e9
            vg = np.hypot(gps.vel_enu_mps[rel, 0], gps.vel_enu_mps[rel, 1])
            keep = tg <= tg[0] + s.calibration_window_s
            tg, vg = tg[keep], vg[keep]
            fraction = s.calibration_fraction if s.calibration == "gps_fraction" else 1.0
            x, v, te = sm.reference_samples(t_s, mean, freq, std, tg, vg, fraction, walking,
                                            s.min_calibration_speed_mps, return_times=True)
            if v.size >= 10:
                use_prior = self.prior is not None and s.method == sm.METHOD_GLOBAL
                if use_prior and by_placement:
                    k = np.clip(np.searchsorted(t_s, te), 0, t_s.size - 1)
                    model, counts = sm.fit_placement_prior(
                        x, v, placement[k], {c: self.priors[c] for c in classes},
                        s.prior_weight)
                elif use_prior:
                    model = sm.fit_linear_speed_model_prior(x[:, 0], x[:, 1], x[:, 2], v,
                                                            prior, s.prior_weight)
                else:
                    model = sm.fit_linear_speed_model(x[:, 0], x[:, 1], x[:, 2], v, s.method)
                t_end = tg[0] + fraction * (tg[-1] - tg[0])
                end_ns = t0_ns + int(t_end * 1e9)
                how = f"{s.method}, prior {s.prior}" if use_prior else s.method
                note = (f"pns: speed model calibrated on {v.size} GPS epochs "
                        f"({s.calibration}, {how}): " + (
                            _placement_note(model, counts) if isinstance(
                                model, sm.PlacementSpeedModel) else _model_note(model)))
                if s.save_profile and self.priors is not None and classes:
                    # one profile per placement (the features depend on it): <profile> for the
                    # leg epochs, <profile>.trunk for the trunk epochs (profile_name)
                    k = np.clip(np.searchsorted(t_s, te), 0, t_s.size - 1)
                    for c in classes:
                        note += self._save_tables(x, v, placement[k] == c,
                                                  profile_name(s.profile, c))
                elif s.save_profile:
                    note += self._save_tables(x, v)
                return Calibration(model, s.calibration, int(v.size), end_ns, note)
            events.add(t0_ns, f"pns: only {v.size} usable GPS epochs for the speed model, "
                       "falling back to the stored profile", "WARN")
        if self.priors is not None and classes:
            # per placement: its own profile, else that placement's stored default
            tables = {c: self._stored(profile_name(s.profile, c)) for c in classes}
            if any(t is not None for t in tables.values()):
                models = {c: t if t is not None else self.priors[c].model
                          for c, t in tables.items()}
                names = ", ".join(f"{pl.PLACEMENT_NAMES[c]}: " + (
                    f"profile {profile_name(s.profile, c)!r}" if t is not None
                    else f"stored default (prior {s.prior})") for c, t in tables.items())
                model = (models[classes[0]] if len(classes) == 1
                         else sm.PlacementSpeedModel(models))
                return Calibration(model, "stored", 0, t0_ns,
                                   f"pns: stored class coefficients ({names})")
        else:
            table = self._stored()
            if table is not None:
                return Calibration(table, "stored", 0, t0_ns,
                                   f"pns: stored class coefficients of profile {s.profile!r}")
        if self.prior is not None:
            if by_placement:
                m = sm.PlacementSpeedModel({c: self.priors[c].model for c in classes})
                text = _placement_note(m, dict.fromkeys(classes, 0))
            else:
                m = prior.model
                text = _model_note(m)
            return Calibration(m, "prior", 0, t0_ns,
                               f"pns: no profile {s.profile!r}: stored default coefficients "
                               f"(prior {s.prior}): {text}")
        return None

    def heading_offset(self, t_s, t0_ns, psi_dev_win, walking, gps: GpsReference | None):
        """(offset rad, circular std rad, epochs) from GPS course while walking."""
        s = self.settings
        if gps is None or not gps.reliable.any():
            return float("nan"), float("nan"), 0
        rel = gps.reliable
        tg = (gps.t_ns[rel] - t0_ns) / 1e9
        inside = (tg >= t_s[0]) & (tg <= t_s[-1])
        tg = tg[inside]
        vel = gps.vel_enu_mps[rel][inside]
        course = np.arctan2(vel[:, 0], vel[:, 1])
        speed = np.hypot(vel[:, 0], vel[:, 1])
        psi = _circular_interp(tg, t_s, psi_dev_win)
        k = np.clip(np.searchsorted(t_s, tg), 0, t_s.size - 1)
        return dr.estimate_heading_offset(course, psi, speed, walking[k], s.offset_min_speed_mps)

    # -- main ----------------------------------------------------------------------------------
    def process(self, block: Block, sink) -> None:
        from navscope.stages.attitude import imu_frd

        s = self.settings
        events = block.products["events"]
        t_ns, t_s, gyro, accel, _mag = imu_frd(block)
        t0_ns = int(t_ns[0])
        fs = 1.0 / float(np.median(np.diff(t_s)))
        a = fe.accel_norm_mps2(accel)
        feats = fe.time_window_features(a, fs, s.window_s, s.centred, with_freq=True)
        freq = feats.freq_hz
        step_settings = st.StepSettings(
            walking_variance_min_m2ps4=s.walking_variance_min_m2ps4,
            motion_idle_variance_max_m2ps4=s.motion_idle_variance_max_m2ps4,
            motion_walking_variance_min_m2ps4=s.motion_walking_variance_min_m2ps4)
        det = st.detect_steps(a, fs, step_settings, t_s)
        walking = det.walking if s.centred else st.detect_walking(a, fs, step_settings, False)
        motion, _var = st.recognise_motion(a, fs, step_settings, s.centred)
        step_ns = t0_ns + np.round(det.step_times_s * 1e9).astype(np.int64)
        if step_ns.size:
            sink.scalars("/pns/steps", step_ns, np.arange(1, step_ns.size + 1, dtype=float))
            sink.text("/pns/step_events", step_ns, [f"step {i + 1}" for i in range(step_ns.size)],
                      ["INFO"] * step_ns.size)
        dec = _decimation(t_s, s.log_rate_hz)
        td = t_ns[::dec]
        sink.scalars("/pns/features/mean_mps2", td, feats.mean_mps2[::dec])
        sink.scalars("/pns/features/freq_hz", td, freq[::dec])
        sink.scalars("/pns/features/std_mps2", td, feats.rms1_mps2[::dec])
        sink.scalars("/pns/walking", td, walking[::dec].astype(float))
        sink.scalars("/pns/motion", td, motion[::dec].astype(float))
        products = {"t_ns": t_ns, "walking": walking, "mean_mps2": feats.mean_mps2,
                    "freq_hz": freq, "std_mps2": feats.rms1_mps2,
                    "step_times_ns": step_ns, "motion": motion}
        block.products["pns"] = products
        sink.metric("/metrics/pns/steps_detected", float(step_ns.size))

        # speed model
        gps = gps_reference(block, s)
        if gps is not None and sum(gps.rejected.values()):
            reasons = ", ".join(f"{k}: {v}" for k, v in gps.rejected.items() if v)
            events.add(int(gps.t_ns[0]), f"pns: GPS epochs not used ({reasons})", "INFO")
        placement = recognised_placement(gyro, fs, walking, s) if s.placement_aware else None
        if placement is not None:
            sink.scalars("/pns/placement", td, placement[::dec].astype(float))
            products["placement"] = placement
            walk_cls = placement[walking]
            for c in np.unique(walk_cls):
                sink.metric(f"/metrics/pns/placement_{pl.PLACEMENT_NAMES[int(c)]}_share",
                            float(np.mean(walk_cls == c)))
        stairs = self.stairs(block, t_ns, walking)
        cal = self.calibrate(t_s, t0_ns, feats, freq, walking & ~stairs, gps, events, placement)
        if cal is None:
            events.add(t0_ns, "pns: no speed calibration (no reliable GPS, no stored profile "
                       f"{s.profile!r}, pns.prior = none): no PNS track", "WARN")
            return
        events.add(cal.end_ns, cal.note, "INFO")
        if isinstance(cal.model, sm.PlacementSpeedModel):
            speed = cal.model.speed_mps(feats.mean_mps2, freq, feats.rms1_mps2, placement)
            for c, mod in cal.model.models.items():
                if not isinstance(mod, sm.LinearSpeedModel):
                    continue  # a stored class table
                for name, coef in zip(("coef_mean_s", "coef_freq_m", "coef_std_s"),
                                      mod.coefficients, strict=True):
                    sink.metric(f"/metrics/pns/{pl.PLACEMENT_NAMES[c]}_{name}", float(coef))
        else:
            speed = cal.model.speed_mps(feats.mean_mps2, freq, feats.rms1_mps2)
        speed = np.where(walking & np.isfinite(speed), speed, 0.0)
        scale = np.ones(t_ns.size)
        if stairs.any():
            v_stairs = sm.stair_speed_mps(freq[stairs], s.stairs_going_m)
            v_stairs = np.where(np.isfinite(v_stairs), v_stairs, speed[stairs])
            scale[stairs] = np.where(speed[stairs] > 0.1, v_stairs / np.maximum(speed[stairs],
                                                                                0.1), 1.0)
            events.add(int(t_ns[np.flatnonzero(stairs)[0]]), "pns: stair speed model on "
                       f"{stairs.sum() / fs:.0f} s of walking (model {speed[stairs].mean():.2f}"
                       f" → stairs {v_stairs.mean():.2f} m/s)", "INFO")
            speed[stairs] = v_stairs
        sink.metric("/metrics/pns/stairs_s", float(stairs.sum() / fs))
        products.update(stairs=stairs, feature_scale=scale)
        if isinstance(cal.model, sm.LinearSpeedModel):
            coef = cal.model.coefficients
            sink.scalars("/pns/coefficients", [cal.end_ns], coef[None, :],
                         ["A_mean_s", "B_freq_m", "C_std_s"])
            for name, c in zip(("coef_mean_s", "coef_freq_m", "coef_std_s"), coef, strict=True):
                sink.metric(f"/metrics/pns/{name}", float(c))
        sink.scalars("/pns/speed_mps", td, speed[::dec])

        # walking direction
        att = block.products.get("attitude")
        if att is None:
            events.add(t0_ns, "pns: no attitude (the attitude stage did not run): no PNS track",
                       "WARN")
            products.update(speed_mps=speed, coefficients=cal.model,
                            walking_heading_deg=np.full(t_ns.size, np.nan))
            return
        att_t = np.asarray(att["t_ns"], np.int64)
        sources = att.get("sources", {})
        require(s.heading_source in sources or s.heading_source == "filter",
                f"pns.heading_source {s.heading_source!r} is not an attitude source "
                f"(have: {', '.join(sorted(sources))})")
        h_deg = sources.get(s.heading_source, att["heading_deg"])
        if not np.array_equal(att_t, t_ns):
            h_deg = np.degrees(_circular_interp(t_ns, att_t, np.radians(h_deg)))
        psi_dev = _fill_nan_nearest(np.radians(h_deg))
        # the device heading of a body-mounted device swings with the gait (a thigh pocket
        # near pitch ±90°: the EASR axis swings by up to 180° per stride): averaged over one
        # stride (two steps at the local FREQ), else over window_s
        n_win = np.full(t_s.size, max(int(round(s.window_s * fs)), 2))
        stride = walking & np.isfinite(freq) & (freq > 0)
        n_win[stride] = np.rint(2.0 * fs / freq[stride]).astype(int)
        psi_dev_win = _circular_window_mean(psi_dev, n_win, s.centred)
        offset, offset_std, n_off = self.heading_offset(t_s, t0_ns, psi_dev_win, walking, gps)
        if np.isfinite(offset):
            events.add(cal.end_ns, f"pns: device-to-walking offset {math.degrees(offset):.1f}° "
                       f"(σ {math.degrees(offset_std):.1f}°, {n_off} GPS epochs)", "INFO")
            sink.metric("/metrics/pns/heading_offset_deg", math.degrees(offset))
        psi_constrained = fr.wrap_rad(psi_dev_win + (offset if np.isfinite(offset) else 0.0))
        unconstrained = None
        quat = np.asarray(att["quat_wxyz_frd2ned"], float)
        if s.mode in ("auto", "unconstrained") and np.array_equal(att_t, t_ns):
            q = quat.copy()
            bad = ~np.isfinite(q).all(axis=1)
            if bad.all():
                q[:] = [1.0, 0.0, 0.0, 0.0]
            elif bad.any():
                first = int(np.flatnonzero(~bad)[0])
                q[bad] = q[first]
            pset = dr.PnsSettings(window_s=s.window_s,
                                  walking_variance_min_m2ps4=s.walking_variance_min_m2ps4)
            unconstrained = dr.unconstrained_walking_azimuth(accel, q, fs, freq, walking,
                                                             psi_dev_win, pset)
        moves = unconstrained.move_indices if unconstrained is not None else np.empty(0, int)
        use_unc = s.mode == "unconstrained" or (s.mode == "auto" and moves.size
                                                >= s.auto_min_moves)
        if s.mode == "unconstrained" and unconstrained is None:
            events.add(t0_ns, "pns: unconstrained mode needs the attitude at the IMU times; "
                       "using the constrained mode", "WARN")
            use_unc = False
        mode = "unconstrained" if use_unc else "constrained"
        events.add(t0_ns + 1, f"pns: {mode} walking direction ({s.mode}: {moves.size} device "
                   "moves detected)", "INFO")
        if use_unc:
            for k in moves:
                events.add(int(t_ns[k]), "pns: device move detected", "INFO")
            psi = unconstrained.azimuth_rad
            sink.scalars("/pns/device_offset_deg",
                         *break_wraps(td, np.degrees(unconstrained.offset_rad[::dec])))
        else:
            psi = psi_constrained

        # dead reckoning from the initial position
        origin = origin_of(block)
        tracks = {"pns": psi}
        if use_unc:
            tracks["pns_constrained"] = psi_constrained
        positions = {}
        for source, azimuth in tracks.items():
            north, east = dr.dead_reckon(t_s, speed, azimuth)
            north0, east0 = self.anchor(t_s, t0_ns, north, east, gps)
            positions[source] = (north + north0, east + east0)
            if origin is not None:
                self._log_track(sink, source, td, north[::dec] + north0, east[::dec] + east0,
                                origin)
        wd = np.degrees(psi)
        sel = walking[::dec]
        sink.scalars("/walking/heading", *break_wraps(td[sel], wd[::dec][sel]))
        north, east = positions["pns"]
        pos = np.column_stack([north, east, np.full(north.size, np.nan)])
        products.update(
            speed_mps=speed, walking_heading_deg=fr.wrap_deg(wd), coefficients=(
                cal.model.coefficients if isinstance(cal.model, sm.LinearSpeedModel)
                else cal.model),
            pos_ned_m=pos, mode=mode, move_times_ns=t_ns[moves] if use_unc else t_ns[:0],
            calibration={"source": cal.source, "epochs": cal.n_epochs, "end_ns": cal.end_ns,
                         "heading_offset_deg": math.degrees(offset) if np.isfinite(offset)
                         else float("nan")},
            heading_source=s.heading_source)
        if "pns_constrained" in positions:
            n_c, e_c = positions["pns_constrained"]
            products["constrained_pos_ned_m"] = np.column_stack([n_c, e_c,
                                                                 np.full(n_c.size, np.nan)])

    def stairs(self, block: Block, t_ns, walking) -> np.ndarray:
        """Walking samples inside the barometer's floor changes (empty without the barometer
        stage or with ``stairs_going_m`` 0)."""
        baro = block.products.get("baro")
        if self.settings.stairs_going_m <= 0 or baro is None:
            return np.zeros(t_ns.size, bool)
        return walking & sm.in_intervals(t_ns, baro.get("floor_changes_ns", []))

    def anchor(self, t_s, t0_ns, north, east, gps: GpsReference | None) -> tuple[float, float]:
        """Initial position (m, from the ENU origin): the translation that best fits the first
        ``anchor_window_s`` of reliable fixes; (0, 0) = the origin without GPS."""
        if gps is None or not gps.reliable.any():
            return 0.0, 0.0
        rel = gps.reliable
        tg = (gps.t_ns[rel] - t0_ns) / 1e9
        sel = (tg <= tg[0] + self.settings.anchor_window_s) & (tg >= t_s[0]) & (tg <= t_s[-1])
        if not sel.any():
            return 0.0, 0.0
        enu = gps.enu_m[rel][sel]
        dn = enu[:, 1] - np.interp(tg[sel], t_s, north)
        de = enu[:, 0] - np.interp(tg[sel], t_s, east)
        return float(np.mean(dn)), float(np.mean(de))

    @staticmethod
    def _log_track(sink, source, t_ns, north, east, origin):
        up = np.zeros_like(north)
        lat, lon, _h = pymap3d.enu2geodetic(east, north, up, *origin)
        enu = np.column_stack([east, north, up])
        color = COLORS.get(source)
        sink.geopoints(f"/map/{source}", t_ns, np.column_stack([lat, lon]), color)
        sink.points3d(f"/world/{source}", t_ns, enu, color=color)
        sink.trail(f"/world/{source}/trail", enu, color)

    def finish(self, sink) -> None:
        pass
