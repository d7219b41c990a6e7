"""Drift-free attitude filter: IKF (16 states) → EASR → HKF (5 states) with Magnetic Interference
Mitigation (thesis §4.3, Fig. 4.18–4.23), in-motion initialisation (§5.3.4) and the single-gyro
design (§4.3.3, eq. 4.26–4.28).

Inputs per sample: time (s), angular rate FRD rad/s, specific force FRD m/s² (at rest
``f_z = −g``), magnetic field FRD tesla (raw; the hard/soft-iron calibration of
:mod:`estimators.attitude.magcal` is a setting). Output: device heading (EASR, the same definition
as :func:`estimators.frames.device_heading_deg`), its σ, the attitude and explicit flags.

Structure (x-io Fusion style): :class:`Settings` (every tuning value documented), :class:`State`
(estimates and σ), :class:`Flags`; :class:`AttitudeFilter` is the streaming object
(``update(t_s, gyro_frd_radps, accel_frd_mps2, mag_frd_T)``), :func:`run_attitude_filter` the
compiled batch path over arrays. Both run the same compiled step (:func:`_filter_step`).

Per step: (1) motion statistics (EMA of rate/acceleration jerk and variance) → motion-adaptive GM
noise of the true rate and user acceleration, rest detection; (2) IKF predict, gyro update (only
the vertical axis in the single-gyro design, the other two rates coming from the magnetometer),
zero-rate update at rest, accelerometer update, norm update; (3) EASR heading of the IKF
attitude, unwrapped; (4) interference detection (field magnitude and dip against the reference);
(5) HKF predict, IKF-heading update, magnetic-heading update unless interference is flagged
(MIM) — the magnetic heading is the EASR heading corrected by the azimuth of the field rotated
into NED, so it refers to the same virtual axis.

Our additions (diagnosed on the simulated pocket walk, benchmarks/report_attitude.py): the IKF
heading is kept uncorrelated with the other IKF states (a zero-rate update at a stop otherwise
turned it by up to 74°); a magnetic heading that fails the χ² gate, or whose field azimuth in
the IKF frame turns faster than the gyro allows, stays rejected until the low-passed innovation
is small again (a rotation-only disturbance otherwise captured the heading); a user-acceleration
σ floor in motion (the lever-arm accelerations of a pocket pulled the tilt); in motion, the
accelerometer observes the tilt and its own bias through the navigation-frame low-pass of the
specific force (``accel_lowpass_tau_s``; the per-sample update of eq. 4.16 at rest, for
vehicles and until the tilt and horizontal gyro biases have converged); the output σ adds the
EASR heading's sensitivity to the tilt error.

Known limit of the EASR definition (frames.easr_euler_scalar, eq. 3.18): for |roll| > 90° the
virtual rotation ``θ' = −(θ − sign θ·θ_th)`` about the body y axis *raises* the pitch (virtual
pitch 2θ − θ_th), which reaches 90° at θ = (90° + θ_th)/2 = 75°: there the heading moves by up
to 30–50° per degree of tilt, for the truth as for every estimate (a device upside down in a
pocket, x up along the thigh). Any heading function of the attitude has such a place (there is
no continuous heading on SO(3)); flipping θ' with the roll moves it to the vertical, which
every thigh-mounted device crosses at each stride, so the thesis's rule is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

import numba
import numpy as np

from estimators import _numba_cache
from estimators import frames as _frames_module
from estimators.attitude import hkf as _hkf_module
from estimators.attitude import ikf as _ikf_module
from estimators.attitude import magcal as _magcal_module
from estimators.attitude import strapdown as _strapdown_module
from estimators.attitude.hkf import (
    hkf_init,
    hkf_predict,
    hkf_reset_perturbation,
    hkf_update_ikf,
    hkf_update_mag,
)
from estimators.attitude.ikf import (
    ikf_decouple_heading,
    ikf_init,
    ikf_predict,
    ikf_propagate_quat,
    ikf_update_accel,
    ikf_update_gravity_nav,
    ikf_update_gyro,
    ikf_update_norm,
    ikf_update_rate,
    ikf_update_rate_keep_heading,
)
from estimators.attitude.leveling import initial_attitude_quat
from estimators.attitude.magcal import DETECTOR_STATE_SIZE, interference_step
from estimators.attitude.strapdown import estimate_static_gyro_bias, integrate_gyro
from estimators.frames import (
    EASR_THRESHOLD_DEG,
    device_heading_deg,
    easr_euler_scalar,
    quat_multiply,
    quat_rotate,
    quat_to_rotmat,
)

__all__ = [
    "AttitudeFilter",
    "AttitudeResult",
    "Flags",
    "Output",
    "Settings",
    "State",
    "gyro_only_heading_deg",
    "gyro_only_quat",
    "heading_tilt_gain",
    "run_attitude_filter",
    "settings_fields",
    "turn_on_gyro_bias",
    "vehicle_settings",
]

DEG = math.pi / 180.0

_numba_cache.drop_stale(
    __file__,
    _ikf_module.__file__,
    _hkf_module.__file__,
    _magcal_module.__file__,
    _frames_module.__file__,
    _strapdown_module.__file__,
)

FLAG_INTERFERENCE = 1
FLAG_MAG_TRUSTED = 2
FLAG_EASR_ACTIVE = 4
FLAG_AT_REST = 8
FLAG_MAG_REJECTED = 16
FLAG_MAG_RATES_USED = 32


@dataclass(frozen=True)
class Settings:
    """Filter settings. Angles in degrees where the name says ``_deg``, else SI.

    Noise values are per-sample standard deviations unless the name says ``_per_sqrt_s``;
    Gauss–Markov σ are *steady-state* standard deviations (eq. 4.9, 4.13), τ = 1/β.
    """

    # --- geometry / references (inputs from the application: WMM etc.) ---
    easr_threshold_deg: float = EASR_THRESHOLD_DEG
    """EASR pitch threshold (§3.2.3); the same value must be used for every heading source."""
    gravity_mps2: float = 9.80665
    declination_deg: float = 0.0
    """Magnetic declination at the site (true = magnetic + declination)."""
    reference_field_T: float = float("nan")
    """Reference total intensity; NaN ⇒ the mean calibrated field norm of the init window."""
    reference_dip_deg: float = float("nan")
    """Reference dip (inclination, positive down); NaN ⇒ measured over the init window."""
    mag_hard_iron_frd_T: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Hard-iron offset subtracted from the raw field (magcal)."""
    mag_soft_iron_correction: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    """Row-major 3×3 soft-iron correction ``W``: ``m_cal = W·(m − hard_iron)`` (magcal)."""
    # --- initialisation (§5.3.4) ---
    init_window_s: float = 2.0
    """Averaging window of the (static or in-motion) initialisation: ≈ 3–4 steps of a walker,
    so the user acceleration averages out (the thesis converged in < 10 s, Fig. 5.15)."""
    init_estimate_gyro_bias: bool = True
    """In-motion start: estimate the gyro bias over the window from the drift of the
    gyro-rotated gravity and field (see ``_window_gyro_bias``)."""
    init_accel_correlation_s: float = 0.25
    """Correlation time of the user acceleration used to turn its variance into the initial tilt
    σ (N_eff = window/correlation)."""
    # --- IKF measurement noise ---
    gyro_noise_density_radps_rthz: float = 0.1 * DEG
    """Gyro white-noise density (MTi 0.1 °/s/√Hz, Table 3.2); per-sample σ = density/√Ts
    (1 °/s at 100 Hz), so 50 and 25 Hz recordings need no retuning."""
    accel_tilt_only: bool = True
    """Project the accelerometer's quaternion gain off the heading direction (see ikf.py)."""
    accel_noise_mps2: float = 0.02
    """Per-sample accelerometer noise: MTi 0.001 m/s²/√Hz × √50 ≈ 0.007 m/s², ×3 for vibration
    and scale-factor errors."""
    quat_norm_noise: float = 1e-3
    """σ of the |q|² = 1 pseudo-measurement (eq. 4.17)."""
    quat_process_var: float = 1e-12
    """Additional process variance per quaternion component per step (integration error)."""
    # --- IKF Gauss–Markov models (eq. 4.9–4.14) ---
    gyro_bias_sigma_radps: float = 0.1 * DEG
    """Steady-state σ of the in-run gyro bias (MTi in-run instability ≈ 0.05 °/s, ×2)."""
    gyro_bias_tau_s: float = 200.0
    gyro_bias_motion_noise_factor: float = 0.5
    """Motion-adaptive bias model: in motion the bias driving noise is scaled by this factor
    (the bias is learnt mainly at rest, through the zero-rate update). With the per-sample
    accelerometer update (vehicle preset: 0.1) letting it wander freely in motion let
    mis-modelled accelerations drive the unobservable vertical bias away (2.4 °/s on a
    simulated pocket walk at 1.0); the low-passed update tolerates 0.5, which follows the
    thermal drift of the bias better."""
    gyro_bias_init_sigma_radps: float = 0.5 * DEG
    """Initial σ of an unknown turn-on bias (in-motion start): Table 3.2 biases reach 0.62 °/s
    (1 °/s let mis-modelled accelerations drive the estimates to several °/s in a pocket)."""
    rate_sigma_radps: float = 0.5
    """Steady-state σ of the true rate GM at low dynamics (raised with the rate jerk)."""
    rate_tau_s: float = 0.5
    rate_jerk_gain: float = 2.0
    """Motion-adaptive true-rate σ: ``max(rate_sigma, gain·rms(dω/dt)·√(Ts·τ/2))`` (the GM's
    per-step driving noise then covers ``gain`` × the measured per-step rate change)."""
    accel_bias_sigma_mps2: float = 0.03
    """In-run σ of the accelerometer bias (driving noise of its GM; MTi in-run ≈ 0.02 m/s²)."""
    accel_bias_init_sigma_mps2: float = 0.2
    """Initial σ of the accelerometer turn-on bias (Table 3.1: |b_z| = 0.18 m/s²; 0.05 after a
    six-position calibration)."""
    accel_bias_tau_s: float = 300.0
    user_accel_sigma_mps2: float = 0.05
    """Steady-state σ of the user acceleration GM at rest (raised with the acceleration jerk)."""
    user_accel_motion_sigma_mps2: float = 0.5
    """Floor of the user-acceleration σ whenever the device is not at rest (our addition): the
    jerk-based σ collapses at the low-jerk instants of the gait (thigh-swing reversals, where the
    lever-arm acceleration peaks), and the accelerometer then pulled the tilt by 1–2° (simulated
    pocket walk, even with a perfect IMU: tilt RMS 1.4–1.8° → 0.8°, heading RMS ≈ ÷1.5)."""
    user_accel_tau_s: float = 0.05
    accel_lowpass_tau_s: float = 1.5
    """In motion, the accelerometer measures the tilt (and its bias) through its
    navigation-frame low-pass (:func:`~estimators.attitude.ikf.ikf_update_gravity_nav`: two
    cascaded first-order stages of this time constant, kept consistent with every correction)
    instead of sample by sample (our addition). The rectified lever-arm accelerations of a
    pocket biased the per-sample update: on simulated pocket walks (seeds 101–104) the IKF tilt
    RMS goes 1.06–1.33° → 0.78–0.84° and the heading RMS 1.1–11.8° → 0.8–8.8°. 0 = the
    per-sample update of eq. 4.16 (the thesis; the vehicle preset, whose sustained
    accelerations do not average out)."""
    accel_lowpass_noise_mps2: float = 0.5
    """Per-sample σ of each horizontal component of that low-pass: large, since successive
    low-passed values are strongly correlated (≈ a tilt time constant of a few seconds)."""
    accel_lowpass_max_tilt_sigma_deg: float = 1.0
    """The per-sample update stays in use while the IKF tilt σ is above this ..."""
    accel_lowpass_max_gyro_bias_sigma_dps: float = 0.1
    """... or the σ of the horizontal gyro bias (body axes off the vertical) is above this: after
    an in-motion initialisation the tilt and the turn-on biases must converge within seconds,
    faster than the low-pass lags."""
    accel_jerk_gain: float = 2.0
    """Motion-adaptive user-acceleration σ: ``max(σ_rest, gain·rms(df/dt)·√(Ts·τ/2))``."""
    accel_norm_gain: float = 0.0
    """User-acceleration σ from the specific-force norm: ``gain·(√(2g|Δ|) + |Δ|)`` with
    ``Δ = EMA(|f|) − g`` — sustained (low-jerk) accelerations of a vehicle. 0 for pedestrians
    (the rectified lever-arm accelerations of a pocket would then starve the tilt of gravity
    information: 2–8° tilt error in simulation), 1 in the vehicle preset."""
    user_accel_sigma_max_mps2: float = 8.0
    motion_smoothing_s: float = 0.5
    """Time constant of the EMAs of jerk and variance used by the adaptation and rest test."""
    # --- rest detection and zero-rate update (§4.4) ---
    zero_rate_update: bool = True
    rest_gyro_noise_factor: float = 1.6
    """Rest when the gyro std (EMA, per axis) is below this × the per-sample gyro noise ..."""
    rest_accel_std_mps2: float = 0.05
    """... the accelerometer std below this ..."""
    rest_accel_norm_tol_mps2: float = 0.3
    """... the mean specific-force norm within this of g ..."""
    rest_rate_max_radps: float = 1.0 * DEG
    """... and the mean rate (minus the bias estimate) below this: a smooth turn on the spot or
    a steady car turn has no rate variance but must not get a zero-rate update."""
    zero_rate_noise_radps: float = 0.05 * DEG
    """σ of the ω = 0 pseudo-measurement at rest (residual vibration)."""
    # --- HKF (eq. 4.19–4.25) ---
    heading_process_deg_per_sqrt_s: float = 100.0
    """True-heading random walk: the thesis's ≈ 1° per 100 Hz epoch (1°·√100 per √s)."""
    ikf_heading_noise_deg: float = 0.01
    """σ of the IKF heading measurement (smooth, gyro-integrated)."""
    ikf_sf_init_sigma: float = 0.005
    ikf_sf_process_per_sqrt_s: float = 1e-5
    """IKF heading scale-factor random walk (thesis: 0.001°-level, i.e. almost constant)."""
    heading_bias_rate_sigma_degps: float = 0.1
    """Steady-state σ of the IKF heading drift rate ḃ (integrated GM): the residual vertical
    gyro bias after the IKF (in-run 0.05 °/s, ×2)."""
    heading_bias_rate_tau_s: float = 100.0
    heading_sigma_tilt_factor: float = 2.0
    """The output heading σ adds ``factor × |∂ψ/∂tilt| × σ_tilt`` (EASR heading sensitivity to
    the IKF tilt error, large near the EASR threshold). The factor allows for the IKF tilt σ
    being optimistic in a pocket (0.25–0.3° claimed vs 0.7–1.0° RMS in simulated walks; 2 gives
    a normalised heading error RMS of 0.58–1.31 on eight 13-min pocket-walk seeds, 3 gave
    0.58–1.00 with the per-sample accelerometer update; the vehicle preset keeps 3)."""
    ikf_decouple_heading: bool = True
    """Keep the IKF heading uncorrelated with the other IKF states (see
    :func:`estimators.attitude.ikf.ikf_decouple_heading`)."""
    heading_bias_rate_init_sigma_degps: float = 0.2
    """Initial σ of ḃ with an unknown turn-on bias (in-motion start); 0.05 °/s after a static
    start (the bias was averaged at rest)."""
    mag_noise_deg: float = 2.0
    """Base σ of the magnetic heading; the tilt contribution ``tan(dip)·σ_tilt`` (eq. 4.6) from
    the IKF covariance and a motion term are added."""
    mag_motion_noise_deg_per_mps2: float = 1.0
    """Extra magnetic-heading σ per m/s² of user-acceleration σ (tilt transients in motion)."""
    mag_perturbation_sigma_deg: float = 1.5
    """Steady-state σ of the magnetic perturbation I (residual calibration, local anomalies).
    It dominates the heading σ of a clean walk (normalised error RMS ≈ 0.4–0.5 on 3-min pocket
    walks, 0.6–1.3 on 13-min ones); 0.75 would centre it but let the hand-held walk of seed 5
    lock 68° off (8.6° RMS with 1.5)."""
    mag_perturbation_tau_s: float = 20.0
    mag_gate_sigma: float = 4.0
    """χ² gate on the normalised magnetic innovation (catches disturbances that keep magnitude
    and dip, e.g. a pure rotation of the field, when the filter is confident)."""
    mag_soft_gate_sigma: float = 2.5
    """Above this normalised innovation the magnetic noise is inflated (Huber weighting)."""
    mag_release_sigma: float = 2.5
    """Gate hysteresis (our addition to §4.3.2 MIM): once an innovation fails the gate, the
    magnetic heading stays rejected until the low-passed normalised innovation has stayed below
    this for ``mag_release_s``. A per-sample gate let a rotation-only disturbance (magnitude and
    dip intact) capture the heading: one accepted sample at a noisy instant pulled the estimate
    towards the disturbed field, the next innovations were smaller, and the filter followed the
    disturbance (and learnt a false drift rate), then rejected the clean field afterwards."""
    mag_release_s: float = 1.0
    mag_innovation_smoothing_s: float = 0.5
    """Time constant of the low-pass of the normalised magnetic innovation (gait-cycle scale)."""
    mag_turn_tol_deg: float = 5.0
    """Field-turn trigger (our addition): the azimuth of the field in the IKF navigation frame
    changes only with the slow IKF heading drift in a clean field; when its fast low-pass
    (``mag_turn_fast_s``) departs from its slow one (``mag_turn_slow_s``) by more than
    ``max(tol, mag_turn_spread_factor × their usual spread)`` the magnetic heading becomes
    suspect (gate hysteresis above). Catches the onset of a rotation-only disturbance (15–60° in
    0.5 s) before the filter follows it, also when the magnetic noise is large enough for the
    per-sample gate to let it through."""
    mag_turn_fast_s: float = 0.25
    mag_turn_slow_s: float = 2.0
    mag_turn_spread_factor: float = 4.0
    mag_turn_spread_s: float = 20.0
    """Time constant of the running spread (RMS of fast − slow) used by the field-turn trigger."""
    mag_recalibration_sigma_deg: float = 30.0
    """A calibration set in flight (:meth:`AttitudeFilter.set_mag_calibration`) moves the
    magnetic heading by up to tens of degrees: the HKF's IKF-heading bias variance grows by
    this σ² so that the calibrated heading is accepted at once."""
    mag_gate_timeout_s: float = 25.0
    """After this long with every magnetic update gated, the IKF-heading bias variance is
    inflated by the squared innovation so that the gate reopens (recovery from a wrong heading;
    a longer field rotation than this is then followed)."""
    # --- interference detection (§4.2, Fig. 4.15) ---
    interference_ratio_tol: float = 0.03
    """Relative field-magnitude tolerance (15× the 0.2 % sensor noise)."""
    interference_dip_tol_deg: float = 5.0
    """Dip tolerance (≈ 3× the IKF tilt error in motion: 3° gave 14 % false alarms)."""
    interference_smoothing_s: float = 0.2
    interference_release_s: float = 0.5
    # --- single-gyro design (§4.3.3) ---
    single_gyro: bool = False
    """Use only the body-z gyro; the x/y rates come from the magnetometer (eq. 4.26–4.28)."""
    single_gyro_window_samples: int = 11
    """Samples of the least-squares derivative of the field (lag = half the window)."""
    single_gyro_min_mz_frac: float = 0.3
    """Use mag-derived rates only when |m_z| ≥ this fraction of |m| (eq. 4.28 divides by m_z)."""
    single_gyro_rate_noise_radps: float = 0.1
    """σ of the mag-derived rate measurement (0.2 % field noise differentiated over the 0.1 s
    window ≈ 0.02 rad/s, inflated for the window lag and the residual iron errors)."""


