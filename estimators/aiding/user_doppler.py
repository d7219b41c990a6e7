"""User-Doppler prediction and the Doppler budget of sensor-aided acquisition (thesis §5.2–5.3).

Convention: Doppler positive when the carrier is received above nominal (approaching), as
:mod:`estimators.gnss.doppler`. Angles in radians unless the name says ``_deg``; NED frame.

- Line of sight user → satellite in NED: ``u = [cos E·cos Az, cos E·sin Az, −sin E]``.
- The user moves at along-track speed ``v_AT`` (m/s) along its direction of motion ``ψ_m``
  (rad from north, clockwise) with path slope ``θ_m`` (rad, positive climbing), i.e.
  ``v_ned = v_AT·[cos θ cos ψ, cos θ sin ψ, −sin θ]``. The projection (dimensionless)
  ``α = cos E·cos θ·cos(Az − ψ) + sin E·sin θ`` (eq. 5.5/5.6) gives the user Doppler
  ``f_user = (f_L1/c)·v_AT·α`` (Hz).
- Two-satellite estimate (eq. 5.7): ``f_r,i − f_sat,i = f_LO + (f_L1/c)·α_i·v_AT`` for two
  satellites ⇒ (f_LO, v_AT), singular when α1 ≈ α2: the geometry protection criterion rejects
  pairs with ``|α1 − α2| < min_alpha_difference`` (same form as
  :func:`estimators.ins.tight_ekf.geometry_ok`).
- LO hold (beyond the thesis): when the criterion rejects every pair, the LO Doppler known from
  the previous solutions (:class:`LoTracker`, a random-walk Kalman filter on the receiver-clock
  Doppler fed by ≥ 4-satellite fixes and accepted pairs) leaves one unknown, ``v_AT``, solved by
  least squares ``v = Σ α_i (r_i − f_LO) / (k Σ α_i²)`` (:func:`two_satellite_solve_lo`); an
  LO error ``δf_LO`` gives ``α_j·ᾱ/mean(α²)·δf_LO`` on a satellite with projection α_j (≈ δf_LO
  on the satellites used, whose projections are alike), ``δf_LO`` growing as the TCXO's
  random-walk FM (≈ 1 Hz/√s for Brown & Hwang's h₋₂ = 2e-20).
- Motion recognition (§5.3.1): :func:`estimators.pedestrian.steps.recognise_motion` (2 s
  variance of |accel|) → user-Doppler span ±14 Hz pedestrian (idle or walking), ±250 Hz vehicle
  or unknown; :func:`classify_motion` adds what the variance cannot see — a car cruising on a
  smooth road has the |accel| variance of a standing pedestrian — from the speed of the latest
  fix (above a pedestrian's ``MAX_PEDESTRIAN_SPEED_MPS``) or a vehicle-mode attitude filter.
- Doppler budget (§5.2): satellite part predicted from ephemeris/almanac at the assistance
  position (±15 km) and time (±2 s) with its error bound
  (:func:`estimators.gnss.doppler.doppler_uncertainty`), LO part (cold start: oscillator grade
  in ppm of L1; warm: the drift known from a previous fix ± its uncertainty) and the user part
  (span or sensor prediction ± its error bound). Bins of width ``1/(2·Tp)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimators.acquisition.search import SearchWindow
from estimators.gnss.doppler import doppler_uncertainty
from estimators.gnss.time import C_MPS, F_L1_HZ
from estimators.pedestrian.steps import (
    MOTION_IDLE,
    MOTION_VEHICLE_OR_UNKNOWN,
    MOTION_WALKING,
    recognise_motion,
)

HZ_PER_MPS = F_L1_HZ / C_MPS  # L1 Doppler per m/s of range rate (≈ 5.25 Hz/(m/s))
MAX_PEDESTRIAN_SPEED_MPS = 3.0  # faster than any walk (the simulator's walks: ≤ 2 m/s)
USER_SPAN_PEDESTRIAN_HZ = 14.0
USER_SPAN_VEHICLE_HZ = 250.0
# random-walk FM of a TCXO as LO Doppler (Hz/√s): f_L1·sqrt(2π²·h₋₂), h₋₂ = 2e-20 (Brown & Hwang)
TCXO_LO_RANDOM_WALK_HZ = F_L1_HZ * math.sqrt(2.0 * math.pi**2 * 2e-20)

__all__ = [
    "HZ_PER_MPS", "MOTION_IDLE", "MOTION_VEHICLE_OR_UNKNOWN", "MOTION_WALKING",
    "USER_SPAN_PEDESTRIAN_HZ", "USER_SPAN_VEHICLE_HZ", "DopplerBudget", "TwoSatSolution",
    "LoTracker", "MAX_PEDESTRIAN_SPEED_MPS", "TCXO_LO_RANDOM_WALK_HZ", "alpha_projection",
    "classify_motion", "doppler_bins_count", "doppler_budget", "lo_uncertainty_hz", "los_ned",
    "predict_user_doppler_hz", "recognise_motion", "two_satellite_lo_sigma_hz",
    "two_satellite_predict", "two_satellite_solve", "two_satellite_solve_lo",
    "user_doppler_span_hz",
]


def user_doppler_span_hz(motion) -> np.ndarray:
    """User-Doppler half-span (Hz) per motion class code: ±14 Hz idle/walking pedestrian,
    ±250 Hz vehicle or unknown (the worst case)."""
    m = np.asarray(motion)
    ped = (m == MOTION_IDLE) | (m == MOTION_WALKING)
    return np.where(ped, USER_SPAN_PEDESTRIAN_HZ, USER_SPAN_VEHICLE_HZ)


def classify_motion(accel_norm_mps2, sample_rate_hz: float, gnss_speed_mps=None,
                    vehicle: bool = False,
                    max_pedestrian_speed_mps: float = MAX_PEDESTRIAN_SPEED_MPS) -> np.ndarray:
    """Motion class per IMU sample (``MOTION_*`` codes, §5.3.1): the 2 s |accel| variance
    classes, then "vehicle or unknown" wherever ``gnss_speed_mps`` (per sample, the horizontal
    speed of the latest fix, NaN = none) exceeds ``max_pedestrian_speed_mps``, and everywhere
    when ``vehicle`` (the attitude filter runs in vehicle mode: a car that stops is still a car
    about to move)."""
    motion, _ = recognise_motion(np.asarray(accel_norm_mps2, float), sample_rate_hz)
    if vehicle:
        return np.full(motion.shape, MOTION_VEHICLE_OR_UNKNOWN, motion.dtype)
    if gnss_speed_mps is not None:
        fast = np.asarray(gnss_speed_mps, float) > max_pedestrian_speed_mps  # NaN: False
        motion = np.where(fast, MOTION_VEHICLE_OR_UNKNOWN, motion).astype(motion.dtype)
    return motion


def los_ned(el_rad, az_rad) -> np.ndarray:
    """Unit line of sight user → satellite in NED, (..., 3)."""
    el = np.asarray(el_rad, float)
    az = np.asarray(az_rad, float)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], -1)


def alpha_projection(el_rad, az_rad, motion_dir_rad, path_slope_rad=0.0) -> np.ndarray:
    """Dimensionless projection of the direction of motion on the line of sight (eq. 5.5/5.6):
    ``cos E·cos θ·cos(Az − ψ) + sin E·sin θ``; broadcasts."""
    el = np.asarray(el_rad, float)
    th = np.asarray(path_slope_rad, float)
    return (np.cos(el) * np.cos(th) * np.cos(np.asarray(az_rad) - np.asarray(motion_dir_rad))
            + np.sin(el) * np.sin(th))


def predict_user_doppler_hz(el_rad, az_rad, speed_mps, motion_dir_rad, path_slope_rad=0.0,
                            freq_hz: float = F_L1_HZ) -> np.ndarray:
    """User Doppler (Hz, + = approaching) of a user moving at ``speed_mps`` along its direction
    of motion ``motion_dir_rad`` (from north, clockwise) and path slope ``path_slope_rad``."""
    return (freq_hz / C_MPS) * np.asarray(speed_mps, float) * alpha_projection(
        el_rad, az_rad, motion_dir_rad, path_slope_rad)


@dataclass(frozen=True)
class TwoSatSolution:
    """Eq. 5.7 solution: along-track speed (m/s), LO Doppler (Hz, the common term of the
    measured-minus-satellite Doppler, i.e. the receiver-clock Doppler), the pair used (indices
    into the inputs), its ``|α1 − α2|`` and whether the geometry criterion accepted it (``ok``;
    speed and LO are NaN otherwise). ``method``: ``"pair"`` (eq. 5.7), ``"lo_hold"`` (the
    criterion rejected the pair; speed solved with the LO of previous solutions,
    :func:`two_satellite_solve_lo`) or ``"imu_hold"`` (the speed not observable from the
    Doppler either: the previous speed carried by the IMU's along-track acceleration) or
    ``"rest"`` (a car at rest by the IMU: zero speed, the residuals give the LO);
    ``lo_sigma_hz`` the held LO's 1σ uncertainty (Hz)."""

    speed_mps: float
    lo_hz: float
    pair: tuple[int, int]
    alpha_difference: float
    ok: bool
    method: str = "pair"
    lo_sigma_hz: float = math.nan

    @property
    def held(self) -> bool:
        """Solved without an accepted pair (LO or IMU hold)."""
        return self.method != "pair"


def two_satellite_solve(residual_hz, alpha, min_alpha_difference: float = 0.2,
                        criterion: bool = True, freq_hz: float = F_L1_HZ) -> TwoSatSolution:
    """Along-track speed and LO from ``residual_hz = f_measured − f_sat_predicted`` (Hz) of ≥ 2
    satellites with projections ``alpha`` (dimensionless, :func:`alpha_projection`).

    Uses the pair with the largest ``|α1 − α2|`` (the best conditioned). With ``criterion`` the
    pair is rejected (``ok`` False, NaN outputs) when ``|α1 − α2| < min_alpha_difference``;
    without it any pair with ``α1 ≠ α2`` is solved (large errors near singularity, Fig. 5.20).
    """
    r = np.asarray(residual_hz, float)
    a = np.asarray(alpha, float)
    good = np.flatnonzero(np.isfinite(r) & np.isfinite(a))
    if good.size < 2:
        return TwoSatSolution(math.nan, math.nan, (-1, -1), 0.0, False)
    i, j = good[int(np.argmax(a[good]))], good[int(np.argmin(a[good]))]
    d = float(a[i] - a[j])
    if d <= 0.0 or (criterion and d < min_alpha_difference):
        return TwoSatSolution(math.nan, math.nan, (int(i), int(j)), d, False)
    k = freq_hz / C_MPS
    v = float((r[i] - r[j]) / (k * d))
    lo = float(r[i] - k * a[i] * v)
    return TwoSatSolution(v, lo, (int(i), int(j)), d, True)


def two_satellite_solve_lo(residual_hz, alpha, lo_hz: float, lo_sigma_hz: float = math.nan,
                           min_alpha: float = 0.2, freq_hz: float = F_L1_HZ,
                           rejected: TwoSatSolution | None = None) -> TwoSatSolution:
    """Along-track speed (m/s) with the LO Doppler ``lo_hz`` (Hz) known from previous solutions:
    eq. 5.7 with one unknown, least squares over every satellite,
    ``v = Σ α_i (r_i − f_LO) / (k Σ α_i²)``. Its conditioning is the RMS projection
    ``α_rms = sqrt(Σ α_i²/n)`` (the speed error is ``δf_LO·ᾱ/(k·α_rms²)``): rejected (``ok``
    False) below ``min_alpha``, as the pair criterion. ``rejected``: the pair solution the
    criterion rejected (its pair and ``|α1 − α2|`` are kept for the log)."""
    r = np.asarray(residual_hz, float)
    a = np.asarray(alpha, float)
    good = np.isfinite(r) & np.isfinite(a)
    pair = rejected.pair if rejected is not None else (-1, -1)
    d = rejected.alpha_difference if rejected is not None else 0.0
    if not good.any() or not math.isfinite(lo_hz):
        return TwoSatSolution(math.nan, math.nan, pair, d, False, "lo_hold", lo_sigma_hz)
    a, r = a[good], r[good]
    s2 = float(a @ a)
    if math.sqrt(s2 / a.size) < min_alpha:
        return TwoSatSolution(math.nan, math.nan, pair, d, False, "lo_hold", lo_sigma_hz)
    v = float(a @ (r - lo_hz)) / ((freq_hz / C_MPS) * s2)
    return TwoSatSolution(v, float(lo_hz), pair, d, True, "lo_hold", lo_sigma_hz)


@dataclass
class LoTracker:
    """LO Doppler (Hz, the receiver-clock term of measured − satellite Doppler) as a random walk
    (TCXO random-walk FM, ``random_walk_hz`` Hz/√s), a scalar Kalman filter updated by each
    measurement of it (a ≥ 4-satellite fix's clock drift, an accepted two-satellite solution)
    in time order; :meth:`predict` gives the LO and its 1σ (Hz) at a later time."""

    random_walk_hz: float = TCXO_LO_RANDOM_WALK_HZ
    lo_hz: float = math.nan
    var_hz2: float = math.inf
    t_s: float = math.nan

    def predict(self, t_s: float) -> tuple[float, float]:
        """(LO Hz, 1σ Hz) at ``t_s`` (NaN, inf before the first measurement)."""
        if not math.isfinite(self.lo_hz):
            return math.nan, math.inf
        dt = max(0.0, t_s - self.t_s)
        return self.lo_hz, math.sqrt(self.var_hz2 + self.random_walk_hz**2 * dt)

    def update(self, t_s: float, lo_hz: float, sigma_hz: float) -> None:
        """Fuse a measurement ``lo_hz`` ± ``sigma_hz`` (Hz) made at ``t_s`` (s, not before the
        previous one)."""
        if not (math.isfinite(lo_hz) and math.isfinite(sigma_hz)):
            return
        _, sd = self.predict(t_s)
        p, r = sd**2, sigma_hz**2
        if math.isinf(p):
            self.lo_hz, self.var_hz2 = float(lo_hz), r
        else:
            g = p / (p + r)
            self.lo_hz += g * (lo_hz - self.lo_hz)
            self.var_hz2 = (1.0 - g) * p
        self.t_s = float(t_s)


def two_satellite_lo_sigma_hz(sol: TwoSatSolution, alpha, residual_sigma_hz: float) -> float:
    """1σ (Hz) of a pair solution's LO, ``f_LO = (α_i r_j − α_j r_i)/(α_i − α_j)`` with
    independent residual errors ``residual_sigma_hz``: ``σ_r·sqrt(α_i² + α_j²)/|α_i − α_j|``."""
    a = np.asarray(alpha, float)
    i, j = sol.pair
    return float(residual_sigma_hz * math.hypot(a[i], a[j]) / max(sol.alpha_difference, 1e-9))


def two_satellite_predict(sol: TwoSatSolution, alpha, freq_hz: float = F_L1_HZ) -> np.ndarray:
    """User Doppler (Hz) of satellites with projections ``alpha`` from a two-satellite solution
    (NaN when it was rejected)."""
    return (freq_hz / C_MPS) * sol.speed_mps * np.asarray(alpha, float)


def lo_uncertainty_hz(start: str = "cold", oscillator_ppm: float = 1.0,
                      warm_uncertainty_hz: float = 10.0, freq_hz: float = F_L1_HZ) -> float:
    """LO half-width (Hz): cold start ``ppm·1e-6·f_L1`` (1 ppm TCXO ≈ ±1.58 kHz), warm start
    (drift known from a previous fix) ``warm_uncertainty_hz``."""
    if start == "cold":
        return float(oscillator_ppm * 1e-6 * freq_hz)
    if start == "warm":
        return float(warm_uncertainty_hz)
    raise ValueError(f"start must be 'cold' or 'warm', not {start!r}")


def doppler_bins_count(halfwidth_hz, coherent_s) -> np.ndarray:
    """Bins of width ``1/(2·Tp)`` (Hz) that cover ``±halfwidth_hz``: ``max(1, ⌈2·hw·2Tp⌉)``
    (Tables 5.1/5.2: ±250 Hz at 20 ms → 20 bins, ±6 Hz → 1)."""
    hw = np.asarray(halfwidth_hz, float)
    step = 1.0 / (2.0 * np.asarray(coherent_s, float))
    return np.maximum(1, np.ceil(2.0 * hw / step - 1e-9)).astype(int)


@dataclass
class DopplerBudget:
    """Per-satellite Doppler budget (arrays over ``prn``, Hz). ``center_hz`` =
    satellite + LO + user predictions; ``halfwidth_hz`` = the sum of the three half-widths."""

    prn: np.ndarray
    sat_hz: np.ndarray
    sat_halfwidth_hz: np.ndarray
    lo_hz: float
    lo_halfwidth_hz: float
    user_hz: np.ndarray
    user_halfwidth_hz: np.ndarray
    el_deg: np.ndarray
    az_deg: np.ndarray

    @property
    def center_hz(self) -> np.ndarray:
        return self.sat_hz + self.lo_hz + self.user_hz

    @property
    def halfwidth_hz(self) -> np.ndarray:
        return self.sat_halfwidth_hz + self.lo_halfwidth_hz + self.user_halfwidth_hz

    def windows(self, coherent_ms: float) -> dict[int, SearchWindow]:
        """Acquisition search windows per PRN, bins of ``1/(2·Tp)``."""
        step = 1000.0 / (2.0 * coherent_ms)
        return {int(p): SearchWindow(float(c), float(h), step)
                for p, c, h in zip(self.prn, self.center_hz, self.halfwidth_hz, strict=True)}

    def bins(self, coherent_ms: float, user_only: bool = False) -> np.ndarray:
        """Doppler bins per satellite at Tp (the user part alone with ``user_only``)."""
        hw = self.user_halfwidth_hz if user_only else self.halfwidth_hz
        return doppler_bins_count(hw, coherent_ms / 1000.0)


def doppler_budget(orbits, week: int, tow_s: float, assist_pos_ecef_m, *, user_hz=0.0,
                   user_halfwidth_hz=USER_SPAN_VEHICLE_HZ, lo_hz: float = 0.0,
                   lo_halfwidth_hz: float | None = None, pos_error_m: float = 15e3,
                   time_error_s: float = 2.0, n_directions: int = 8,
                   freq_hz: float = F_L1_HZ) -> DopplerBudget:
    """Doppler budget of each satellite of ``orbits`` (ephemerides or almanacs, one per PRN)
    for a receiver whose position is known to ``pos_error_m`` about ``assist_pos_ecef_m`` and
    time to ``time_error_s`` about (week, tow_s). ``user_hz``/``user_halfwidth_hz``: the user
    part (scalars or per satellite, ordered by PRN); ``lo_halfwidth_hz`` None = cold 1 ppm."""
    u = doppler_uncertainty(orbits, week, [float(tow_s)], assist_pos_ecef_m, pos_error_m,
                            time_error_s, n_directions, freq_hz)
    n = u.prn.size
    lo_hw = lo_uncertainty_hz("cold", freq_hz=freq_hz) if lo_halfwidth_hz is None else float(
        lo_halfwidth_hz)
    return DopplerBudget(u.prn, u.doppler_hz[0], u.err_both_hz[0], float(lo_hz), lo_hw,
                         np.broadcast_to(np.asarray(user_hz, float), (n,)).copy(),
                         np.broadcast_to(np.asarray(user_halfwidth_hz, float), (n,)).copy(),
                         u.el_deg[0], u.az_deg[0])
