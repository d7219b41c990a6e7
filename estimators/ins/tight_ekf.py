"""The thesis's non-standard tight GPS/INS coupling for a land vehicle: the 9-state EKF on the
along-track INS (thesis §6.2, eq. 6.21–6.25; THESIS_NOTES §5.2) plus attitude-error states for
the levelling and heading errors of the attitude filter (below). Usable from two satellites.

Public API::

    TightSettings, TightEkf(settings, origin_lla, init: TightInit)
        .propagate(t_start_s, t_end_s, ...)  (via run), .update_ins_speed(), .update_gnss(epoch),
        .update_baro(height_m), .init_heading(heading_in_rad, course_rad)
    prepare_epochs(ephemerides, epochs) -> list[GnssEpoch]   (satellite states, vectorised)
    select_satellites(epochs, mode) -> list[np.ndarray]       ("all" | "two_latest" | N)
    geometry_ok(alpha, min_difference) -> bool
    run_tight_ekf(t_s, inputs: AlongTrackInputs, epochs, settings, origin_lla, init,
                  baro_t_s=None, baro_height_m=None, at_rest=None, course_rad=None)
        -> TightResult
    BaroCalibration.fit(gps_t_s, gps_height_m, baro_t_s, baro_height_m, window_s)

State (14, ``x``), units and models::

    0:3 p   position, local curvilinear NED about ``origin_lla`` (m)       ṗ = v·u(θ, ψ) + w_p
    3   v   true along-track speed (m/s)                          first-order GM (σ_v, τ_v)
    4   sf  INS speed scale factor (−)                            first-order GM (σ_sf, 2 h)
    5   b   INS speed bias (m/s)                 integrated GM: ḃ = d (+ a random walk for the
                                                 short tilt-leak errors of manoeuvres)
    6   d   INS speed-bias rate = along-track acceleration error (m/s²)   ḋ = −d/τ_d + w
    7   cb  receiver clock bias c·δt (m)           two-state clock, continuous model from Allan
    8   cd  receiver clock drift c·δṫ (m/s)        constants (ClockAllan, clock_process_noise_s2)
    9   ρ_N levelling error of the attitude filter about north (rad)   GM (σ_ρ, τ_ρ) per axis
    10  ρ_E levelling error about east (rad)
    11  h   heading error of the car direction ψ_in − ψ (rad)   ḣ = r + w (random walk w)
    12  r   heading error rate (rad/s, the attitude filter's gyro-z bias residual)  GM (σ_r, τ_r)
    13  δ   error of the calibrated barometric height (m)       random walk from σ_δ0

Why the levelling states (not in the thesis, which takes pitch as known): the attitude filter's
tilt error rotates both the specific force and the car direction, so the along-track
acceleration ``u·f_n + g·u_D`` is off by ``g·ε`` (≈ 0.17 m/s² per degree, 40 m after 20 s) and
the height rate by ``v·ε``, with ε the car-axis tilt error. Between its accelerometer
corrections the attitude filter propagates with the gyro, which keeps its attitude error fixed in
the navigation frame: ε is the projection ``ε = û_D − u_D = ρ_E·u_N − ρ_N·u_E`` of a levelling
error ρ that is slow in NED, while ε itself jumps at every turn (measured on the simulated urban
drive: 4° of roll error became 3° of pitch error in a 90° turn). Heights (barometer,
pseudoranges) and ZUPT/Dopplers observe ε; turns make both components observable. The INS uses
``a − d̂_fb − g·ε̂`` and the direction ``(u_D − ε̂)`` (horizontal part rescaled to unit norm), and
the Doppler projections use the corrected pitch.

Why the heading states: with an uncalibrated car magnetometer the attitude filter's heading is off
by tens of degrees and drifts (−30° → −8° over 15 min on urban-drive seed 23); taken as known it
rotates the propagated track and the Doppler projections. The heading error is initialised from
the first GNSS course (``course_rad``, SPP velocity while moving straight) and then estimated
from Dopplers (``∂(α v)/∂h = v·(e_N u_E − e_E u_N)``) when at least three are used, or two
without pseudoranges — with two and pseudoranges, the pair's (v, h, cd) trade-off is left to
the pseudorange positions and h is a consider parameter there (its σ enters the Doppler model
noise): measured on urban-drive, the pair's heading rows cut the Doppler-only drift (two
satellites, 20 seeds: 2.36 → 1.68 % of the distance) but worsen the pseudorange case (40.7 →
46.6 m). That consider σ is at least ``heading_consider_min_sigma_deg`` (3°, the attitude
filter's p95 heading RMS on urban-drive): the state's σ_h is optimistic (the heading aids below
have a slow error; on seed 12 σ_h was 0.9° while the car direction was 4–6° off for 300 s), and
the pair then read the heading error as a speed error (two satellites with pseudoranges, seeds
0–29: max horizontal 41.4 → 36.1 m mean, better on 25/30; the default case 19.0 → 18.7 m); from
pseudorange positions (cross-track ``δṗ = v·(u_E, −u_N)·h``); and from the attitude
filter's own (magnetometer-aided) car heading ``ψ_aid``: ``ψ_in − ψ_aid = h + n``
(:meth:`TightEkf.update_heading_aid`), one measurement per ``heading_aid_interval_s`` with σ
``heading_aid_sigma_deg``, since that heading's error (tilt, car iron, dashboard disturbances)
is correlated over tens of seconds. The INS direction and the Doppler projections use
``ψ_in − ĥ``. The input heading is integrated
from the gyro by the vehicle stage, so its error is a smooth drift (rate state ``r``, observed
at rest by zero angular-rate updates, :meth:`TightEkf.update_zaru`). Until
that initialisation (and with ``heading_state = False``) the heading is taken as known with the
model noise below.

Measurements:

- INS along-track speed (eq. 6.23): ``v_INS = (1 + sf)·v + b + n`` at ``ins_speed_rate_hz``;
- corrected pseudorange (eq. 6.24): ``ρ + c·δt_sat − I − T = |r_sat − r(p)| + cb + n`` (satellite
  position/clock from :mod:`estimators.gnss.orbit` at the transmit time ``t_tag − ρ/c``, Sagnac
  rotation over ``(ρ − cb)/c``, Klobuchar and Niell/Saastamoinen from
  :mod:`estimators.gnss.atmosphere`);
- satellite-corrected Doppler (eq. 6.25), in m/s: ``λ·f + e·v_sat − c·δṫ_sat = α·v − cd + n`` with
  ``α = e_NED·u = cos E cos θ cos(Az − ψ) + sin E sin θ`` (Doppler positive when approaching);
- optional barometric height on p_D: ``h0 − h_baro = p_D − δ + n``. The barometer is calibrated
  on the first minute of GNSS heights (:class:`BaroCalibration`), which leaves that minute's
  GNSS height error in it (σ ``baro_offset_sigma_m``; on urban-drive seeds 0, 1, 15 and 28 it
  made the baro-aided height worse than the unaided one), and the weather drifts the pressure:
  δ is a state, refined by the pseudoranges over the drive, a random walk of
  ``baro_offset_random_walk_m_rths`` (0.03 m/√s; the simulator's weather walk of 0.5 hPa/√h is
  0.07 m/√s, which let δ follow the slow errors of two satellites' pseudorange heights: p95
  vertical 3.27 → 3.54 m mean on seeds 0–19). Measured on urban-drive seeds 0–29, all
  satellites: p95 vertical 2.73 / 3.40 → 2.35 / 2.20 m mean (seeds 0–19 / 20–29), ≤ 5 m on
  27 → 30 of 30; horizontal unchanged.

Closed loop: after every update the speed bias is fed back into the INS speed integrator
(``v_INS −= b̂``, ``b̂ = 0``) and the bias rate into its acceleration (``a −= d̂``, ``d̂ = 0``) — both
exact for the linear model; ρ and h stay total states (like sf). ZUPT: ``v_AT = 0`` at the filter
steps the IMU rest detector flags (``zupt``). Position is propagated by the corrected INS speed
``(v_INS − b̂)/(1 + sf)`` along ``u`` at the IMU rate (eq. 6.8–6.10).

Geometry protection criterion (thesis §5.3.3, Fig. 6.16): the Doppler set is singular for
(v, cd) when the projections α are equal (two satellites symmetric about the heading). Dopplers are
used only when ``max α − min α ≥ geometry_min_alpha_difference`` (≥ 2 Dopplers); the decision is
returned per epoch (``geometry_ok``). With the criterion off they are always used.

Timing: GNSS measurements are processed at their true reception time ``t_tag − cb/c`` (receiver
time tag corrected by the filter's clock bias), obtained by splitting the IMU interval that contains
it. The IMU clock is not synchronised with GPS (offset ≤ 10 ms): the residual offset is treated as
a timing noise ``imu_sync_sigma_s`` (a uniform ±10 ms is 5.8 ms 1σ) that inflates the pseudorange
noise by ``σ_t·v`` and the Doppler noise by ``σ_t·|a|``.

Doppler delay: a receiver whose Doppler (and velocity) is the mean over its epoch, or the output
of a tracking loop, reports the velocity of L = ``doppler_delay_s`` before the time tag (half
the epoch for a mean). The Doppler rows then use the car direction ``u`` at ``t − L`` and the speed
``v − Δv``, ``Δv = ∫_{t−L}^{t} (a − d̂_fb − g·ε̂) dt`` from the along-track INS: at 2 m/s² a 0.5 s
delay is 1 m/s of Doppler speed error otherwise. (On urban-drive, whose receiver averages over its
1 s epoch, the full 0.5 s gives the best speed but half of it the best positions: the vehicle
stage passes ``doppler_delay_fraction`` × the estimated delay.)

Unmodelled heading errors: the Doppler noise carries the along-track model error
``v·cos E cos θ sin(Az − ψ)·σ_ψ`` and the position process noise a cross-track random walk of
density ``v·σ_ψ·√τ_ψ`` (``heading_tau_s``), with σ_ψ = ``heading_unknown_sigma_deg`` before the
heading state is initialised (``heading_sigma_deg`` with ``heading_state = False``) and
``heading_residual_sigma_deg`` after.

Divergence: GNSS rows are gated at ``innovation_gate_sigma``; when most rows of an epoch — or
most rows of one measurement type (≥ 3) — fail, the filter rather than the measurements is
wrong: P is inflated by the median NIS and the rows are used.

Compiled (numba, issue #12): the filter steps between GNSS/baro events (:func:`_advance_nb`:
INS segments, prediction, ZUPT/zero-rate/INS-speed updates, outputs), the GNSS rows of an epoch
(:func:`_gnss_rows_nb`, the scalar atmosphere models of :mod:`estimators.gnss._pvt_kernel`) and
the gated batch update (:func:`_batch_update_nb`); the event logic stays in Python. Same
arithmetic as the numpy forms up to rounding (tests/test_tight_ekf.py checks the rows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np

from estimators import _numba_cache
from estimators.earth import geodetic_to_ned, ned_to_geodetic
from estimators.gnss import _pvt_kernel
from estimators.gnss._pvt_kernel import klobuchar_m, tropo_site, tropo_slant
from estimators.gnss.geodesy import WGS84_A_M, WGS84_E2
from estimators.gnss.orbit import as_table, satellite_state, select_index_table, transmit_time
from estimators.gnss.raw_sim import ClockAllan, clock_process_noise_s2
from estimators.gnss.time import C_MPS, F_L1_HZ, OMEGA_E_RADPS

from .along_track import AlongTrackInputs, speed_gained_mps

_numba_cache.drop_stale(__file__, _pvt_kernel.__file__)  # the kernels call _pvt_kernel's

N_STATES = 14
(P_N, P_E, P_D, V_AT, SF, BIAS, BIAS_RATE, CLK_BIAS, CLK_DRIFT, TILT_N, TILT_E, HEAD,
 HEAD_RATE, BARO_OFFSET) = range(14)
STATE_NAMES = ("p_n_m", "p_e_m", "p_d_m", "v_at_mps", "speed_scale_factor", "speed_bias_mps",
               "speed_bias_rate_mps2", "clock_bias_m", "clock_drift_mps", "tilt_north_rad",
               "tilt_east_rad", "heading_error_rad", "heading_error_rate_radps",
               "baro_offset_m")
G_MPS2 = 9.80665
LAMBDA_L1_M = C_MPS / F_L1_HZ

OSCILLATORS = {"tcxo": ClockAllan(2e-19, 7e-21, 2e-20), "ocxo": ClockAllan(8e-20, 2e-21, 4e-23),
               "rubidium": ClockAllan(2e-20, 7e-24, 4e-29)}
"""Allan constants h0, h−1, h−2 (Brown & Hwang, THESIS_NOTES §5.2)."""

MEASUREMENT_SETS = ("doppler", "doppler+pseudorange")


@dataclass
class TightSettings:
    """Tuning of the 9-state EKF (SI units; σ are 1-sigma, GM σ steady state)."""

    oscillator: str = "tcxo"
    speed_sigma_mps: float = 15.0
    speed_tau_s: float = 600.0
    scale_factor_sigma: float = 0.01
    scale_factor_tau_s: float = 7200.0
    bias_rate_sigma_mps2: float = 0.03
    bias_rate_tau_s: float = 300.0
    bias_random_walk_mps_rths: float = 0.03  # short speed errors of manoeuvres (m/s/√s)
    position_noise_mps: float = 0.3  # lateral-motion / heading model error, horizontal
    vertical_noise_mps: float = 0.1
    ins_speed_sigma_mps: float = 0.15
    ins_speed_rate_hz: float = 10.0
    pseudorange_sigma_m: float = 3.0  # at cn0_ref_dbhz
    doppler_sigma_hz: float = 0.2  # at cn0_ref_dbhz
    cn0_ref_dbhz: float = 45.0
    heading_sigma_deg: float = 3.3  # thesis §4.3.5: vehicle filter heading std 3.3°
    heading_tau_s: float = 10.0  # correlation time of the attitude filter's heading error
    heading_state: bool = True  # estimate the heading error (states 10, 11) from GNSS
    heading_residual_sigma_deg: float = 1.0  # short-term heading noise left with the state
    heading_rate_sigma_dps: float = 0.05  # GM σ of the heading drift rate (gyro in-run bias)
    heading_rate_tau_s: float = 200.0
    gyro_noise_dps_rthz: float = 0.05  # gyro white noise density (zero-rate update at rest)
    heading_random_walk_dps_rths: float = 0.02  # heading error random walk (°/√s)
    heading_course_sigma_deg: float = 3.0  # heading error σ after the GNSS-course initialisation
    heading_unknown_sigma_deg: float = 30.0  # heading σ before it (uncalibrated car magnetometer)
    heading_init_speed_mps: float = 4.0  # minimum SPP speed for that initialisation
    tilt_sigma_deg: float = 2.0  # attitude filter levelling error per NED axis (GM σ)
    tilt_tau_s: float = 200.0  # its correlation time (gyro in-run bias, ErrorModel)
    imu_sync_sigma_s: float = 0.0058
    baro_sigma_m: float = 1.5
    baro_offset_sigma_m: float = 3.0  # σ of δ after the first-minute calibration (m; 0 and a
    # zero random walk: the calibration taken as exact)
    baro_offset_random_walk_m_rths: float = 0.03  # its drift (m/√s; module docstring)
    measurements: str = "doppler+pseudorange"
    geometry_criterion: bool = True
    geometry_min_alpha_difference: float = 0.2
    innovation_gate_sigma: float = 5.0
    max_rejected_in_row: int = 3  # GNSS epochs mostly gated in a row before P is inflated
    elevation_mask_deg: float = 5.0
    stationary_speed_mps: float = 0.3  # below: α·v ≈ 0, Dopplers observe the clock drift only
    zupt: bool = True  # zero-velocity update v_AT = 0 while the IMU says the car is at rest
    zupt_sigma_mps: float = 0.02
    iono_alpha: tuple | None = None
    iono_beta: tuple | None = None
    heading_aid_sigma_deg: float = 5.0  # attitude-filter heading as a measurement of h
    heading_aid_interval_s: float = 20.0  # one aid per interval (its error is correlated)
    heading_consider_min_sigma_deg: float = 3.0  # floor of σ_h where h is a consider parameter
    doppler_delay_s: float = 0.0  # the Dopplers' velocity is that of t_tag − this (module doc)

    def __post_init__(self):
        if self.measurements not in MEASUREMENT_SETS:
            raise ValueError(f"measurements must be one of {MEASUREMENT_SETS}")
        if self.oscillator not in OSCILLATORS:
            raise ValueError(f"oscillator must be one of {tuple(OSCILLATORS)}")


@dataclass
class GnssEpoch:
    """One receiver epoch with the satellite states at transmit time (ECEF of that instant).

    ``t_tag_s``: receiver time tag on the filter's time axis (s; the caller converts GPS tag to
    the IMU time base), ``tow_s``: GPS time of week of the tag (for the ionosphere)."""

    t_tag_s: float
    tow_s: float
    prn: np.ndarray
    pseudorange_m: np.ndarray
    doppler_hz: np.ndarray
    cn0_dbhz: np.ndarray
    sat_pos_ecef_m: np.ndarray
    sat_vel_ecef_mps: np.ndarray
    sat_clock_s: np.ndarray
    sat_clock_drift_sps: np.ndarray


def prepare_epochs(ephemerides, t_tag_s, week, tow_s, prn, pseudorange_m, doppler_hz,
                   cn0_dbhz) -> list[GnssEpoch]:
    """Satellite states for many epochs at once. ``prn`` etc. are lists (one array per epoch);
    satellites without a valid ephemeris are dropped."""
    ephs = list(ephemerides)
    n = len(prn)
    lens = np.array([len(p) for p in prn], int)
    if lens.sum() == 0 or not ephs:
        return [GnssEpoch(float(t_tag_s[k]), float(tow_s[k]), *([np.zeros(0)] * 4),
                          np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
                for k in range(n)]
    ep = np.repeat(np.arange(n), lens)
    prn_all = np.concatenate([np.asarray(p, int) for p in prn])
    pr_all = np.concatenate([np.asarray(p, float) for p in pseudorange_m])
    dop_all = np.concatenate([np.asarray(p, float) for p in doppler_hz])
    cn0_all = np.concatenate([np.asarray(p, float) for p in cn0_dbhz])
    wk = np.asarray(week, int)[ep]
    tw = np.asarray(tow_s, float)[ep]
    prns = np.arange(1, 33)
    sel_table = select_index_table(ephs, prns, np.asarray(week, int), np.asarray(tow_s, float))
    idx = np.full(prn_all.size, -1)
    okp = (prn_all >= 1) & (prn_all <= 32)
    idx[okp] = sel_table[ep[okp], prn_all[okp] - 1]
    ok = (idx >= 0) & np.isfinite(pr_all)
    table = as_table(ephs).take(idx[ok])
    _, tx = transmit_time(table, wk[ok], tw[ok], pr_all[ok])
    st = satellite_state(table, wk[ok], tx)
    pos = np.full((prn_all.size, 3), np.nan)
    vel = np.full((prn_all.size, 3), np.nan)
    clk = np.full(prn_all.size, np.nan)
    drf = np.full(prn_all.size, np.nan)
    pos[ok], vel[ok], clk[ok], drf[ok] = st.pos_ecef_m, st.vel_ecef_mps, st.clock_bias_s, \
        st.clock_drift_sps
    starts = np.concatenate([[0], np.cumsum(lens)])
    out = []
    for k in range(n):
        s = slice(starts[k], starts[k + 1])
        m = ok[s]
        out.append(GnssEpoch(float(t_tag_s[k]), float(tow_s[k]), prn_all[s][m], pr_all[s][m],
                             dop_all[s][m], cn0_all[s][m], pos[s][m], vel[s][m], clk[s][m],
                             drf[s][m]))
    return out


def select_satellites(prn_per_epoch, mode="all", cn0_per_epoch=None) -> list[np.ndarray]:
    """PRNs given to the filter per epoch.

    ``"all"``: every tracked satellite; ``"two_latest"``: the two most recently acquired (start of
    their current continuous tracking run; ties to the higher PRN), as the thesis fed its filter;
    an integer N: the N strongest by C/N0 (needs ``cn0_per_epoch``)."""
    if mode == "all":
        return [np.asarray(p, int) for p in prn_per_epoch]
    if mode == "two_latest":
        acquired: dict[int, int] = {}
        out = []
        for k, prns in enumerate(prn_per_epoch):
            prns = [int(p) for p in prns]
            acquired = {p: acquired.get(p, k) for p in prns}
            order = sorted(prns, key=lambda p: (acquired[p], p), reverse=True)
            out.append(np.array(sorted(order[:2]), int))
        return out
    n = int(mode)
    out = []
    for k, prns in enumerate(prn_per_epoch):
        prns = np.asarray(prns, int)
        cn0 = np.asarray(cn0_per_epoch[k], float) if cn0_per_epoch is not None else -prns
        out.append(np.sort(prns[np.argsort(-cn0, kind="stable")[:n]]))
    return out


def geometry_ok(alpha, min_difference: float) -> bool:
    """Geometry protection criterion on the Doppler set: ``max α − min α ≥ min_difference``
    (singular for (v, cd) when the projections coincide, thesis §5.3.3)."""
    a = np.asarray(alpha, float)
    if a.size < 2:
        return False
    return float(a.max() - a.min()) >= min_difference


@dataclass
class TightInit:
    """Initial state: position (lat, lon rad, h m), speed (m/s), clock bias (m) and drift (m/s),
    and their σ (m, m/s, m, m/s)."""

    lat_rad: float
    lon_rad: float
    height_m: float
    speed_mps: float = 0.0
    clock_bias_m: float = 0.0
    clock_drift_mps: float = 0.0
    sigma_pos_m: float = 10.0
    sigma_speed_mps: float = 0.5
    sigma_clock_bias_m: float = 10.0
    sigma_clock_drift_mps: float = 1.0


@numba.njit(cache=True)
def _segment(t, a, u, k, t_from, t_to, v_ins, d_fb, sf, rho_n, rho_e, head, dp, um):
    """Integrate the closed-loop INS speed and the position increment from ``t_from`` (within
    sample interval ending at index k) to ``t_to``; sample k's acceleration and direction hold
    over (t[k−1], t[k]]. The direction's down component is corrected by the car-axis tilt error
    ``ε = ρ_E·u_N − ρ_N·u_E`` of the attitude filter's levelling error ρ (``u_D − ε``,
    horizontal part rescaled to unit norm), its heading by the heading error (``ψ − head``), and
    the acceleration by ``d_fb + g·ε``. Returns (v_ins, next k); the position increment is
    summed in dp, the mean corrected direction in ``um[0]`` and the mean input direction in
    ``um[1]``."""
    ch, sh = math.cos(head), math.sin(head)
    tt = t_from
    uc = np.zeros(3)
    um[:, :] = 0.0
    total = 0.0
    while k < t.size and tt < t_to:
        t_end = min(t[k], t_to)
        dt = t_end - tt
        if dt > 0.0:
            eps = rho_e * u[k, 0] - rho_n * u[k, 1]
            ud = min(max(u[k, 2] - eps, -1.0), 1.0)
            uh = math.hypot(u[k, 0], u[k, 1])
            sc = math.sqrt(1.0 - ud * ud) / uh if uh > 1e-9 else 0.0
            uc[0] = (u[k, 0] * ch + u[k, 1] * sh) * sc
            uc[1] = (u[k, 1] * ch - u[k, 0] * sh) * sc
            uc[2] = ud
            v1 = v_ins + (a[k] - d_fb - G_MPS2 * eps) * dt
            vm = 0.5 * (v_ins + v1) / (1.0 + sf)
            for i in range(3):
                dp[i] += vm * uc[i] * dt
                um[0, i] += uc[i] * dt
                um[1, i] += u[k, i] * dt
            total += dt
            v_ins = v1
        tt = t_end
        if t_end >= t[k]:
            k += 1
    if total > 0.0:
        for i in range(3):
            um[0, i] /= total
            um[1, i] /= total
    return v_ins, k


@numba.njit(cache=True)
def _predict_nb(x, P, dt, u, ui, prm):
    """Covariance/mean prediction over ``dt`` (see TightEkf.predict_covariance) with the mean
    corrected direction ``u`` and input direction ``ui``; ``prm`` from TightEkf._prm. In
    place."""
    n = N_STATES
    phi = np.eye(n)
    q = np.zeros((n, n))
    av = math.exp(-dt / prm[1])
    for i in range(3):
        phi[i, 3] = u[i] * dt
    phi[3, 3] = av
    asf = math.exp(-dt / prm[3])
    phi[4, 4] = asf
    ad = math.exp(-dt / prm[5])
    phi[5, 6] = prm[5] * (1.0 - ad)
    phi[6, 6] = ad
    phi[7, 8] = dt
    # levelling error ρ (GM per axis): car-axis tilt error ε = ρ_E u_N − ρ_N u_E leaks
    # δṗ_D = −v·ε and ḃ = g·ε
    at = math.exp(-dt / prm[17])
    ft = prm[17] * (1.0 - at)
    phi[TILT_N, TILT_N] = at
    phi[TILT_E, TILT_E] = at
    phi[2, TILT_N] = x[3] * ui[1] * ft
    phi[2, TILT_E] = -x[3] * ui[0] * ft
    phi[5, TILT_N] = -G_MPS2 * ui[1] * ft
    phi[5, TILT_E] = G_MPS2 * ui[0] * ft
    # heading error h (ψ_true = ψ_in − h): δṗ_h = v·(u_E, −u_N)·h; ḣ = r (GM rate) + white
    ah = math.exp(-dt / prm[19])
    phi[HEAD, HEAD_RATE] = prm[19] * (1.0 - ah)
    phi[HEAD_RATE, HEAD_RATE] = ah
    if prm[21] > 0.0:
        phi[0, HEAD] = x[3] * u[1] * dt
        phi[1, HEAD] = -x[3] * u[0] * dt
        phi[0, HEAD_RATE] = 0.5 * x[3] * u[1] * dt * phi[HEAD, HEAD_RATE]
        phi[1, HEAD_RATE] = -0.5 * x[3] * u[0] * dt * phi[HEAD, HEAD_RATE]
    qv = prm[0] ** 2 * (1.0 - av * av)
    q[3, 3] = qv
    for i in range(3):
        q[i, 3] = q[3, i] = u[i] * qv * dt / 2.0
        for j in range(3):
            q[i, j] = u[i] * u[j] * qv * dt * dt / 3.0
    ln = math.hypot(u[0], u[1])
    if ln > 1e-6:
        l0, l1 = -u[1] / ln, u[0] / ln
        qlat = (x[3] * prm[9]) ** 2 * prm[10] * dt
        q[0, 0] += l0 * l0 * qlat
        q[0, 1] += l0 * l1 * qlat
        q[1, 0] += l0 * l1 * qlat
        q[1, 1] += l1 * l1 * qlat
    q[0, 0] += prm[7] ** 2 * dt
    q[1, 1] += prm[7] ** 2 * dt
    q[2, 2] += prm[8] ** 2 * dt
    q[4, 4] = prm[2] ** 2 * (1.0 - asf * asf)
    qd = prm[4] ** 2 * (1.0 - ad * ad)
    q[6, 6] = qd
    q[5, 5] = qd * dt * dt / 3.0 + prm[6] ** 2 * dt
    q[5, 6] = q[6, 5] = qd * dt / 2.0
    q[7, 7] = prm[11] * dt + prm[12] * dt * dt + prm[13] * dt ** 3
    q[7, 8] = q[8, 7] = prm[14] * dt * dt
    q[8, 8] = prm[15] * dt
    q[TILT_N, TILT_N] = q[TILT_E, TILT_E] = prm[16] ** 2 * (1.0 - at * at)
    qh = prm[18] ** 2 * (1.0 - ah * ah)
    q[HEAD_RATE, HEAD_RATE] = qh
    q[HEAD, HEAD] = qh * dt * dt / 3.0 + prm[20] ** 2 * dt
    q[HEAD, HEAD_RATE] = q[HEAD_RATE, HEAD] = qh * dt / 2.0
    x[3] *= av
    x[4] *= asf
    x[7] += x[8] * dt
    x[TILT_N] *= at
    x[TILT_E] *= at
    x[HEAD] += x[HEAD_RATE] * phi[HEAD, HEAD_RATE]
    x[HEAD_RATE] *= ah
    q[BARO_OFFSET, BARO_OFFSET] = prm[22] ** 2 * dt
    P[:, :] = phi @ P @ phi.T + q


@numba.njit(cache=True)
def _scalar_update_nb(x, P, H, nu, r):
    """Scalar Kalman update (Joseph form), in place."""
    ph = P @ H
    sv = H @ ph + r
    k = ph / sv
    for i in range(x.size):
        x[i] += k[i] * nu
    ikh = np.eye(x.size) - np.outer(k, H)
    P[:, :] = ikh @ P @ ikh.T + np.outer(k, k) * r


@numba.njit(cache=True)
def _batch_update_nb(x, P, z, h, H, R, groups, gate, gnss, gate_sigma, rejected_in_row,
                     max_rejected, used):
    """Gated batch update of :meth:`TightEkf._update` (Joseph form), in place on ``x``, ``P``
    and the ``used`` mask. ``groups`` (rows,) int ≥ 0 or all −1. Returns (rows gated,
    divergences detected, rejected_in_row)."""
    m = z.size
    n = x.size
    nu = z - h
    PHt = P @ H.T
    s_diag = np.empty(m)
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += H[i, j] * PHt[j, i]
        s_diag[i] = acc + R[i]
    used[:] = True
    n_gated = 0
    n_div = 0
    if gate:
        n_used = 0
        for i in range(m):
            used[i] = abs(nu[i]) <= gate_sigma * math.sqrt(s_diag[i])
            n_used += used[i]
        rejected = n_used < 0.5 * m
        if gnss:
            rejected_in_row = rejected_in_row + 1 if rejected else 0
        if rejected and (m >= 3 or rejected_in_row >= max_rejected):
            used[:] = True
            f = math.sqrt(float(np.median(nu**2 / s_diag)))
            P[0:7, :] *= f
            P[:, 0:7] *= f
            PHt = P @ H.T
            n_div += 1
            rejected_in_row = 0
        elif groups[0] >= 0:
            for g in np.unique(groups):
                msk = groups == g
                n_g = msk.sum()
                if n_g >= 3 and used[msk].sum() < 0.5 * n_g:
                    used[msk] = True
                    f = math.sqrt(float(np.median(nu[msk] ** 2 / s_diag[msk])))
                    P[0:9, :] *= f
                    P[:, 0:9] *= f
                    PHt = P @ H.T
                    for i in range(m):
                        acc = 0.0
                        for j in range(n):
                            acc += H[i, j] * PHt[j, i]
                        s_diag[i] = acc + R[i]
                    n_div += 1
        for i in range(m):
            n_gated += not used[i]
    if not used.any():
        return n_gated, n_div, rejected_in_row
    idx = np.flatnonzero(used)
    Hu = np.ascontiguousarray(H[idx])
    Ru = R[idx]
    nuu = nu[idx]
    PHu = np.ascontiguousarray(PHt[:, idx])
    S = Hu @ PHu + np.diag(Ru)
    K = np.linalg.solve(S, np.ascontiguousarray(PHu.T)).T.copy()
    x += K @ nuu
    ikh = np.eye(n) - K @ Hu
    P[:, :] = ikh @ P @ ikh.T + K @ np.diag(Ru) @ K.T
    return n_gated, n_div, rejected_in_row


@numba.njit(cache=True)
def _gnss_rows_nb(x, P, origin, pr, sp, sv, dop, cn0, sclk, sdrift, tow, pitch, heading,
                  use_pr, iono, alpha_k, beta_k, u_in, accel_now, heading_ready, heading_sigma,
                  gp, z, h, H, R, kinds, info, dv):
    """Pseudorange/Doppler rows of :meth:`TightEkf.update_gnss` for the selected satellites
    (arrays of the epoch's selection): Sagnac-rotated geometry at the filter position, Klobuchar
    (``iono``) and Saastamoinen/Niell troposphere (:mod:`estimators.gnss._pvt_kernel`, the scalar
    forms of :mod:`estimators.gnss.atmosphere`). ``gp``: elevation mask (rad), pseudorange σ (m),
    Doppler σ (Hz), C/N0 reference, IMU sync σ (s), stationary speed, min α difference,
    geometry criterion (0/1). Fills z, h, H, R, kinds (rows) and ``info`` = (n_selected,
    geometry_ok, alpha_spread); ``pitch``/``heading`` the car direction the Dopplers see, ``dv``
    the INS speed gained since then (module doc: Doppler delay); returns the number of rows."""
    lat, lon, hgt = _ned_to_geodetic1(x[0], x[1], x[2], origin[0], origin[1], origin[2])
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    nrad = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl**2)
    ux = (nrad + hgt) * cl * co
    uy = (nrad + hgt) * cl * so
    uz = (nrad * (1.0 - WGS84_E2) + hgt) * sl
    rot = np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-(cl * co), -(cl * so), -sl]])
    cb = x[CLK_BIAS]
    ns = pr.size
    e = np.empty((ns, 3))
    e_ned = np.empty((ns, 3))
    rng = np.empty(ns)
    el = np.empty(ns)
    az = np.empty(ns)
    erv = np.empty(ns)
    vis = np.empty(ns, np.bool_)
    n_vis = 0
    for i in range(ns):
        ang = OMEGA_E_RADPS * ((pr[i] - cb) / C_MPS)
        ca, sa = math.cos(ang), math.sin(ang)
        px = ca * sp[i, 0] + sa * sp[i, 1] - ux
        py = -sa * sp[i, 0] + ca * sp[i, 1] - uy
        pz = sp[i, 2] - uz
        vx = ca * sv[i, 0] + sa * sv[i, 1]
        vy = -sa * sv[i, 0] + ca * sv[i, 1]
        vz = sv[i, 2]
        rng[i] = math.sqrt(px * px + py * py + pz * pz)
        e[i, 0], e[i, 1], e[i, 2] = px / rng[i], py / rng[i], pz / rng[i]
        erv[i] = e[i, 0] * vx + e[i, 1] * vy + e[i, 2] * vz
    for i in range(ns):
        for j in range(3):
            e_ned[i, j] = e[i, 0] * rot[j, 0] + e[i, 1] * rot[j, 1] + e[i, 2] * rot[j, 2]
        el[i] = math.asin(min(max(-e_ned[i, 2], -1.0), 1.0))
        az[i] = math.atan2(e_ned[i, 1], e_ned[i, 0])
        vis[i] = el[i] >= gp[0]
        n_vis += vis[i]
    info[0] = n_vis
    info[1] = 0.0
    info[2] = np.nan
    if n_vis == 0:
        return 0
    cth, sth = math.cos(pitch), math.sin(pitch)
    u0, u1, u2 = cth * math.cos(heading), cth * math.sin(heading), -sth
    v = x[V_AT] - dv
    nr = 0
    if use_pr:
        coef = np.empty(6)
        t_ok, zhd, zwd = tropo_site(lat, hgt, 0.5, coef)
        for i in range(ns):
            if not vis[i]:
                continue
            tropo = tropo_slant(max(el[i], 0.01), hgt, zhd, zwd, coef) if t_ok else 0.0
            ion = (klobuchar_m(lat, lon, el[i], az[i] % (2 * np.pi), tow, alpha_k, beta_k,
                               F_L1_HZ) if iono else 0.0)
            sc = 10.0 ** ((gp[3] - cn0[i]) / 20.0) if np.isfinite(cn0[i]) else 1.0
            sig = gp[1] * sc
            H[nr, :] = 0.0
            H[nr, 0:3] = -e_ned[i]
            H[nr, CLK_BIAS] = 1.0
            z[nr] = pr[i] + C_MPS * sclk[i] - ion - tropo
            h[nr] = rng[i] + cb
            R[nr] = sig**2 + (gp[4] * v) ** 2
            kinds[nr] = 0
            nr += 1
    n_dop = 0
    amin, amax = np.inf, -np.inf
    alpha = np.empty(ns)
    for i in range(ns):
        alpha[i] = e_ned[i, 0] * u0 + e_ned[i, 1] * u1 + e_ned[i, 2] * u2
        if np.isfinite(dop[i]) and vis[i]:
            n_dop += 1
            amin = min(amin, alpha[i])
            amax = max(amax, alpha[i])
    if n_dop == 0:
        return nr
    moving = abs(v) >= gp[5]
    spread = amax - amin if n_dop >= 2 else 0.0
    info[2] = spread
    ok_geom = (not moving) or (n_dop >= 2 and spread >= gp[6])
    info[1] = 1.0 if ok_geom else 0.0
    if not (ok_geom or gp[7] == 0.0):
        return nr
    head_upd = heading_ready and (n_dop >= 3 or (n_dop >= 2 and not use_pr))
    sig_head = (math.hypot(heading_sigma, max(math.sqrt(P[HEAD, HEAD]), gp[8]))
                if heading_ready and not head_upd else heading_sigma)
    for i in range(ns):
        if not (np.isfinite(dop[i]) and vis[i]):
            continue
        sc = 10.0 ** ((gp[3] - cn0[i]) / 20.0) if np.isfinite(cn0[i]) else 1.0
        sig_hz = gp[2] * sc
        dalpha = math.cos(el[i]) * cth * abs(math.sin(az[i] - heading))
        model = v * dalpha * sig_head
        H[nr, :] = 0.0
        H[nr, V_AT] = alpha[i]
        H[nr, CLK_DRIFT] = -1.0
        H[nr, TILT_N] = e_ned[i, 2] * v * u_in[1]
        H[nr, TILT_E] = -e_ned[i, 2] * v * u_in[0]
        if head_upd:
            H[nr, HEAD] = v * (e_ned[i, 0] * u1 - e_ned[i, 1] * u0)
        z[nr] = LAMBDA_L1_M * dop[i] + erv[i] - C_MPS * sdrift[i]
        h[nr] = alpha[i] * v - x[CLK_DRIFT]
        R[nr] = (LAMBDA_L1_M * sig_hz) ** 2 + model**2 + (gp[4] * accel_now * alpha[i]) ** 2
        kinds[nr] = 1
        nr += 1
    return nr


@numba.njit(cache=True)
def _radii(lat):
    """(R_M, R_N) m, scalar :func:`estimators.earth.radii_of_curvature_m`."""
    w = math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


@numba.njit(cache=True)
def _ned_to_geodetic1(n_m, e_m, d_m, lat0, lon0, h0):
    """Scalar :func:`estimators.earth.ned_to_geodetic` (rad, rad, m), same iteration."""
    h = h0 - d_m
    lat = lat0 + n_m / (_radii(lat0)[0] + h)
    r_m, r_n = _radii(0.5 * (lat0 + lat))
    lat = lat0 + n_m / (r_m + h)
    r_m, r_n = _radii(0.5 * (lat0 + lat))
    lat = lat0 + n_m / (r_m + h)
    lon = lon0 + e_m / ((r_n + h) * math.cos(0.5 * (lat0 + lat)))
    return lat, lon, h


@numba.njit(cache=True)
def _feedback_nb(x, st):
    """:meth:`TightEkf._feedback` on the packed scalars ``st`` (see :func:`_advance_nb`)."""
    st[0] -= x[BIAS]
    st[2] += x[BIAS]
    x[BIAS] = 0.0
    st[1] += x[BIAS_RATE]
    x[BIAS_RATE] = 0.0


@numba.njit(cache=True)
def _advance_nb(t, a, u, rest, t_start, t_end, step, n_out, ep_t, baro_t, x, P, prm, sig_r,
                st, ist, u_in, dp, um, out_t, out_x, out_sig, out_vins, out_acc, out_tilt):
    """Filter steps of :func:`run_tight_ekf` from step ``ist[0]``: INS segments and covariance
    prediction up to the next event, then the ZUPT/zero-rate/INS-speed updates and the outputs
    of each step. Returns 1 (GNSS epoch ``ist[2]``) or 2 (baro sample ``ist[3]``) at an event
    inside a step — the caller processes it and calls again, which resumes that step — and 0 at
    the end. Packed state: ``st`` = (v_ins, accel feedback, speed correction, accel_now, tt,
    t_prev, has psi_prev, psi_prev, heading_ready), ``ist`` = (j, k, ie, ib); ``sig_r`` = (INS
    speed σ² m²/s², ZUPT σ² m²/s², gyro noise density rad²/s)."""
    n = t.size
    hrow = np.zeros(N_STATES)
    j, k, ie, ib = ist[0], ist[1], ist[2], ist[3]
    kk = ep_t.size
    while j < n_out:
        t_next = t_start + (j + 1) * step if j + 1 < n_out else t_end
        while True:
            tt = st[4]
            t_gnss = (ep_t[ie] - x[CLK_BIAS] / C_MPS) if ie < kk else np.inf
            t_baro = baro_t[ib] if ib < baro_t.size else np.inf
            t_ev = min(t_gnss, t_baro, t_next)
            dp[:] = 0.0
            v_ins, k_new = _segment(t, a, u, k, tt, t_ev, st[0], st[1], x[SF], x[TILT_N],
                                    x[TILT_E], x[HEAD], dp, um)
            ki = min(k, n - 1)
            u_in[:] = u[ki]
            st[3] = a[ki] - (st[1] + G_MPS2 * (x[TILT_E] * u_in[0] - x[TILT_N] * u_in[1]))
            st[0] = v_ins
            x[0] += dp[0]
            x[1] += dp[1]
            x[2] += dp[2]
            if t_ev - tt > 0.0:
                _predict_nb(x, P, t_ev - tt, um[0], um[1], prm)
            k = k_new
            st[4] = t_ev
            if t_ev == t_next:
                break
            ist[0], ist[1], ist[2], ist[3] = j, k, ie, ib
            return 1 if t_ev == t_gnss else 2
        tt = st[4]
        kr = min(max(k - 1, 0), n - 1)
        psi_now = math.atan2(u[kr, 1], u[kr, 0])
        if rest[kr]:
            hrow[:] = 0.0
            hrow[V_AT] = 1.0
            _scalar_update_nb(x, P, hrow, -x[V_AT], sig_r[1])
            _feedback_nb(x, st)
            if st[6] > 0.0:
                dpsi = (psi_now - st[7] + math.pi) % (2.0 * math.pi) - math.pi
                dt = tt - st[5]
                if st[8] > 0.0 and dt > 0.0:
                    hrow[:] = 0.0
                    hrow[HEAD_RATE] = 1.0
                    _scalar_update_nb(x, P, hrow, dpsi / dt - x[HEAD_RATE], sig_r[2] / dt)
                    _feedback_nb(x, st)
        st[7], st[5], st[6] = psi_now, tt, 1.0
        hrow[:] = 0.0
        hrow[V_AT], hrow[SF], hrow[BIAS] = 1.0 + x[SF], x[V_AT], 1.0
        _scalar_update_nb(x, P, hrow, st[0] - ((1.0 + x[SF]) * x[V_AT] + x[BIAS]), sig_r[0])
        _feedback_nb(x, st)
        out_t[j] = tt
        out_x[j] = x
        for i in range(N_STATES):
            out_sig[j, i] = math.sqrt(max(P[i, i], 0.0))
        out_vins[j] = st[0]
        tilt = x[TILT_E] * u_in[0] - x[TILT_N] * u_in[1]
        out_acc[j] = st[1] + G_MPS2 * tilt
        out_tilt[j] = tilt
        j += 1
    ist[0], ist[1], ist[2], ist[3] = j, k, ie, ib
    return 0


class TightEkf:
    """Streaming 9-state EKF (module docstring). Time axis: the IMU's (s)."""

    def __init__(self, settings: TightSettings, origin_lla: tuple[float, float, float],
                 init: TightInit):
        s = self.settings = settings
        self.origin = (float(origin_lla[0]), float(origin_lla[1]), float(origin_lla[2]))
        self.allan = OSCILLATORS[s.oscillator]
        p0 = geodetic_to_ned(init.lat_rad, init.lon_rad, init.height_m, *self.origin)
        self.x = np.zeros(N_STATES)
        self.x[0:3] = p0
        self.x[V_AT] = init.speed_mps
        self.x[CLK_BIAS] = init.clock_bias_m
        self.x[CLK_DRIFT] = init.clock_drift_mps
        self.P = np.diag([init.sigma_pos_m**2] * 3 + [init.sigma_speed_mps**2,
                                                      s.scale_factor_sigma**2, 0.5**2,
                                                      s.bias_rate_sigma_mps2**2,
                                                      init.sigma_clock_bias_m**2,
                                                      init.sigma_clock_drift_mps**2,
                                                      math.radians(s.tilt_sigma_deg)**2,
                                                      math.radians(s.tilt_sigma_deg)**2,
                                                      math.radians(30.0)**2,
                                                      math.radians(s.heading_rate_sigma_dps)**2,
                                                      s.baro_offset_sigma_m**2])
        self.v_ins = init.speed_mps  # closed-loop INS speed integrator (m/s)
        self.accel_feedback_mps2 = 0.0  # accumulated bias-rate feedback
        self.speed_correction_mps = 0.0  # accumulated speed-bias feedback (for logging)
        self.accel_now = 0.0
        self.u_in = np.array([1.0, 0.0, 0.0])  # current input car direction (NED)
        self.gated = 0
        self.divergences = 0
        self.rejected_in_row = 0
        # the shared continuous clock model is a polynomial in dt: q11 = c1 dt + c2 dt² + c3 dt³,
        # q12 = d2 dt², q22 = e1 dt — coefficients read off clock_process_noise_s2 once
        q1, q2, q3 = (clock_process_noise_s2(d, self.allan) * C_MPS**2 for d in (1.0, 2.0, 3.0))
        c = np.linalg.solve(np.array([[1.0, 1, 1], [2, 4, 8], [3, 9, 27]]),
                            [q1[0, 0], q2[0, 0], q3[0, 0]])
        self._prm = np.array([s.speed_sigma_mps, s.speed_tau_s, s.scale_factor_sigma,
                              s.scale_factor_tau_s, s.bias_rate_sigma_mps2, s.bias_rate_tau_s,
                              s.bias_random_walk_mps_rths, s.position_noise_mps,
                              s.vertical_noise_mps, math.radians(s.heading_sigma_deg),
                              s.heading_tau_s, c[0], c[1], c[2], q1[0, 1], q1[1, 1],
                              math.radians(s.tilt_sigma_deg), s.tilt_tau_s,
                              math.radians(s.heading_rate_sigma_dps), s.heading_rate_tau_s,
                              math.radians(s.heading_random_walk_dps_rths), 0.0,
                              s.baro_offset_random_walk_m_rths])
        self.heading_ready = False  # heading-error state initialised from the GNSS course
        # unmodelled heading error: unknown (heading_unknown_sigma_deg) until the heading state
        # is initialised from a GNSS course, when the state is on
        self.heading_sigma_rad = math.radians(s.heading_unknown_sigma_deg if s.heading_state
                                              else s.heading_sigma_deg)
        self._prm[9] = self.heading_sigma_rad
        self._origin_arr = np.array(self.origin)
        self._iono_alpha = np.asarray(s.iono_alpha if s.iono_alpha is not None else [0.0] * 4,
                                      float)
        self._iono_beta = np.asarray(s.iono_beta if s.iono_beta is not None else [0.0] * 4,
                                     float)
        self._gnss_prm = np.array([math.radians(s.elevation_mask_deg), s.pseudorange_sigma_m,
                                   s.doppler_sigma_hz, s.cn0_ref_dbhz, s.imu_sync_sigma_s,
                                   s.stationary_speed_mps, s.geometry_min_alpha_difference,
                                   float(s.geometry_criterion),
                                   math.radians(s.heading_consider_min_sigma_deg)])

    # ---------------------------------------------------------------------------- predict
    def predict_covariance(self, dt: float, u_mean, u_in_mean=None) -> None:
        """Propagate over ``dt`` s with the mean corrected car direction ``u_mean`` and mean
        input direction ``u_in_mean`` (NED; default ``u_mean``): Φ from the models of the module
        docstring (GM, integrated GM, clock), Q their exact discrete covariances (clock:
        :func:`estimators.gnss.raw_sim.clock_process_noise_s2`)."""
        if dt <= 0.0:
            return
        um = np.asarray(u_mean, float)
        ui = um if u_in_mean is None else np.asarray(u_in_mean, float)
        _predict_nb(self.x, self.P, float(dt), um, ui, self._prm)

    def tilt_along(self, u_in) -> float:
        """Car-axis tilt error ``ε = ρ_E·u_N − ρ_N·u_E`` (rad) for the input direction."""
        return float(self.x[TILT_E] * u_in[0] - self.x[TILT_N] * u_in[1])

    # ---------------------------------------------------------------------------- updates
    def _update(self, z, h, H, R, gate=True, gnss=False, groups=None) -> np.ndarray:
        """Batch update; rows failing the innovation gate are dropped. Returns the used mask.
        ``gnss``: a GNSS epoch (counts towards ``max_rejected_in_row``); ``groups`` (rows,) the
        measurement type of each row (pseudorange/Doppler): the divergence test below also runs
        per type, so that a filter whose position has diverged while its speed agrees with the
        Dopplers is recognised (all pseudoranges gated, Dopplers accepted)."""
        z = np.atleast_1d(np.asarray(z, float))
        h = np.atleast_1d(np.asarray(h, float))
        H = np.ascontiguousarray(np.atleast_2d(np.asarray(H, float)))
        R = np.atleast_1d(np.asarray(R, float))
        g = (np.full(z.size, -1, np.int64) if groups is None
             else np.asarray(groups, np.int64))
        used = np.empty(z.size, np.bool_)
        n_gated, n_div, self.rejected_in_row = _batch_update_nb(
            self.x, self.P, z, h, H, R, g, gate, gnss, self.settings.innovation_gate_sigma,
            self.rejected_in_row, self.settings.max_rejected_in_row, used)
        self.gated += n_gated
        self.divergences += n_div
        if used.any():
            self._feedback()
        return used

    @property
    def accel_correction_mps2(self) -> float:
        """Total along-track acceleration correction: bias-rate feedback + g·tilt."""
        return self.accel_feedback_mps2 + G_MPS2 * self.tilt_along(self.u_in)

    def _feedback(self) -> None:
        """Closed loop: speed bias into the INS speed, bias rate into its acceleration."""
        self.v_ins -= self.x[BIAS]
        self.speed_correction_mps += self.x[BIAS]
        self.x[BIAS] = 0.0
        self.accel_feedback_mps2 += self.x[BIAS_RATE]
        self.x[BIAS_RATE] = 0.0

    def init_heading(self, heading_in_rad: float, course_rad: float,
                     sigma_deg: float | None = None) -> None:
        """Initialise the heading-error state from a GNSS course (SPP velocity while moving):
        ``h = ψ_in − course``, σ ``sigma_deg`` (default ``heading_course_sigma_deg``; the
        attitude filter's heading may stand in for the course, with its own σ); from then on h
        is estimated (Dopplers, pseudorange positions, heading aids) and only the residual
        heading noise is modelled."""
        s = self.settings
        sigma_deg = s.heading_course_sigma_deg if sigma_deg is None else sigma_deg
        self.x[HEAD] = (heading_in_rad - course_rad + math.pi) % (2.0 * math.pi) - math.pi
        self.x[HEAD_RATE] = 0.0
        self.P[HEAD, :] = 0.0
        self.P[:, HEAD] = 0.0
        self.P[HEAD_RATE, :] = 0.0
        self.P[:, HEAD_RATE] = 0.0
        self.P[HEAD, HEAD] = math.radians(sigma_deg) ** 2
        self.P[HEAD_RATE, HEAD_RATE] = math.radians(s.heading_rate_sigma_dps) ** 2
        self.heading_ready = True
        self.heading_sigma_rad = math.radians(s.heading_residual_sigma_deg)
        self._prm[9] = self.heading_sigma_rad
        self._prm[21] = 1.0

    def update_heading_aid(self, heading_in_rad: float, heading_aid_rad: float,
                           sigma_deg: float | None = None) -> bool:
        """A car heading (the attitude filter's, magnetometer-aided; or a GNSS course) as a
        measurement of the heading error: ``ψ_in − ψ_aid = h + n``, σ ``sigma_deg`` (default
        ``heading_aid_sigma_deg``), gated."""
        if not self.heading_ready:
            return False
        sigma_deg = self.settings.heading_aid_sigma_deg if sigma_deg is None else sigma_deg
        H = np.zeros(N_STATES)
        H[HEAD] = 1.0
        z = self.x[HEAD] + ((heading_in_rad - heading_aid_rad - self.x[HEAD] + math.pi)
                            % (2.0 * math.pi) - math.pi)
        used = self._update(z, self.x[HEAD], H, math.radians(sigma_deg) ** 2)
        return bool(used.any())

    def update_zaru(self, heading_rate_in_radps: float, dt: float) -> None:
        """Zero angular-rate update at rest: the input heading's rate over ``dt`` is the heading
        error rate, ``ψ̇_in = r`` (the car does not turn), σ = gyro noise density / √dt."""
        if not self.heading_ready or dt <= 0.0:
            return
        H = np.zeros(N_STATES)
        H[HEAD_RATE] = 1.0
        r = math.radians(self.settings.gyro_noise_dps_rthz) ** 2 / dt
        _scalar_update_nb(self.x, self.P, H, heading_rate_in_radps - self.x[HEAD_RATE], r)
        self._feedback()

    def update_ins_speed(self) -> None:
        x = self.x
        H = np.zeros(N_STATES)
        H[V_AT], H[SF], H[BIAS] = 1.0 + x[SF], x[V_AT], 1.0
        h = (1.0 + x[SF]) * x[V_AT] + x[BIAS]
        _scalar_update_nb(self.x, self.P, H, self.v_ins - h, self.settings.ins_speed_sigma_mps**2)
        self._feedback()

    def update_zupt(self) -> None:
        """Zero-velocity update ``v_AT = 0`` (car at rest, detected from the IMU)."""
        H = np.zeros(N_STATES)
        H[V_AT] = 1.0
        _scalar_update_nb(self.x, self.P, H, -self.x[V_AT], self.settings.zupt_sigma_mps**2)
        self._feedback()

    def update_baro(self, height_m: float) -> bool:
        """Calibrated barometric height (m): ``h0 − h_baro = p_D − δ + n``, gated."""
        H = np.zeros(N_STATES)
        H[P_D] = 1.0
        H[BARO_OFFSET] = -1.0
        used = self._update(self.origin[2] - height_m, self.x[P_D] - self.x[BARO_OFFSET], H,
                            self.settings.baro_sigma_m**2)
        return bool(used[0])

    def position_lla(self) -> tuple[float, float, float]:
        lat, lon, h = ned_to_geodetic(self.x[0:3], *self.origin)
        return float(lat), float(lon), float(h)

    def update_gnss(self, epoch: GnssEpoch, prns, pitch_rad: float, heading_rad: float,
                    use_pseudorange: bool, doppler_dv_mps: float = 0.0) -> dict:
        """Pseudorange and Doppler update of the selected ``prns`` (``pitch_rad``/``heading_rad``
        the car direction the Dopplers see, ``doppler_dv_mps`` the INS speed gained since: module
        doc, Doppler delay); returns the decisions."""
        s = self.settings
        info = {"n_selected": 0, "n_pr": 0, "n_dop": 0, "geometry_ok": False,
                "alpha_spread": float("nan"), "n_gated": 0}
        wanted = prns if isinstance(prns, set | frozenset) else set(np.asarray(prns).tolist())
        sel = np.fromiter((int(p) in wanted for p in epoch.prn), bool, len(epoch.prn))
        if not sel.any():
            return info
        n = int(np.count_nonzero(sel))
        z, h, R = np.empty(2 * n), np.empty(2 * n), np.empty(2 * n)
        H = np.empty((2 * n, N_STATES))
        kinds = np.empty(2 * n, np.int64)
        out = np.empty(3)
        iono = s.iono_alpha is not None and s.iono_beta is not None
        nr = _gnss_rows_nb(
            self.x, self.P, self._origin_arr, epoch.pseudorange_m[sel],
            np.ascontiguousarray(epoch.sat_pos_ecef_m[sel]),
            np.ascontiguousarray(epoch.sat_vel_ecef_mps[sel]), epoch.doppler_hz[sel],
            epoch.cn0_dbhz[sel], epoch.sat_clock_s[sel], epoch.sat_clock_drift_sps[sel],
            float(epoch.tow_s), float(pitch_rad), float(heading_rad), bool(use_pseudorange),
            iono, self._iono_alpha, self._iono_beta, np.asarray(self.u_in, float),
            float(self.accel_now), bool(self.heading_ready), float(self.heading_sigma_rad),
            self._gnss_prm, z, h, H, R, kinds, out, float(doppler_dv_mps))
        info["n_selected"] = int(out[0])
        if info["n_selected"] == 0:
            return info
        if np.isfinite(out[2]):
            info["alpha_spread"] = float(out[2])
            info["geometry_ok"] = bool(out[1])
        if nr:
            gated0 = self.gated
            kinds = kinds[:nr]
            used = self._update(z[:nr], h[:nr], H[:nr], R[:nr], gnss=True, groups=kinds)
            info["n_pr"] = int(np.count_nonzero(used & (kinds == 0)))
            info["n_dop"] = int(np.count_nonzero(used & (kinds == 1)))
            info["n_gated"] = self.gated - gated0
        return info


class TightResult(NamedTuple):
    """Batch output. Filter samples (M,) at ``ins_speed_rate_hz``: ``t_s``, ``lat_rad``,
    ``lon_rad``, ``height_m``, ``pos_ned_m`` (M, 3), ``speed_mps`` (estimated true along-track
    speed), ``ins_speed_mps`` (closed-loop INS speed before correction by sf), ``state`` (M, 13),
    ``sigma`` (M, 13) √diag P, ``tilt_along_rad`` (M,) the car-axis tilt correction ε.
    Per GNSS epoch (K,): ``epoch_t_s``, ``n_selected``, ``n_pr``,
    ``n_dop``, ``geometry_ok``, ``alpha_spread``, ``n_gated``; ``baro_used`` count;
    ``accel_correction_mps2`` (M,) the accumulated bias-rate feedback (the estimated along-track
    acceleration error: accelerometer bias + g·pitch error of the attitude filter)."""

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    pos_ned_m: np.ndarray
    speed_mps: np.ndarray
    ins_speed_mps: np.ndarray
    state: np.ndarray
    sigma: np.ndarray
    epoch_t_s: np.ndarray
    n_selected: np.ndarray
    n_pr: np.ndarray
    n_dop: np.ndarray
    geometry_ok: np.ndarray
    alpha_spread: np.ndarray
    n_gated: np.ndarray
    baro_used: int
    accel_correction_mps2: np.ndarray
    tilt_along_rad: np.ndarray


def run_tight_ekf(t_s, inputs: AlongTrackInputs, epochs: list[GnssEpoch], selected_prns,
                  settings: TightSettings, origin_lla, init: TightInit, t_start_s: float,
                  baro_t_s=None, baro_height_m=None, at_rest=None,
                  course_rad=None, heading_aid_rad=None) -> TightResult:
    """Batch filter from ``t_start_s`` (the IMU-time instant of ``init``) over the IMU samples
    ``t_s`` with the along-track ``inputs``; ``epochs[k]`` uses ``selected_prns[k]``; barometric
    heights (calibrated, m) at ``baro_t_s`` when given; ``heading_aid_rad`` (N,) the attitude
    filter's car heading on the IMU samples (NaN: none), used at the filter's GNSS and baro
    events every ``heading_aid_interval_s``; ``at_rest`` (N,) bool on the IMU samples
    enables the zero-velocity update at the filter steps that end at rest; ``course_rad`` (K,)
    the GNSS course over ground per epoch (NaN when unknown or slower than
    ``heading_init_speed_mps``): the first one initialises the heading-error state."""
    s = settings
    t = np.ascontiguousarray(t_s, float)
    a = np.ascontiguousarray(inputs.accel_along_mps2, float)
    u = np.ascontiguousarray(inputs.dir_ned, float)
    ekf = TightEkf(s, origin_lla, init)
    rest = (np.asarray(at_rest, bool) if at_rest is not None and s.zupt
            else np.zeros(t.size, bool))
    step = 1.0 / s.ins_speed_rate_hz
    use_pr = s.measurements == "doppler+pseudorange"
    ep_t = np.array([e.t_tag_s for e in epochs], float)
    course = (np.asarray(course_rad, float) if course_rad is not None and s.heading_state
              else np.full(len(epochs), np.nan))
    order = np.argsort(ep_t, kind="stable")
    baro_t = np.asarray(baro_t_s, float) if baro_t_s is not None else np.zeros(0)
    baro_h = np.asarray(baro_height_m, float) if baro_height_m is not None else np.zeros(0)
    t_end = t[-1]
    n_out = int((t_end - t_start_s) / step) + 1
    out_t = np.full(n_out, np.nan)
    out_x = np.full((n_out, N_STATES), np.nan)
    out_sig = np.full((n_out, N_STATES), np.nan)
    out_vins = np.full(n_out, np.nan)
    out_acc = np.full(n_out, np.nan)
    out_tilt = np.full(n_out, np.nan)
    kk = len(epochs)
    e_sel, e_pr, e_dop, e_ok, e_spread, e_gate = (np.zeros(kk, int), np.zeros(kk, int),
                                                  np.zeros(kk, int), np.zeros(kk, bool),
                                                  np.full(kk, np.nan), np.zeros(kk, int))
    ep_sorted = np.ascontiguousarray(ep_t[order])
    baro_t = np.ascontiguousarray(baro_t)
    baro_used = 0
    dp = np.zeros(3)
    um = np.zeros((2, 3))
    u_in = np.zeros(3)
    sig_r = np.array([s.ins_speed_sigma_mps**2, s.zupt_sigma_mps**2,
                      math.radians(s.gyro_noise_dps_rthz) ** 2])
    # packed filter scalars and loop indices of the compiled steps (_advance_nb)
    st = np.array([ekf.v_ins, ekf.accel_feedback_mps2, ekf.speed_correction_mps, ekf.accel_now,
                   t_start_s, t_start_s, 0.0, 0.0, float(ekf.heading_ready)])
    ist = np.array([0, int(np.searchsorted(t, t_start_s, side="right")),
                    int(np.searchsorted(ep_sorted, t_start_s, side="right")),
                    int(np.searchsorted(baro_t, t_start_s, side="right"))], np.int64)
    aid = np.asarray(heading_aid_rad, float) if heading_aid_rad is not None else None
    # the along-track INS speed gained since each sample (Doppler delay, module doc)
    cum_a = speed_gained_mps(t, a)
    last_aid = -np.inf
    aid_init = False  # the heading state was initialised by the aid, not by a GNSS course
    while True:
        ev = _advance_nb(t, a, u, rest, float(t_start_s), float(t_end), step, n_out, ep_sorted,
                         baro_t, ekf.x, ekf.P, ekf._prm, sig_r, st, ist, u_in, dp, um, out_t,
                         out_x, out_sig, out_vins, out_acc, out_tilt)
        ekf.v_ins, ekf.accel_feedback_mps2, ekf.speed_correction_mps, ekf.accel_now = (
            float(st[0]), float(st[1]), float(st[2]), float(st[3]))
        ekf.u_in = u_in.copy()
        if ev == 0:
            break
        kidx = min(max(int(ist[1]), 0), t.size - 1)
        if ev == 1:
            ei = order[ist[2]]
            ist[2] += 1
            ekf.u_in = u[kidx]
            kd = kidx
            if s.doppler_delay_s > 0.0:
                kd = int(np.searchsorted(t, t[kidx] - s.doppler_delay_s))
            pitch = math.asin(max(-1.0, min(1.0, ekf.tilt_along(u[kd]) - u[kd, 2])))
            heading = math.atan2(u[kidx, 1], u[kidx, 0])
            heading_d = math.atan2(u[kd, 1], u[kd, 0])
            dv = (cum_a[kidx] - cum_a[kd]) - (t[kidx] - t[kd]) * (
                ekf.accel_feedback_mps2 + G_MPS2 * ekf.tilt_along(u[kidx]))
            if np.isfinite(course[ei]) and (not ekf.heading_ready or aid_init):
                if aid_init:  # the first course after an initialisation by the aid
                    ekf.update_heading_aid(heading, float(course[ei]),
                                           s.heading_course_sigma_deg)
                    aid_init = False
                else:
                    ekf.init_heading(heading, float(course[ei]))
            heading_d -= ekf.x[HEAD]
            info = ekf.update_gnss(epochs[ei], selected_prns[ei], pitch, heading_d, use_pr, dv)
            e_sel[ei], e_pr[ei], e_dop[ei] = info["n_selected"], info["n_pr"], info["n_dop"]
            e_ok[ei], e_spread[ei] = info["geometry_ok"], info["alpha_spread"]
            e_gate[ei] = info["n_gated"]
        else:
            if np.isfinite(baro_h[ist[3]]):
                baro_used += int(ekf.update_baro(baro_h[ist[3]]))
            ist[3] += 1
        t_now = float(st[4])
        if aid is not None and np.isfinite(aid[kidx]) and t_now - last_aid >= \
                s.heading_aid_interval_s:
            psi_in = math.atan2(u[kidx, 1], u[kidx, 0])
            if not ekf.heading_ready:  # no GNSS course yet: the attitude filter's heading
                ekf.init_heading(psi_in, aid[kidx], s.heading_aid_sigma_deg)
                aid_init = True
                last_aid = t_now
            elif ekf.update_heading_aid(psi_in, aid[kidx]):
                last_aid = t_now
        st[0:4] = ekf.v_ins, ekf.accel_feedback_mps2, ekf.speed_correction_mps, ekf.accel_now
        st[8] = float(ekf.heading_ready)
        u_in[:] = ekf.u_in
    lat, lon, h = ned_to_geodetic(out_x[:, 0:3], *ekf.origin)
    return TightResult(out_t, lat, lon, h, out_x[:, 0:3], out_x[:, V_AT], out_vins, out_x,
                       out_sig, ep_t, e_sel, e_pr, e_dop, e_ok, e_spread, e_gate, baro_used,
                       out_acc, out_tilt)


@dataclass
class BaroCalibration:
    """Barometric height calibrated against GNSS heights: ``h = h_baro + offset_m`` (offset =
    median of GNSS − baro height over the first ``window_s`` of GNSS fixes)."""

    offset_m: float = float("nan")
    samples: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def fit(cls, gps_t_s, gps_height_m, baro_t_s, baro_height_m,
            window_s: float = 60.0) -> BaroCalibration:
        gt = np.asarray(gps_t_s, float)
        gh = np.asarray(gps_height_m, float)
        ok = np.isfinite(gh)
        gt, gh = gt[ok], gh[ok]
        if gt.size == 0:
            return cls()
        w = gt <= gt[0] + window_s
        hb = np.interp(gt[w], np.asarray(baro_t_s, float), np.asarray(baro_height_m, float))
        return cls(float(np.median(gh[w] - hb)), int(w.sum()))

    def apply(self, baro_height_m):
        return np.asarray(baro_height_m, float) + self.offset_m