def vehicle_settings(**overrides) -> Settings:
    """Preset for a land vehicle: σ of the user acceleration also from the specific-force norm
    (sustained accelerations with little jerk; gain 1 of {0, 0.5, 0.75, 1, 1.5, 2, 4} gave the
    best heading on urban-drive with the GPS-course magnetometer calibration: 2.40° RMS on five
    seeds against 3.13° with 2 and 4.38° with 0); the per-sample accelerometer update (a car's
    accelerations do not average out over seconds) with the bias-noise and σ values tuned with
    it on drives; a σ of the IKF-heading drift rate ḃ of 0.04 °/s (0.1 in the default): with 0.1
    a dashboard disturbance that passes the interference detector set a large ḃ that then
    extrapolated while the clean field was gated (urban-drive seed 4: 9.41° RMS; 0.03–0.05 gave
    2.30–2.31° mean on seeds 0–19 against 2.71°, 0.07 fell back to 2.66°; holdout seeds 20–29
    2.73 → 2.48°); a σ of the magnetic perturbation I of 2.5° (1.5 in the default): the car's
    tilt error through sustained accelerations makes a slow magnetic heading error that 1.5°
    did not cover (normalised heading error RMS 1.79 → 1.20 mean, in [0.5, 2] on 13 → 20 of
    seeds 0–19 and 8 → 10 of 20–29; heading RMS 2.30 → 2.36° and 2.48 → 2.39°)."""
    return Settings(**{"accel_norm_gain": 1.0, "accel_lowpass_tau_s": 0.0,
                       "gyro_bias_motion_noise_factor": 0.1, "heading_sigma_tilt_factor": 3.0,
                       "heading_bias_rate_sigma_degps": 0.04, "mag_perturbation_sigma_deg": 2.5,
                       **overrides})


class _Params(NamedTuple):
    """Flat float copy of :class:`Settings` for the compiled kernel (SI units, radians)."""

    gravity: float
    decl: float
    ref_field: float
    ref_dip: float
    gyro_r: float
    """gyro noise density² (rad²/s); per-sample variance = gyro_r/Ts"""
    tilt_only: float
    accel_r: float
    norm_r: float
    quat_q: float
    beta_bg: float
    sig_bg: float
    bg_motion: float
    beta_w: float
    sig_w: float
    rate_jerk_gain: float
    beta_ba: float
    sig_ba: float
    beta_a: float
    sig_a: float
    sig_a_max: float
    sig_a_motion: float
    lp_tau: float
    lp_r: float
    lp_max_tilt_var: float
    lp_max_bias_var: float
    accel_jerk_gain: float
    accel_norm_gain: float
    tau_motion: float
    zupt: float
    rest_gyro_var: float
    """(factor·density)²; per-sample threshold = rest_gyro_var/Ts"""
    rest_accel_var: float
    rest_norm_tol: float
    rest_rate_max: float
    zupt_r: float
    easr_th: float
    q_psi: float
    r_ikf: float
    q_sf: float
    beta_rate: float
    sig_rate: float
    mag_r_base: float
    mag_motion: float
    beta_pert: float
    sig_pert: float
    gate: float
    soft_gate: float
    gate_timeout: float
    release_sigma: float
    turn_tol: float
    turn_fast: float
    turn_slow: float
    turn_k: float
    turn_spread_tau: float
    decouple: float
    tilt_sigma_factor: float
    release_s: float
    innov_tau: float
    det_ratio_tol: float
    det_dip_tol: float
    det_tau: float
    det_release: float
    single_gyro: float
    sg_min_mz: float
    sg_r: float


def _params(s: Settings, ref_field_T: float, ref_dip_rad: float) -> _Params:
    return _Params(
        gravity=s.gravity_mps2,
        decl=s.declination_deg * DEG,
        ref_field=ref_field_T,
        ref_dip=ref_dip_rad,
        gyro_r=s.gyro_noise_density_radps_rthz**2,
        tilt_only=1.0 if s.accel_tilt_only else 0.0,
        accel_r=s.accel_noise_mps2**2,
        norm_r=s.quat_norm_noise**2,
        quat_q=s.quat_process_var,
        beta_bg=1.0 / s.gyro_bias_tau_s,
        sig_bg=s.gyro_bias_sigma_radps,
        bg_motion=s.gyro_bias_motion_noise_factor,
        beta_w=1.0 / s.rate_tau_s,
        sig_w=s.rate_sigma_radps,
        rate_jerk_gain=s.rate_jerk_gain,
        beta_ba=1.0 / s.accel_bias_tau_s,
        sig_ba=s.accel_bias_sigma_mps2,
        beta_a=1.0 / s.user_accel_tau_s,
        sig_a=s.user_accel_sigma_mps2,
        sig_a_max=s.user_accel_sigma_max_mps2,
        sig_a_motion=s.user_accel_motion_sigma_mps2,
        lp_tau=s.accel_lowpass_tau_s,
        lp_r=s.accel_lowpass_noise_mps2**2,
        lp_max_tilt_var=(s.accel_lowpass_max_tilt_sigma_deg * DEG) ** 2,
        lp_max_bias_var=(s.accel_lowpass_max_gyro_bias_sigma_dps * DEG) ** 2,
        accel_jerk_gain=s.accel_jerk_gain,
        accel_norm_gain=s.accel_norm_gain,
        tau_motion=s.motion_smoothing_s,
        zupt=1.0 if s.zero_rate_update else 0.0,
        rest_gyro_var=(s.rest_gyro_noise_factor * s.gyro_noise_density_radps_rthz) ** 2,
        rest_accel_var=s.rest_accel_std_mps2**2,
        rest_norm_tol=s.rest_accel_norm_tol_mps2,
        rest_rate_max=s.rest_rate_max_radps,
        zupt_r=s.zero_rate_noise_radps**2,
        easr_th=s.easr_threshold_deg * DEG,
        q_psi=(s.heading_process_deg_per_sqrt_s * DEG) ** 2,
        r_ikf=(s.ikf_heading_noise_deg * DEG) ** 2,
        q_sf=s.ikf_sf_process_per_sqrt_s**2,
        beta_rate=1.0 / s.heading_bias_rate_tau_s,
        sig_rate=s.heading_bias_rate_sigma_degps * DEG,
        mag_r_base=(s.mag_noise_deg * DEG) ** 2,
        mag_motion=s.mag_motion_noise_deg_per_mps2 * DEG,
        beta_pert=1.0 / s.mag_perturbation_tau_s,
        sig_pert=s.mag_perturbation_sigma_deg * DEG,
        gate=s.mag_gate_sigma,
        soft_gate=s.mag_soft_gate_sigma,
        gate_timeout=s.mag_gate_timeout_s,
        release_sigma=s.mag_release_sigma,
        turn_tol=s.mag_turn_tol_deg * DEG,
        turn_fast=s.mag_turn_fast_s,
        turn_slow=s.mag_turn_slow_s,
        turn_k=s.mag_turn_spread_factor,
        turn_spread_tau=s.mag_turn_spread_s,
        decouple=1.0 if s.ikf_decouple_heading else 0.0,
        tilt_sigma_factor=s.heading_sigma_tilt_factor,
        release_s=s.mag_release_s,
        innov_tau=s.mag_innovation_smoothing_s,
        det_ratio_tol=s.interference_ratio_tol,
        det_dip_tol=s.interference_dip_tol_deg * DEG,
        det_tau=s.interference_smoothing_s,
        det_release=s.interference_release_s,
        single_gyro=1.0 if s.single_gyro else 0.0,
        sg_min_mz=s.single_gyro_min_mz_frac,
        sg_r=s.single_gyro_rate_noise_radps**2,
    )


# aux layout (float64 array)
AUX_T_PREV = 0
AUX_IKF_HEADING_PREV = 1
AUX_IKF_HEADING_UNWRAPPED = 2
AUX_PSI_REF = 3
AUX_GYRO_JERK2 = 4
AUX_ACCEL_JERK2 = 5
AUX_GYRO_PREV = 6  # 6..8
AUX_ACCEL_PREV = 9  # 9..11
AUX_GYRO_MEAN = 12  # 12..14
AUX_GYRO_VAR = 15  # 15..17
AUX_ACCEL_MEAN = 18  # 18..20
AUX_ACCEL_VAR = 21  # 21..23
AUX_GATE_TIME = 24
AUX_INTERF_PREV = 25
AUX_MBUF_COUNT = 26
AUX_MBUF_NEXT = 27
AUX_FNORM = 28
AUX_MAG_SUSPECT = 29
AUX_MAG_CLEAN_TIME = 30
AUX_Z_LOWPASS = 31
AUX_AZ_PREV = 32
AUX_AZ_UNWRAPPED = 33
AUX_AZ_FAST = 34
AUX_AZ_SLOW = 35
AUX_AZ_SPREAD2 = 36
AUX_AZ_INIT = 37
AUX_TURN_PREV = 38
AUX_LP1 = 39  # 39..41 navigation-frame specific-force low-pass, first stage
AUX_LP2 = 42  # 42..44 second stage
AUX_LPR1 = 45  # 45..53 the same low-pass of R_b2n (row-major), first stage
AUX_LPR2 = 54  # 54..62 second stage
AUX_TILT_VAR = 63  # IKF tilt variance of the previous sample (rad²)
AUX_SCRATCH = 64  # 64..79 scratch of the low-pass (rotation matrix, attitude and bias before)
AUX_SIZE = 80

# output layout (float64 per sample)
OUT_HEADING = 0
OUT_HEADING_SIGMA = 1
OUT_IKF_HEADING = 2
OUT_MAG_HEADING = 3
OUT_QUAT = 4  # 4..7 filter attitude (IKF tilt, HKF heading)
OUT_IKF_QUAT = 8  # 8..11
OUT_GYRO_BIAS = 12  # 12..14
OUT_FLAGS = 15
OUT_FIELD_RATIO = 16
OUT_DIP = 17
OUT_ROLL = 18
OUT_PITCH = 19
OUT_HKF_BIAS = 20
OUT_HKF_BIAS_RATE = 21
OUT_HKF_SF = 22
OUT_HKF_PERT = 23
OUT_TILT_SIGMA = 24
OUT_MAG_INNOV = 25
OUT_SIZE = 26


@numba.njit(cache=True)
def _tilt_var(x, P):
    """Mean variance (rad²) of the NED north/east rotation errors from the quaternion block."""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    xi = np.empty((4, 3))
    xi[0, 0], xi[0, 1], xi[0, 2] = -qx, -qy, -qz
    xi[1, 0], xi[1, 1], xi[1, 2] = qw, -qz, qy
    xi[2, 0], xi[2, 1], xi[2, 2] = qz, qw, -qx
    xi[3, 0], xi[3, 1], xi[3, 2] = -qy, qx, qw
    sb = np.zeros((3, 3))  # body-frame error covariance = 4 Ξᵀ P_q Ξ
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for i in range(4):
                for j in range(4):
                    acc += xi[i, a] * P[i, j] * xi[j, b]
            sb[a, b] = 4.0 * acc
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    r[0, 1] = 2.0 * (qx * qy - qw * qz)
    r[0, 2] = 2.0 * (qx * qz + qw * qy)
    r[1, 0] = 2.0 * (qx * qy + qw * qz)
    r[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    r[1, 2] = 2.0 * (qy * qz - qw * qx)
    tot = 0.0
    for row in range(2):
        for a in range(3):
            for b in range(3):
                tot += r[row, a] * sb[a, b] * r[row, b]
    return 0.5 * tot


@numba.njit(cache=True)
def _heading_tilt_gain2(qw, qx, qy, qz, easr_th, psi):
    """``(∂ψ/∂δ_N)² + (∂ψ/∂δ_E)²`` of the EASR heading for small rotations about NED north and
    east (finite differences of 1 mrad)."""
    d = 1e-3
    c, sn = math.cos(0.5 * d), math.sin(0.5 * d)
    tot = 0.0
    for axis in range(2):
        # q' = q_axis(d) ∘ q (rotation in the navigation frame)
        if axis == 0:
            aw, ax, ay, az = c * qw - sn * qx, c * qx + sn * qw, c * qy - sn * qz, c * qz + sn * qy
        else:
            aw, ax, ay, az = c * qw - sn * qy, c * qx + sn * qz, c * qy + sn * qw, c * qz - sn * qx
        _, _, psi2, _, _ = easr_euler_scalar(aw, ax, ay, az, easr_th)
        g = ((psi2 - psi + math.pi) % (2.0 * math.pi) - math.pi) / d
        tot += g * g
    return tot


@numba.njit(cache=True)
def _tilt_gain_batch(q, easr_th, out):
    for k in range(q.shape[0]):
        _, _, psi, _, _ = easr_euler_scalar(q[k, 0], q[k, 1], q[k, 2], q[k, 3], easr_th)
        out[k] = math.sqrt(_heading_tilt_gain2(q[k, 0], q[k, 1], q[k, 2], q[k, 3], easr_th, psi))


def heading_tilt_gain(quat_wxyz, threshold_deg: float = EASR_THRESHOLD_DEG) -> np.ndarray:
    """Sensitivity of the EASR device heading to the tilt, per attitude (N, 4 body FRD → NED):
    the root-sum-square of ``∂ψ/∂δ`` for small rotations δ about NED north and east (degrees of
    heading per degree of tilt). ≈ 1.7 at the EASR virtual pitch of 60°, tens near the
    singularity of the definition (module docstring): every heading estimate with a tilt error
    δ errs by about this × δ there."""
    q = np.ascontiguousarray(np.asarray(quat_wxyz, float).reshape(-1, 4))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    out = np.empty(len(q))
    _tilt_gain_batch(q, math.radians(threshold_deg), out)
    return out


@numba.njit(cache=True)
def _horizontal_bias_var(x, P):
    """Mean variance (rad²/s²) of the gyro bias over the two body directions orthogonal to the
    vertical ``u_b = R_n2b·e_down``: ``(tr P_bg − u_bᵀ P_bg u_b) / 2``."""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    u0 = 2.0 * (qx * qz - qw * qy)
    u1 = 2.0 * (qy * qz + qw * qx)
    u2 = 1.0 - 2.0 * (qx * qx + qy * qy)
    u = (u0, u1, u2)
    tr = P[4, 4] + P[5, 5] + P[6, 6]
    quad = 0.0
    for i in range(3):
        for j in range(3):
            quad += u[i] * P[4 + i, 4 + j] * u[j]
    return 0.5 * (tr - quad)


@numba.njit(cache=True)
def _rotmat_b2n(qw, qx, qy, qz, r):
    """``r`` (9,) ← ``R_b2n(q)`` row-major."""
    r[0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    r[1] = 2.0 * (qx * qy - qw * qz)
    r[2] = 2.0 * (qx * qz + qw * qy)
    r[3] = 2.0 * (qx * qy + qw * qz)
    r[4] = 1.0 - 2.0 * (qx * qx + qz * qz)
    r[5] = 2.0 * (qy * qz - qw * qx)
    r[6] = 2.0 * (qx * qz - qw * qy)
    r[7] = 2.0 * (qy * qz + qw * qx)
    r[8] = 1.0 - 2.0 * (qx * qx + qy * qy)


@numba.njit(cache=True)
def _lowpass_nav_step(x, aux, accel, alpha, r):
    """One step of the two cascaded first-order low-passes (gain ``alpha``) of
    ``R_b2n(q̂)(f − b̂_a)`` and of ``R_b2n(q̂)`` (:func:`ikf_update_gravity_nav`); ``r`` (9,)
    is scratch."""
    _rotmat_b2n(x[0], x[1], x[2], x[3], r)
    f0, f1, f2 = accel[0] - x[10], accel[1] - x[11], accel[2] - x[12]
    for k in range(9):
        aux[AUX_LPR1 + k] += alpha * (r[k] - aux[AUX_LPR1 + k])
        aux[AUX_LPR2 + k] += alpha * (aux[AUX_LPR1 + k] - aux[AUX_LPR2 + k])
    for i in range(3):
        fn = r[3 * i] * f0 + r[3 * i + 1] * f1 + r[3 * i + 2] * f2
        aux[AUX_LP1 + i] += alpha * (fn - aux[AUX_LP1 + i])
        aux[AUX_LP2 + i] += alpha * (aux[AUX_LP1 + i] - aux[AUX_LP2 + i])


@numba.njit(cache=True)
def _lowpass_nav_follow(x, aux, q_before, ba_before, r):
    """Keep the low-passes consistent with this sample's corrections: the attitude correction
    ``Δ = q ∘ q_before*`` turns every NED vector (the specific force and the columns of R̄),
    and a bias change ``δb`` removes ``R̄·δb`` from the low-passed specific force; ``r`` (9,)
    is scratch."""
    aw, ax, ay, az = x[0], x[1], x[2], x[3]
    bw, bx, by, bz = q_before[0], -q_before[1], -q_before[2], -q_before[3]
    _rotmat_b2n(aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw, r)
    d0, d1, d2 = x[10] - ba_before[0], x[11] - ba_before[1], x[12] - ba_before[2]
    for f_at, r_at in ((AUX_LP1, AUX_LPR1), (AUX_LP2, AUX_LPR2)):
        v0 = aux[f_at] - (aux[r_at] * d0 + aux[r_at + 1] * d1 + aux[r_at + 2] * d2)
        v1 = aux[f_at + 1] - (aux[r_at + 3] * d0 + aux[r_at + 4] * d1 + aux[r_at + 5] * d2)
        v2 = aux[f_at + 2] - (aux[r_at + 6] * d0 + aux[r_at + 7] * d1 + aux[r_at + 8] * d2)
        for i in range(3):
            aux[f_at + i] = r[3 * i] * v0 + r[3 * i + 1] * v1 + r[3 * i + 2] * v2
        for c in range(3):
            v0, v1, v2 = aux[r_at + c], aux[r_at + 3 + c], aux[r_at + 6 + c]
            for i in range(3):
                aux[r_at + 3 * i + c] = r[3 * i] * v0 + r[3 * i + 1] * v1 + r[3 * i + 2] * v2


@numba.njit(cache=True)
def _filter_step(x, P, h, Ph, aux, det, mbuf, work, prm, mag_off, mag_w, t, gyro, accel,
                 mag_raw, out):
    """One sample of the full filter (IKF → EASR → HKF + MIM); writes ``out`` (OUT_SIZE,)."""
    dt = t - aux[AUX_T_PREV]
    if dt < 1e-5:
        dt = 1e-5
    elif dt > 0.5:
        dt = 0.5
    aux[AUX_T_PREV] = t
    flags = 0
    # --- calibrated field
    mx0 = mag_raw[0] - mag_off[0]
    my0 = mag_raw[1] - mag_off[1]
    mz0 = mag_raw[2] - mag_off[2]
    m = np.empty(3)
    for i in range(3):
        m[i] = mag_w[i, 0] * mx0 + mag_w[i, 1] * my0 + mag_w[i, 2] * mz0
    mag_ok = (m[0] == m[0]) and (m[1] == m[1]) and (m[2] == m[2])
    single = prm.single_gyro != 0.0
    if single:  # only the vertical gyro exists: the other axes are ignored (may be NaN)
        g_in = np.empty(3)
        g_in[0] = 0.0
        g_in[1] = 0.0
        g_in[2] = gyro[2]
        gyro = g_in
    # --- motion statistics (EMA) and adaptive noise
    alpha = dt / (prm.tau_motion + dt)
    gj2 = 0.0
    aj2 = 0.0
    for i in range(3):
        dg = (gyro[i] - aux[AUX_GYRO_PREV + i]) / dt
        da = (accel[i] - aux[AUX_ACCEL_PREV + i]) / dt
        gj2 += dg * dg
        aj2 += da * da
        aux[AUX_GYRO_PREV + i] = gyro[i]
        aux[AUX_ACCEL_PREV + i] = accel[i]
        # running mean / variance per axis
        dgm = gyro[i] - aux[AUX_GYRO_MEAN + i]
        aux[AUX_GYRO_MEAN + i] += alpha * dgm
        aux[AUX_GYRO_VAR + i] = (1.0 - alpha) * (aux[AUX_GYRO_VAR + i] + alpha * dgm * dgm)
        dam = accel[i] - aux[AUX_ACCEL_MEAN + i]
        aux[AUX_ACCEL_MEAN + i] += alpha * dam
        aux[AUX_ACCEL_VAR + i] = (1.0 - alpha) * (aux[AUX_ACCEL_VAR + i] + alpha * dam * dam)
    aux[AUX_GYRO_JERK2] += alpha * (gj2 - aux[AUX_GYRO_JERK2])
    aux[AUX_ACCEL_JERK2] += alpha * (aj2 - aux[AUX_ACCEL_JERK2])
    # the white sensor noise alone produces a jerk of ≈ √(2·3)·σ/Ts: remove it
    gyro_r = prm.gyro_r / dt
    gj_noise = 6.0 * gyro_r / (dt * dt)
    aj_noise = 6.0 * prm.accel_r / (dt * dt)
    gj = math.sqrt(max(aux[AUX_GYRO_JERK2] - gj_noise, 0.0) / 3.0)
    aj = math.sqrt(max(aux[AUX_ACCEL_JERK2] - aj_noise, 0.0) / 3.0)
    sig_w = max(prm.sig_w, prm.rate_jerk_gain * gj * math.sqrt(dt / (2.0 * prm.beta_w)))
    sig_a = max(prm.sig_a, prm.accel_jerk_gain * aj * math.sqrt(dt / (2.0 * prm.beta_a)))
    # sustained accelerations (a car) have little jerk but change |f|: a horizontal a_h raises
    # |f| by ≈ a_h²/(2g), a vertical one by a_v ⇒ σ_a ≥ gain·(√(2g·|Δ|) + |Δ|), Δ = EMA(|f|) − g
    fnorm = math.sqrt(accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2])
    aux[AUX_FNORM] += alpha * (fnorm - aux[AUX_FNORM])
    dnorm = abs(aux[AUX_FNORM] - prm.gravity)
    sig_norm = prm.accel_norm_gain * (math.sqrt(2.0 * prm.gravity * dnorm) + dnorm)
    if sig_norm > sig_a:
        sig_a = sig_norm
    if sig_a > prm.sig_a_max:
        sig_a = prm.sig_a_max
    gmax = max(aux[AUX_GYRO_VAR], max(aux[AUX_GYRO_VAR + 1], aux[AUX_GYRO_VAR + 2]))
    amax = max(aux[AUX_ACCEL_VAR], max(aux[AUX_ACCEL_VAR + 1], aux[AUX_ACCEL_VAR + 2]))
    anorm = math.sqrt(aux[AUX_ACCEL_MEAN] ** 2 + aux[AUX_ACCEL_MEAN + 1] ** 2
                      + aux[AUX_ACCEL_MEAN + 2] ** 2)
    # a smooth constant-rate turn has no rate variance: also require a small mean rate
    # (gyro mean minus the bias estimate)
    wm2 = 0.0
    for i in range(3):
        d = aux[AUX_GYRO_MEAN + i] - x[4 + i]
        wm2 += d * d
    at_rest = (gmax < prm.rest_gyro_var / dt and amax < prm.rest_accel_var
               and abs(anorm - prm.gravity) < prm.rest_norm_tol
               and wm2 < prm.rest_rate_max * prm.rest_rate_max)
    if at_rest:
        flags |= FLAG_AT_REST
    elif sig_a < prm.sig_a_motion:
        sig_a = prm.sig_a_motion
    # --- IKF
    sig_bg = prm.sig_bg if at_rest else prm.sig_bg * prm.bg_motion
    ikf_predict(x, P, dt, prm.beta_bg, sig_bg, prm.beta_w, sig_w, prm.beta_ba, prm.sig_ba,
                prm.beta_a, sig_a, work)
    ikf_update_gyro(x, P, gyro, gyro_r, not single, not single, True, work)
    if at_rest and prm.zupt != 0.0:
        for i in range(3):
            ikf_update_rate_keep_heading(x, P, i, 0.0, prm.zupt_r, work)
    # interference state from the previous sample gates the mag-derived rates
    interf_prev = aux[AUX_INTERF_PREV] != 0.0
    if single and mag_ok:
        nw = mbuf.shape[0]
        k = int(aux[AUX_MBUF_NEXT])
        for i in range(3):
            mbuf[k, i] = m[i]
        mbuf[k, 3] = gyro[2] - x[6]  # vertical rate, averaged over the same window below
        aux[AUX_MBUF_NEXT] = (k + 1) % nw
        if aux[AUX_MBUF_COUNT] < nw:
            aux[AUX_MBUF_COUNT] += 1.0
        if aux[AUX_MBUF_COUNT] >= nw and not interf_prev:
            c = 0.5 * (nw - 1)
            den = nw * (nw * nw - 1.0) / 12.0
            slope = np.zeros(3)
            mean = np.zeros(4)
            for j in range(nw):
                idx = (int(aux[AUX_MBUF_NEXT]) + j) % nw  # oldest first
                wgt = j - c
                for i in range(3):
                    slope[i] += wgt * mbuf[idx, i]
                for i in range(4):
                    mean[i] += mbuf[idx, i]
            for i in range(3):
                slope[i] /= den * dt
            for i in range(4):
                mean[i] /= nw
            mn = math.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2)
            if abs(mean[2]) >= prm.sg_min_mz * mn and mn > 0.0:
                # field, its derivative and ω_z all refer to the window centre (lag-consistent)
                wz = mean[3]
                # ṁ = m × ω (field constant in NED): eq. 4.26–4.28
                wx_m = (slope[1] + mean[0] * wz) / mean[2]
                wy_m = (mean[1] * wz - slope[0]) / mean[2]
                ikf_update_rate(x, P, 0, wx_m, prm.sg_r, work)
                ikf_update_rate(x, P, 1, wy_m, prm.sg_r, work)
                flags |= FLAG_MAG_RATES_USED
    ikf_propagate_quat(x, P, dt, prm.quat_q, work)
    lowpass = prm.lp_tau > 0.0
    lp_scratch = aux[AUX_SCRATCH:AUX_SCRATCH + 16]
    if lowpass:
        for i in range(4):
            lp_scratch[9 + i] = x[i]
        for i in range(3):
            lp_scratch[13 + i] = x[10 + i]
        _lowpass_nav_step(x, aux, accel, dt / (prm.lp_tau + dt), lp_scratch)
    if lowpass and not at_rest and aux[AUX_TILT_VAR] <= prm.lp_max_tilt_var \
            and _horizontal_bias_var(x, P) <= prm.lp_max_bias_var:
        ikf_update_gravity_nav(x, P, aux[AUX_LP2:AUX_LP2 + 3], aux[AUX_LPR2:AUX_LPR2 + 9],
                               prm.lp_r, work)
    else:
        ikf_update_accel(x, P, accel, prm.gravity, prm.accel_r, prm.tilt_only != 0.0, work)
    ikf_update_norm(x, P, prm.norm_r, work)
    if prm.decouple != 0.0:
        ikf_decouple_heading(x, P, work)
    if lowpass:
        _lowpass_nav_follow(x, aux, lp_scratch[9:13], lp_scratch[13:16], lp_scratch)
    # --- EASR on the IKF attitude
    roll, pitch, psi_ikf, active, _ = easr_euler_scalar(x[0], x[1], x[2], x[3], prm.easr_th)
    if active:
        flags |= FLAG_EASR_ACTIVE
    dpsi = psi_ikf - aux[AUX_IKF_HEADING_PREV]
    dpsi = (dpsi + math.pi) % (2.0 * math.pi) - math.pi
    aux[AUX_IKF_HEADING_UNWRAPPED] += dpsi
    aux[AUX_IKF_HEADING_PREV] = psi_ikf
    # --- field in NED with the IKF attitude: magnitude, dip, azimuth
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    mn_n = (1.0 - 2.0 * (qy * qy + qz * qz)) * m[0] + 2.0 * (qx * qy - qw * qz) * m[1] \
        + 2.0 * (qx * qz + qw * qy) * m[2]
    mn_e = 2.0 * (qx * qy + qw * qz) * m[0] + (1.0 - 2.0 * (qx * qx + qz * qz)) * m[1] \
        + 2.0 * (qy * qz - qw * qx) * m[2]
    mn_d = 2.0 * (qx * qz - qw * qy) * m[0] + 2.0 * (qy * qz + qw * qx) * m[1] \
        + (1.0 - 2.0 * (qx * qx + qy * qy)) * m[2]
    mag_heading = math.nan
    turning = False
    ratio = math.nan
    dip = math.nan
    interf = False
    if mag_ok:
        norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        ratio = norm / prm.ref_field
        dip = math.atan2(mn_d, math.sqrt(mn_n * mn_n + mn_e * mn_e))
        interf = interference_step(det, dt, ratio, dip, prm.ref_dip, prm.det_ratio_tol,
                                   prm.det_dip_tol, prm.det_tau, prm.det_release)
        az = math.atan2(mn_e, mn_n)
        mag_heading = psi_ikf - az + prm.decl
        # field-turn trigger on the unwrapped field azimuth in the IKF frame
        if aux[AUX_AZ_INIT] == 0.0:
            aux[AUX_AZ_INIT] = 1.0
            aux[AUX_AZ_PREV] = az
            aux[AUX_AZ_UNWRAPPED] = az
            aux[AUX_AZ_FAST] = az
            aux[AUX_AZ_SLOW] = az
            aux[AUX_AZ_SPREAD2] = prm.turn_tol * prm.turn_tol / (prm.turn_k * prm.turn_k)
        d_az = (az - aux[AUX_AZ_PREV] + math.pi) % (2.0 * math.pi) - math.pi
        aux[AUX_AZ_PREV] = az
        aux[AUX_AZ_UNWRAPPED] += d_az
        aux[AUX_AZ_FAST] += dt / (prm.turn_fast + dt) * (aux[AUX_AZ_UNWRAPPED] - aux[AUX_AZ_FAST])
        aux[AUX_AZ_SLOW] += dt / (prm.turn_slow + dt) * (aux[AUX_AZ_UNWRAPPED] - aux[AUX_AZ_SLOW])
        dev_az = aux[AUX_AZ_FAST] - aux[AUX_AZ_SLOW]
        tol = max(prm.turn_tol, prm.turn_k * math.sqrt(aux[AUX_AZ_SPREAD2]))
        turning = abs(dev_az) > tol
        if not turning:
            aux[AUX_AZ_SPREAD2] += dt / (prm.turn_spread_tau + dt) * (
                dev_az * dev_az - aux[AUX_AZ_SPREAD2])
        mag_heading = (mag_heading + math.pi) % (2.0 * math.pi) - math.pi
    if interf:
        flags |= FLAG_INTERFERENCE
    # --- HKF
    hkf_predict(h, Ph, dt, prm.q_psi, prm.q_sf, prm.beta_rate, prm.sig_rate, prm.beta_pert,
                prm.sig_pert)
    hkf_update_ikf(h, Ph, aux[AUX_IKF_HEADING_UNWRAPPED], aux[AUX_PSI_REF], prm.r_ikf, work)
    tilt_var = _tilt_var(x, P)
    aux[AUX_TILT_VAR] = tilt_var
    z = math.nan
    if mag_ok and not interf:
        if interf_prev:
            hkf_reset_perturbation(h, Ph, prm.sig_pert)
        tan_dip = math.tan(prm.ref_dip)
        sig_motion = prm.mag_motion * sig_a
        r_mag = prm.mag_r_base + tan_dip * tan_dip * tilt_var + sig_motion * sig_motion
        # normalised innovation before the update, its low-pass, gate with hysteresis
        nu = mag_heading - (h[0] + h[4])
        nu = (nu + math.pi) % (2.0 * math.pi) - math.pi
        s_nu = Ph[0, 0] + 2.0 * Ph[0, 4] + Ph[4, 4] + r_mag
        z = nu / math.sqrt(s_nu)
        a_z = dt / (prm.innov_tau + dt)
        aux[AUX_Z_LOWPASS] += a_z * (z - aux[AUX_Z_LOWPASS])
        suspect = aux[AUX_MAG_SUSPECT] != 0.0
        # the field-turn trigger acts on its rising edge only: a noisy azimuth (near the EASR
        # threshold) that keeps it raised must not hold the magnetometer out for good
        turn_edge = turning and aux[AUX_TURN_PREV] == 0.0
        if turn_edge or abs(z) > prm.gate:
            suspect = True
            aux[AUX_MAG_CLEAN_TIME] = 0.0
        elif suspect:
            if abs(aux[AUX_Z_LOWPASS]) < prm.release_sigma:
                aux[AUX_MAG_CLEAN_TIME] += dt
                if aux[AUX_MAG_CLEAN_TIME] >= prm.release_s:
                    suspect = False
            else:
                aux[AUX_MAG_CLEAN_TIME] = 0.0
        aux[AUX_MAG_SUSPECT] = 1.0 if suspect else 0.0
        if suspect:
            aux[AUX_GATE_TIME] += dt
            flags |= FLAG_MAG_REJECTED
            if aux[AUX_GATE_TIME] > prm.gate_timeout:
                # persistent disagreement with a clean-looking field: the filter admits its own
                # heading may be wrong — inflate the IKF-heading bias variance by ν² so the gate
                # reopens (ψ inherits it through the next IKF-heading update), and its drift rate
                # by (ν/timeout)²: a wrong drift rate would otherwise pull it away again
                Ph[2, 2] += nu * nu
                Ph[3, 3] += (nu / prm.gate_timeout) ** 2
                aux[AUX_GATE_TIME] = 0.0
        else:
            hkf_update_mag(h, Ph, mag_heading, r_mag, prm.gate, prm.soft_gate, False, work)
            aux[AUX_GATE_TIME] = 0.0
            flags |= FLAG_MAG_TRUSTED
    aux[AUX_INTERF_PREV] = 1.0 if interf else 0.0
    aux[AUX_TURN_PREV] = 1.0 if turning else 0.0
    # --- outputs
    psi = (h[0] + math.pi) % (2.0 * math.pi) - math.pi
    out[OUT_HEADING] = psi
    # σ of the output heading: the HKF's, plus the EASR heading's sensitivity to the IKF tilt
    # error (∂ψ/∂tilt grows as 1/cos θ towards the threshold: ≈ 2 at a virtual pitch of 60°)
    g2 = _heading_tilt_gain2(qw, qx, qy, qz, prm.easr_th, psi_ikf)
    out[OUT_HEADING_SIGMA] = math.sqrt(max(Ph[0, 0], 0.0) + prm.tilt_sigma_factor ** 2
                                       * g2 * max(tilt_var, 0.0))
    out[OUT_IKF_HEADING] = psi_ikf
    out[OUT_MAG_HEADING] = mag_heading
    delta = 0.5 * (psi - psi_ikf)
    cw, sz = math.cos(delta), math.sin(delta)
    # q_filter = qz(ψ − ψ_ikf) ∘ q_ikf (rotation about the NED down axis)
    out[OUT_QUAT] = cw * qw - sz * qz
    out[OUT_QUAT + 1] = cw * qx - sz * qy
    out[OUT_QUAT + 2] = cw * qy + sz * qx
    out[OUT_QUAT + 3] = cw * qz + sz * qw
    for i in range(4):
        out[OUT_IKF_QUAT + i] = x[i]
    for i in range(3):
        out[OUT_GYRO_BIAS + i] = x[4 + i]
    out[OUT_FLAGS] = flags
    out[OUT_FIELD_RATIO] = ratio
    out[OUT_DIP] = dip
    out[OUT_ROLL] = roll
    out[OUT_PITCH] = pitch
    out[OUT_HKF_BIAS] = h[2]
    out[OUT_HKF_BIAS_RATE] = h[3]
    out[OUT_HKF_SF] = h[1]
    out[OUT_HKF_PERT] = h[4]
    out[OUT_TILT_SIGMA] = math.sqrt(max(tilt_var, 0.0))
    out[OUT_MAG_INNOV] = z


@numba.njit(cache=True, nogil=True)
def _filter_batch(x, P, h, Ph, aux, det, mbuf, work, prm, mag_off, mag_w, t, gyro, accel, mag,
                  out, start):
    for k in range(start, t.shape[0]):
        _filter_step(x, P, h, Ph, aux, det, mbuf, work, prm, mag_off, mag_w, t[k], gyro[k],
                     accel[k], mag[k], out[k])


# --------------------------------------------------------------------------------------------
# initialisation (static or in motion, §5.3.4)
# --------------------------------------------------------------------------------------------
class _Init(NamedTuple):
    quat_wxyz: np.ndarray
    sig_att_rad: np.ndarray
    gyro_bias_frd_radps: np.ndarray
    sig_gyro_bias_radps: np.ndarray
    rate_frd_radps: np.ndarray
    ref_field_T: float
    ref_dip_rad: float
    static: bool
    heading_sigma_rad: float
    gyro_mean: np.ndarray
    gyro_var: np.ndarray
    accel_mean: np.ndarray
    accel_var: np.ndarray


def _calibrate_mag(mag_frd_T, s: Settings) -> np.ndarray:
    w = np.asarray(s.mag_soft_iron_correction, dtype=float).reshape(3, 3)
    return (np.asarray(mag_frd_T, dtype=float) - np.asarray(s.mag_hard_iron_frd_T)) @ w.T


def _skew(v):
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _window_gyro_bias(t, gyro, accel, mag_cal, s: Settings):
    """Gyro bias over an in-motion init window (our addition to §5.3.4).

    Gravity and the field are constant in the start frame; a bias b makes the gyro-rotated
    samples drift: ``R_k f_k ≈ g₀ − [g₀]× A_k b``, ``R_k m_k ≈ m₀ − [m₀]× A_k b`` with
    ``A_k = Σ_{j≤k} R_j Ts`` (first order). Weighted linear least squares (weights from the
    residual scatter; the field, 0.2 % noise, observes the axes normal to it quickly, gravity
    the rest), two Gauss–Newton passes. Returns (bias, σ) with σ from the normal equations,
    floored and capped by the prior ``gyro_bias_init_sigma_radps``.
    """
    bias = np.zeros(3)
    dt = np.diff(t, prepend=t[0])
    cov = np.eye(3) * s.gyro_bias_init_sigma_radps**2
    for _ in range(2):
        q_rel = integrate_gyro(t, gyro, np.array([1.0, 0.0, 0.0, 0.0]), bias)
        rot = quat_to_rotmat(q_rel)
        a_k = np.cumsum(rot * dt[:, None, None], axis=0)
        rows, rhs, wts = [], [], []
        for vec in (accel, mag_cal):
            v0 = quat_rotate(q_rel, vec)
            mean = v0.mean(axis=0)
            res = v0 - mean
            sig = max(float(np.sqrt(np.mean(np.sum(res**2, axis=1)) / 3.0)),
                      1e-6 * float(np.linalg.norm(mean)))
            jac = -_skew(mean) @ a_k  # (n, 3, 3)
            jac = jac - jac.mean(axis=0)  # the mean is estimated too
            rows.append(jac.reshape(-1, 3))
            rhs.append(res.reshape(-1))
            wts.append(np.full(res.size, 1.0 / sig**2))
        h = np.concatenate(rows)
        z = np.concatenate(rhs)
        w = np.concatenate(wts)
        # correlated residuals: deflate the information by the samples per correlation time
        n_corr = max(1.0, s.init_accel_correlation_s / max(float(np.median(dt[1:])), 1e-4))
        info = (h.T * w) @ h / n_corr + np.eye(3) / s.gyro_bias_init_sigma_radps**2
        step = np.linalg.solve(info, (h.T * w) @ z / n_corr)
        bias = bias + step
        cov = np.linalg.inv(info)
    sig = np.sqrt(np.diag(cov))
    limit = s.gyro_bias_init_sigma_radps
    bias = np.clip(bias, -3.0 * limit, 3.0 * limit)
    return bias, np.clip(sig, 0.02 * DEG, limit)


def _initialise(t, gyro, accel, mag_cal, s: Settings) -> _Init:
    """Static or in-motion alignment over the init window (§5.3.4).

    The gyro gives the relative attitude of every window sample w.r.t. the first one; the
    specific force and the field are rotated into that first frame and averaged (the user
    acceleration averages out, the field is constant in NED), then levelled and tilt-compensated
    (eq. 3.16/3.17, §4.2). The initial covariance comes from the variance of the rotated signals
    (N_eff independent samples) plus the unknown-bias drift over the window.
    """
    g_std = gyro.std(axis=0)
    a_std = accel.std(axis=0)
    static = bool(
        g_std.max() < s.rest_gyro_noise_factor * s.gyro_noise_density_radps_rthz / math.sqrt(
            max(float(np.median(np.diff(t))) if t.size > 1 else 0.01, 1e-4))
        and a_std.max() < s.rest_accel_std_mps2
        and abs(np.linalg.norm(accel.mean(axis=0)) - s.gravity_mps2) < s.rest_accel_norm_tol_mps2
    )
    n = t.size
    duration = float(t[-1] - t[0]) if n > 1 else 0.0
    if static:
        bias = gyro.mean(axis=0)
        sig_bias = np.maximum(g_std / math.sqrt(n), 0.01 * DEG)
    else:
        bias = np.zeros(3)
        sig_bias = np.full(3, s.gyro_bias_init_sigma_radps)
        if s.init_estimate_gyro_bias and n > 10:
            bias, sig_bias = _window_gyro_bias(t, gyro, accel, mag_cal, s)
    q_rel = integrate_gyro(t, gyro, np.array([1.0, 0.0, 0.0, 0.0]), bias)
    f0 = quat_rotate(q_rel, accel)
    m0 = quat_rotate(q_rel, mag_cal)
    f_mean = f0.mean(axis=0)
    m_mean = m0.mean(axis=0)
    q_start = initial_attitude_quat(f_mean, m_mean, s.declination_deg * DEG)
    q_end = quat_multiply(q_start, q_rel[-1])
    n_eff = max(1.0, duration / s.init_accel_correlation_s) if not static else float(n)
    f_sig = float(np.sqrt(np.mean(f0.var(axis=0))))
    tilt = math.atan(f_sig / s.gravity_mps2 / math.sqrt(n_eff))
    tilt = math.hypot(tilt, 0.0 if static else s.gyro_bias_init_sigma_radps * duration)
    tilt = min(max(tilt, 0.2 * DEG), 15.0 * DEG)
    m_ned = quat_rotate(q_start, m_mean)
    dip = math.atan2(m_ned[2], math.hypot(m_ned[0], m_ned[1]))
    ref_dip = dip if math.isnan(s.reference_dip_deg) else s.reference_dip_deg * DEG
    norms = np.linalg.norm(mag_cal, axis=1)
    ref_field = float(norms.mean()) if math.isnan(s.reference_field_T) else s.reference_field_T
    h_mag = math.hypot(m_ned[0], m_ned[1])
    m_sig = float(np.sqrt(np.mean(m0.var(axis=0))))
    sig_head = math.sqrt(
        (s.mag_noise_deg * DEG) ** 2
        + (math.tan(ref_dip) * tilt) ** 2
        + (m_sig / max(h_mag, 1e-30)) ** 2 / n_eff
    )
    sig_att = np.array([tilt, tilt, sig_head])
    return _Init(
        quat_wxyz=q_end / np.linalg.norm(q_end),
        sig_att_rad=sig_att,
        gyro_bias_frd_radps=bias,
        sig_gyro_bias_radps=sig_bias,
        rate_frd_radps=gyro[-1] - bias,
        ref_field_T=ref_field,
        ref_dip_rad=ref_dip,
        static=static,
        heading_sigma_rad=sig_head,
        gyro_mean=gyro.mean(axis=0),
        gyro_var=gyro.var(axis=0),
        accel_mean=accel.mean(axis=0),
        accel_var=accel.var(axis=0),
    )


# --------------------------------------------------------------------------------------------
# explicit structures
# --------------------------------------------------------------------------------------------
@dataclass
class Flags:
    """Per-sample flags of the filter."""

    initialised: bool = False
    interference_detected: bool = False
    """Field magnitude or dip disagrees with the reference (MIM active)."""
    mag_trusted: bool = False
    """The magnetic heading was used by the HKF at this sample."""
    mag_rejected: bool = False
    """Field looked clean but the magnetic innovation failed the χ² gate."""
    easr_active: bool = False
    """|pitch| above the EASR threshold: heading from the virtual frame."""
    at_rest: bool = False
    mag_rates_used: bool = False
    """Single-gyro design: the x/y rates from the magnetometer were used."""

    @classmethod
    def from_bits(cls, bits: int, initialised: bool = True) -> Flags:
        return cls(
            initialised=initialised,
            interference_detected=bool(bits & FLAG_INTERFERENCE),
            mag_trusted=bool(bits & FLAG_MAG_TRUSTED),
            mag_rejected=bool(bits & FLAG_MAG_REJECTED),
            easr_active=bool(bits & FLAG_EASR_ACTIVE),
            at_rest=bool(bits & FLAG_AT_REST),
            mag_rates_used=bool(bits & FLAG_MAG_RATES_USED),
        )


@dataclass
class State:
    """Internal estimates and σ (inspection/logging); copies, not views."""

    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    """IKF attitude body(FRD)→NED."""
    gyro_bias_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_sigma_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rate_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_bias_frd_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    user_accel_frd_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    heading_rad: float = 0.0
    """HKF true heading, unwrapped."""
    heading_sigma_rad: float = 0.0
    ikf_heading_scale_factor: float = 0.0
    ikf_heading_bias_rad: float = 0.0
    ikf_heading_bias_rate_radps: float = 0.0
    mag_perturbation_rad: float = 0.0
    reference_field_T: float = float("nan")
    reference_dip_rad: float = float("nan")


class Output(NamedTuple):
    """Result of one :meth:`AttitudeFilter.update` (NaN before initialisation)."""

    heading_deg: float
    heading_sigma_deg: float
    quat_wxyz: np.ndarray
    flags: Flags


class AttitudeResult(NamedTuple):
    """Batch result over N samples (NaN before initialisation). Angles in degrees."""

    heading_deg: np.ndarray
    """Filter device heading (EASR definition), [−180, 180)."""
    heading_sigma_deg: np.ndarray
    ikf_heading_deg: np.ndarray
    """EASR heading of the IKF attitude alone (drifts)."""
    mag_heading_deg: np.ndarray
    """Magnetic heading in the same virtual frame (tilt from the IKF)."""
    quat_wxyz: np.ndarray
    """Filter attitude (N, 4): IKF tilt with the HKF heading."""
    ikf_quat_wxyz: np.ndarray
    roll_deg: np.ndarray
    """EASR roll/pitch of the IKF attitude."""
    pitch_deg: np.ndarray
    gyro_bias_frd_radps: np.ndarray
    tilt_sigma_deg: np.ndarray
    field_ratio: np.ndarray
    dip_deg: np.ndarray
    ikf_heading_bias_deg: np.ndarray
    ikf_heading_bias_rate_degps: np.ndarray
    ikf_heading_scale_factor: np.ndarray
    mag_perturbation_deg: np.ndarray
    mag_innovation_normalised: np.ndarray
    initialised: np.ndarray
    interference_detected: np.ndarray
    mag_trusted: np.ndarray
    mag_rejected: np.ndarray
    easr_active: np.ndarray
    at_rest: np.ndarray
    mag_rates_used: np.ndarray
    init_index: int
    init_quat_wxyz: np.ndarray
    static_init: bool
    static_gyro_bias_frd_radps: np.ndarray
    reference_field_T: float
    reference_dip_deg: float


class _Core:
    """Arrays of the compiled filter (shared by the streaming and batch paths)."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.x = np.zeros(16)
        self.P = np.zeros((16, 16))
        self.h = np.zeros(5)
        self.Ph = np.zeros((5, 5))
        self.aux = np.zeros(AUX_SIZE)
        self.det = np.zeros(DETECTOR_STATE_SIZE)
        self.mbuf = np.zeros((max(3, int(settings.single_gyro_window_samples)), 4))
        self.work = np.zeros(16)
        self.mag_off = np.asarray(settings.mag_hard_iron_frd_T, dtype=float).copy()
        self.mag_w = np.asarray(settings.mag_soft_iron_correction, float).reshape(3, 3).copy()
        self.prm: _Params | None = None
        self.init: _Init | None = None

    def start(self, t, gyro, accel, mag_raw):
        s = self.settings
        init = _initialise(t, gyro, accel, _calibrate_mag(mag_raw, s), s)
        self.init = init
        dt0 = float(np.median(np.diff(t))) if t.size > 1 else 0.01
        self.prm = _params(s, init.ref_field_T, init.ref_dip_rad)
        sig_bg = init.sig_gyro_bias_radps
        ikf_init(self.x, self.P, init.quat_wxyz, init.sig_att_rad, init.gyro_bias_frd_radps,
                 sig_bg, init.rate_frd_radps, s.gyro_noise_density_radps_rthz / math.sqrt(dt0),
                 s.accel_bias_init_sigma_mps2,
                 s.user_accel_sigma_max_mps2 if not init.static else s.user_accel_sigma_mps2)
        _, _, psi, _, _ = easr_euler_scalar(*init.quat_wxyz, s.easr_threshold_deg * DEG)
        rate_sig = (0.05 if init.static else s.heading_bias_rate_init_sigma_degps) * DEG
        hkf_init(self.h, self.Ph, psi, init.heading_sigma_rad, s.ikf_sf_init_sigma, rate_sig,
                 s.mag_perturbation_sigma_deg * DEG)
        a = self.aux
        a[AUX_T_PREV] = t[-1]
        a[AUX_IKF_HEADING_PREV] = psi
        a[AUX_IKF_HEADING_UNWRAPPED] = 0.0
        a[AUX_PSI_REF] = psi
        a[AUX_GYRO_PREV:AUX_GYRO_PREV + 3] = gyro[-1]
        a[AUX_ACCEL_PREV:AUX_ACCEL_PREV + 3] = accel[-1]
        a[AUX_GYRO_MEAN:AUX_GYRO_MEAN + 3] = init.gyro_mean
        a[AUX_GYRO_VAR:AUX_GYRO_VAR + 3] = init.gyro_var
        a[AUX_ACCEL_MEAN:AUX_ACCEL_MEAN + 3] = init.accel_mean
        a[AUX_ACCEL_VAR:AUX_ACCEL_VAR + 3] = init.accel_var
        a[AUX_FNORM] = float(np.linalg.norm(accel, axis=1).mean())
        a[AUX_TILT_VAR] = math.inf  # until the first step has computed it
        f0_ned = quat_rotate(init.quat_wxyz, init.accel_mean)
        r0 = quat_to_rotmat(init.quat_wxyz).ravel()
        for lp_f, lp_r in ((AUX_LP1, AUX_LPR1), (AUX_LP2, AUX_LPR2)):
            a[lp_f:lp_f + 3] = f0_ned
            a[lp_r:lp_r + 9] = r0
        if t.size > 1:
            dt = float(np.median(np.diff(t)))
            gj = np.diff(gyro, axis=0) / dt
            aj = np.diff(accel, axis=0) / dt
            a[AUX_GYRO_JERK2] = float(np.mean(np.sum(gj * gj, axis=1)))
            a[AUX_ACCEL_JERK2] = float(np.mean(np.sum(aj * aj, axis=1)))

    def state(self) -> State:
        x, P, h, Ph = self.x, self.P, self.h, self.Ph
        init = self.init
        return State(
            quat_wxyz=x[0:4].copy(),
            gyro_bias_frd_radps=x[4:7].copy(),
            gyro_bias_sigma_frd_radps=np.sqrt(np.diag(P)[4:7]),
            rate_frd_radps=x[7:10].copy(),
            accel_bias_frd_mps2=x[10:13].copy(),
            user_accel_frd_mps2=x[13:16].copy(),
            heading_rad=float(h[0]),
            heading_sigma_rad=float(math.sqrt(max(Ph[0, 0], 0.0))),
            ikf_heading_scale_factor=float(h[1]),
            ikf_heading_bias_rad=float(h[2]),
            ikf_heading_bias_rate_radps=float(h[3]),
            mag_perturbation_rad=float(h[4]),
            reference_field_T=float("nan") if init is None else init.ref_field_T,
            reference_dip_rad=float("nan") if init is None else init.ref_dip_rad,
        )


class AttitudeFilter:
    """Streaming drift-free attitude filter (one :meth:`update` per IMU sample)."""

    def __init__(self, settings: Settings | None = None):
        self.settings = settings or Settings()
        self._core = _Core(self.settings)
        self._buf: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._out = np.zeros(OUT_SIZE)
        self._initialised = False

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def state(self) -> State:
        return self._core.state()

    def set_mag_calibration(self, hard_iron_frd_T, soft_iron_correction,
                            reference_field_T: float | None = None,
                            reference_dip_deg: float | None = None) -> None:
        """Calibrate the field from the next sample on: ``m = W·(m_raw − b)`` with the hard iron
        ``b`` (T, FRD) and soft-iron correction ``W`` (3×3), optionally with a new reference
        magnitude (T) and dip (deg). Live, a calibration turn is known only once it is over;
        the heading filter then converges to the calibrated magnetic heading."""
        b = np.asarray(hard_iron_frd_T, float).reshape(3)
        w = np.asarray(soft_iron_correction, float).reshape(3, 3)
        self._change(mag_hard_iron_frd_T=tuple(b), mag_soft_iron_correction=tuple(w.ravel()))
        c = self._core
        changed = not (np.array_equal(c.mag_off, b) and np.array_equal(c.mag_w, w))
        c.mag_off[:] = b
        c.mag_w[:] = w
        if changed and self._initialised:
            # the magnetic heading the HKF converged to has moved: its IKF-heading bias is
            # uncertain again (else the χ² gate holds the corrected heading out until the
            # gate timeout), and the magnetic perturbation state restarts
            c.Ph[2, 2] += (self.settings.mag_recalibration_sigma_deg * DEG) ** 2
            hkf_reset_perturbation(c.h, c.Ph, self.settings.mag_perturbation_sigma_deg * DEG)
        if reference_field_T is not None or reference_dip_deg is not None:
            p = self.settings
            self.set_reference(p.declination_deg, p.reference_field_T if reference_field_T
                               is None else reference_field_T, p.reference_dip_deg if
                               reference_dip_deg is None else reference_dip_deg, p.gravity_mps2)

    def set_reference(self, declination_deg: float, field_T: float, dip_deg: float,
                      gravity_mps2: float) -> None:
        """Use a site's declination (deg), field magnitude (T), dip (deg, positive down) and
        gravity (m/s²) from the next sample on (live: the WMM once the first fix is known)."""
        self._change(declination_deg=float(declination_deg), reference_field_T=float(field_T),
                     reference_dip_deg=float(dip_deg), gravity_mps2=float(gravity_mps2))
        c = self._core
        if c.prm is not None:
            c.prm = c.prm._replace(decl=float(declination_deg) * DEG, ref_field=float(field_T),
                                   ref_dip=float(dip_deg) * DEG, gravity=float(gravity_mps2))

    def _change(self, **changes) -> None:
        self.settings = replace(self.settings, **changes)
        self._core.settings = self.settings

    def update(self, t_s: float, gyro_frd_radps, accel_frd_mps2, mag_frd_T) -> Output:
        """Process one sample. Returns heading (deg, [−180, 180)), σ (deg), attitude, flags."""
        gyro = np.asarray(gyro_frd_radps, dtype=float)
        if self.settings.single_gyro:
            gyro = np.array([0.0, 0.0, gyro[2]])
        accel = np.asarray(accel_frd_mps2, dtype=float)
        mag = np.asarray(mag_frd_T, dtype=float)
        if not self._initialised:
            self._buf.append((float(t_s), gyro, accel, mag))
            if self._buf[-1][0] - self._buf[0][0] < self.settings.init_window_s:
                nan = float("nan")
                return Output(nan, nan, np.full(4, nan), Flags())
            t = np.array([b[0] for b in self._buf])
            self._core.start(
                t,
                np.array([b[1] for b in self._buf]),
                np.array([b[2] for b in self._buf]),
                np.array([b[3] for b in self._buf]),
            )
            self._buf.clear()
            self._initialised = True
            c = self._core
            psi = c.h[0]
            return Output(
                float(np.degrees((psi + math.pi) % (2 * math.pi) - math.pi)),
                float(np.degrees(math.sqrt(c.Ph[0, 0]))),
                c.x[0:4].copy(),
                Flags(initialised=True, at_rest=c.init.static),
            )
        c = self._core
        _filter_step(c.x, c.P, c.h, c.Ph, c.aux, c.det, c.mbuf, c.work, c.prm, c.mag_off,
                     c.mag_w, float(t_s), gyro, accel, mag, self._out)
        o = self._out
        return Output(
            float(np.degrees(o[OUT_HEADING])),
            float(np.degrees(o[OUT_HEADING_SIGMA])),
            o[OUT_QUAT:OUT_QUAT + 4].copy(),
            Flags.from_bits(int(o[OUT_FLAGS])),
        )


def run_attitude_filter(
    t_s, gyro_frd_radps, accel_frd_mps2, mag_frd_T, settings: Settings | None = None
) -> AttitudeResult:
    """Batch (compiled) filter over arrays (N,), (N, 3)×3; same results as the streaming path."""
    s = settings or Settings()
    t = np.ascontiguousarray(t_s, dtype=float)
    gyro = np.ascontiguousarray(gyro_frd_radps, dtype=float)
    if s.single_gyro:
        gyro = gyro.copy()
        gyro[:, :2] = 0.0
    accel = np.ascontiguousarray(accel_frd_mps2, dtype=float)
    mag = np.ascontiguousarray(mag_frd_T, dtype=float)
    n = t.size
    n_init = int(np.searchsorted(t, t[0] + s.init_window_s, side="left")) + 1
    if n_init > n:
        raise ValueError(f"need at least {s.init_window_s} s of data to initialise")
    core = _Core(s)
    core.start(t[:n_init], gyro[:n_init], accel[:n_init], mag[:n_init])
    out = np.full((n, OUT_SIZE), np.nan)
    _filter_batch(core.x, core.P, core.h, core.Ph, core.aux, core.det, core.mbuf, core.work,
                  core.prm, core.mag_off, core.mag_w, t, gyro, accel, mag, out, n_init)
    init_idx = n_init - 1
    psi0 = core.aux[AUX_PSI_REF]
    out[init_idx, OUT_HEADING] = (psi0 + math.pi) % (2 * math.pi) - math.pi
    out[init_idx, OUT_HEADING_SIGMA] = core.init.heading_sigma_rad
    out[init_idx, OUT_QUAT:OUT_QUAT + 4] = core.init.quat_wxyz
    out[init_idx, OUT_IKF_QUAT:OUT_IKF_QUAT + 4] = core.init.quat_wxyz
    out[init_idx, OUT_FLAGS] = FLAG_AT_REST if core.init.static else 0
    bits = np.nan_to_num(out[:, OUT_FLAGS], nan=0.0).astype(np.int64)
    initialised = np.arange(n) >= init_idx
    deg = np.degrees
    return AttitudeResult(
        heading_deg=deg(out[:, OUT_HEADING]),
        heading_sigma_deg=deg(out[:, OUT_HEADING_SIGMA]),
        ikf_heading_deg=deg(out[:, OUT_IKF_HEADING]),
        mag_heading_deg=deg(out[:, OUT_MAG_HEADING]),
        quat_wxyz=out[:, OUT_QUAT:OUT_QUAT + 4],
        ikf_quat_wxyz=out[:, OUT_IKF_QUAT:OUT_IKF_QUAT + 4],
        roll_deg=deg(out[:, OUT_ROLL]),
        pitch_deg=deg(out[:, OUT_PITCH]),
        gyro_bias_frd_radps=out[:, OUT_GYRO_BIAS:OUT_GYRO_BIAS + 3],
        tilt_sigma_deg=deg(out[:, OUT_TILT_SIGMA]),
        field_ratio=out[:, OUT_FIELD_RATIO],
        dip_deg=deg(out[:, OUT_DIP]),
        ikf_heading_bias_deg=deg(out[:, OUT_HKF_BIAS]),
        ikf_heading_bias_rate_degps=deg(out[:, OUT_HKF_BIAS_RATE]),
        ikf_heading_scale_factor=out[:, OUT_HKF_SF],
        mag_perturbation_deg=deg(out[:, OUT_HKF_PERT]),
        mag_innovation_normalised=out[:, OUT_MAG_INNOV],
        initialised=initialised,
        interference_detected=initialised & ((bits & FLAG_INTERFERENCE) != 0),
        mag_trusted=(bits & FLAG_MAG_TRUSTED) != 0,
        mag_rejected=(bits & FLAG_MAG_REJECTED) != 0,
        easr_active=(bits & FLAG_EASR_ACTIVE) != 0,
        at_rest=(bits & FLAG_AT_REST) != 0,
        mag_rates_used=(bits & FLAG_MAG_RATES_USED) != 0,
        init_index=init_idx,
        init_quat_wxyz=core.init.quat_wxyz.copy(),
        static_init=core.init.static,
        static_gyro_bias_frd_radps=core.init.gyro_bias_frd_radps.copy(),
        reference_field_T=core.init.ref_field_T,
        reference_dip_deg=math.degrees(core.init.ref_dip_rad),
    )


def turn_on_gyro_bias(t_s, gyro_frd_radps, accel_frd_mps2, result: AttitudeResult):
    """The turn-on gyro bias (rad/s, FRD) the ``gyro`` heading removes (DESIGN.md: "when the
    recording starts at rest, as the thesis did"): the mean rate over the whole initial rest
    (up to 10 s, :func:`~estimators.attitude.strapdown.estimate_static_gyro_bias`), else the
    filter's own start estimate. The filter initialises on its 2 s window, whose mean errs by
    ≈ 0.07 °/s (1 °/s per-sample noise over 200 samples): ≈ 4 °/min of heading drift on the
    vertical axis per σ, more than the in-run bias the gyro heading is there to show
    (pocket-walk seed 3: 12.8 °/min; 2.5 °/min with the 10 s of rest)."""
    if result.static_init and accel_frd_mps2 is not None:
        rest = estimate_static_gyro_bias(t_s, gyro_frd_radps, accel_frd_mps2)
        if rest is not None:
            return rest.gyro_bias_frd_radps
    return result.static_gyro_bias_frd_radps


def gyro_only_quat(t_s, gyro_frd_radps, result: AttitudeResult,
                   accel_frd_mps2=None) -> np.ndarray:
    """The ``gyro`` source's attitude (N, 4) body FRD → NED: strapdown from the filter's initial
    attitude and time, the turn-on bias removed (:func:`turn_on_gyro_bias`; without
    ``accel_frd_mps2`` the filter's start estimate); NaN before."""
    t = np.asarray(t_s, dtype=float)
    k0 = result.init_index
    q = np.full((t.size, 4), np.nan)
    q[k0:] = integrate_gyro(t[k0:], gyro_frd_radps[k0:], result.init_quat_wxyz,
                            turn_on_gyro_bias(t, gyro_frd_radps, accel_frd_mps2, result))
    return q


def gyro_only_heading_deg(
    t_s, gyro_frd_radps, result: AttitudeResult, threshold_deg: float | None = None,
    accel_frd_mps2=None,
) -> np.ndarray:
    """The ``gyro`` heading source (DESIGN.md) in degrees, [−180, 180): the EASR heading of
    :func:`gyro_only_quat`; NaN before."""
    q = gyro_only_quat(t_s, gyro_frd_radps, result, accel_frd_mps2)
    out = np.full(len(q), np.nan)
    k0 = result.init_index
    out[k0:] = device_heading_deg(q[k0:], EASR_THRESHOLD_DEG if threshold_deg is None
                                  else threshold_deg)
    return out


def settings_fields() -> list[str]:
    """Names of every setting (for ``--set attitude.<name>=...``)."""
    return [f.name for f in fields(Settings)]
