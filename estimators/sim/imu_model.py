"""MEMS IMU error model (Xsens MTi, thesis §3.1.3, §3.3; THESIS_NOTES §2.1; DESIGN.md scenarios).

Public API::

    simulate_imu(truth: DeviceTruth, settings: ImuSettings, rng) -> ImuSamples

Sensed input: ``ω_ib = ω_nb + R_nbᵀ(ω_ie + ω_en)`` and ``f = f_truth + R_nbᵀ((2ω_ie + ω_en) × v)``
(Earth rate and Coriolis of the local-level NED mechanisation, switchable). Output per axis
(``out = (1 + SF)·true + b + n``, THESIS_NOTES §2.1)::

    accel = (I + diag(SF_a) + M_a)·f + b_a,on + b_a,GM(t) + c_a·(T(t) − T(0)) + n_a
    gyro  = (I + diag(SF_g) + M_g)·ω + b_g,on + b_g,GM(t) + c_g·(T(t) − T(0)) + G·f/g0 + n_g

- turn-on biases ~ N(mean, std) of thesis Table 3.1/3.2 and accelerometer scale factors per
  Table 3.1. **Frame mapping**: the thesis's figures are in the MTi's own sensor frame (x forward,
  y left, z up: +g on the up axis at rest). FRD = diag(1, −1, −1)·MTi, so the bias *means* of y and
  z change sign (accel (−0.061, +0.005, −0.182) m/s², gyro (0.122, +0.381, +0.622) °/s in FRD);
  standard deviations and scale factors (ratios) are unchanged. The settings hold the thesis
  numbers in the MTi frame and the mapping is applied here.
- gyro scale factor: not characterised by the thesis (Earth rate below the noise, §3.3.1.2); our
  choice N(0, 0.2 %). Axis non-orthogonality ``M``: off-diagonal N(0, 0.1°) (our choice).
- white noise densities (accel 0.001 m/s²/√Hz, gyro 0.1 °/s/√Hz; Allan convention of
  :mod:`estimators.sim.processes`: per-sample std = density·sqrt(rate));
- in-run first-order Gauss–Markov biases (accel σ 0.02 m/s², τ 300 s; gyro σ 0.05 °/s, τ 200 s)
  from :func:`estimators.sim.processes.gauss_markov`;
- gyro g-sensitivity: each gyro axis responds to the specific force along a random unit
  direction with ``gyro_g_sensitivity_dps_per_g`` (0.01 °/s/g);
- temperature: warm-up ``T(t) = T_amb + ΔT·(1 − e^{−t/τ_w})`` and random linear bias
  coefficients c ~ N(0, σ_c) per axis. The gyro coefficient is sized (with the GM drift and the
  white noise left after a 10 s at-rest bias removal) so that a gyro-only heading drifts
  3–8 °/min during a pocket walk (thesis §4.3.5: ≈ 5 °/min pedestrian, ≈ 3 °/min car).
- saturation at the MTi ranges (±50 m/s², ±300 °/s).

:class:`ImuSamples`: ``time_s`` (N,), ``accel_frd_mps2`` (N, 3), ``gyro_frd_radps`` (N, 3),
``temperature_degc`` (N,), and for truth/metrics only (estimators must not read them):
``accel_bias_frd_mps2``/``gyro_bias_frd_radps`` (N, 3) total additive bias (turn-on + GM +
thermal; g-sensitivity excluded), ``gyro_gsens_frd_radps`` (N, 3), ``accel_scale_factor``,
``gyro_scale_factor`` (3,), ``accel_turn_on_bias_frd_mps2``, ``gyro_turn_on_bias_frd_radps`` (3,),
``gyro_g_sensitivity_radps_per_mps2`` (3, 3), ``temperature_true_degc`` (N,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators.earth import (
    G0_MPS2,
    earth_rate_ned_radps,
    radii_of_curvature_m,
    transport_rate_ned_radps,
)
from estimators.frames import quat_conjugate, quat_rotate

from .placement import DeviceTruth
from .processes import gauss_markov, white_noise

MTI_TO_FRD = np.array([1.0, -1.0, -1.0])
"""Axis signs mapping the MTi sensor frame (x fwd, y left, z up) to FRD."""


@dataclass
class ImuSettings:
    """IMU error model (section ``imu``); thesis figures in the MTi sensor frame where noted."""

    accel_bias_mean_mti_mps2: tuple[float, float, float] = (-0.061, -0.005, 0.182)
    """Accelerometer turn-on bias mean, MTi frame (m/s², thesis Table 3.1)."""
    accel_bias_std_mps2: tuple[float, float, float] = (0.003, 0.001, 0.004)
    """Accelerometer turn-on bias std (m/s², Table 3.1)."""
    accel_scale_factor_mean_pct: tuple[float, float, float] = (-0.096, -0.076, -0.058)
    """Accelerometer scale factor mean (%, Table 3.1)."""
    accel_scale_factor_std_pct: tuple[float, float, float] = (0.028, 0.004, 0.008)
    """Accelerometer scale factor std (%, Table 3.1)."""
    accel_noise_density_mps2_rthz: float = 0.001
    """Accelerometer white noise density (m/s²/√Hz)."""
    accel_gm_sigma_mps2: float = 0.02
    """Accelerometer in-run bias Gauss–Markov steady-state std (m/s²)."""
    accel_gm_tau_s: float = 300.0
    """Accelerometer in-run bias correlation time (s)."""
    accel_temp_coeff_std_mps2_per_degc: float = 0.0005
    """Std of the accelerometer bias temperature coefficient (m/s² per °C)."""
    gyro_bias_mean_mti_dps: tuple[float, float, float] = (0.122, -0.381, -0.622)
    """Gyro turn-on bias mean, MTi frame (°/s, thesis Table 3.2)."""
    gyro_bias_std_dps: tuple[float, float, float] = (0.033, 0.060, 0.036)
    """Gyro turn-on bias std (°/s, Table 3.2)."""
    gyro_scale_factor_std_pct: float = 0.2
    """Gyro scale factor std (%, our choice: the thesis could not measure it)."""
    gyro_noise_density_dps_rthz: float = 0.1
    """Gyro white noise density (°/s/√Hz)."""
    gyro_gm_sigma_dps: float = 0.05
    """Gyro in-run bias Gauss–Markov steady-state std (°/s)."""
    gyro_gm_tau_s: float = 200.0
    """Gyro in-run bias correlation time (s)."""
    gyro_g_sensitivity_dps_per_g: float = 0.01
    """Gyro g-sensitivity (°/s per g of specific force)."""
    gyro_temp_coeff_std_dps_per_degc: float = 0.015
    """Std of the gyro bias temperature coefficient (°/s per °C)."""
    misalignment_std_deg: float = 0.1
    """Std of the axis non-orthogonality (deg, each off-diagonal term)."""
    ambient_temp_degc: float = 20.0
    """Temperature at switch-on (°C)."""
    warmup_rise_degc: float = 8.0
    """Temperature rise of the warm-up (°C)."""
    warmup_tau_s: float = 600.0
    """Warm-up time constant (s)."""
    temp_noise_degc: float = 0.05
    """White noise of the temperature output (°C)."""
    accel_range_mps2: float = 50.0
    """Accelerometer saturation (m/s²)."""
    gyro_range_dps: float = 300.0
    """Gyro saturation (°/s)."""
    earth_rotation: bool = True
    """Add Earth rate, transport rate and Coriolis to the sensed input."""


@dataclass
class ImuSamples:
    """Simulated IMU output and its error truth; fields and units in the module docstring."""

    time_s: np.ndarray
    accel_frd_mps2: np.ndarray
    gyro_frd_radps: np.ndarray
    temperature_degc: np.ndarray
    accel_bias_frd_mps2: np.ndarray
    gyro_bias_frd_radps: np.ndarray
    gyro_gsens_frd_radps: np.ndarray
    accel_scale_factor: np.ndarray
    gyro_scale_factor: np.ndarray
    accel_turn_on_bias_frd_mps2: np.ndarray
    gyro_turn_on_bias_frd_radps: np.ndarray
    gyro_g_sensitivity_radps_per_mps2: np.ndarray
    temperature_true_degc: np.ndarray


def _nonorthogonality(rng, std_deg):
    m = np.deg2rad(std_deg) * rng.standard_normal((3, 3))
    np.fill_diagonal(m, 0.0)
    return m


def sensed_inputs(truth: DeviceTruth) -> tuple[np.ndarray, np.ndarray]:
    """Angular rate w.r.t. inertial space and specific force in FRD, including Earth rate,
    transport rate and Coriolis (``ω_ib``, ``f``), rad/s and m/s²."""
    r_m, _ = radii_of_curvature_m(truth.lat0_rad)
    lat = truth.lat0_rad + truth.pos_ned_m[:, 0] / (r_m + truth.h0_m)
    h = truth.h0_m - truth.pos_ned_m[:, 2]
    w_ie = earth_rate_ned_radps(lat)
    w_en = transport_rate_ned_radps(lat, h, truth.vel_ned_mps)
    q_bn = quat_conjugate(truth.quat_nb_wxyz)
    omega = truth.angrate_frd_radps + quat_rotate(q_bn, w_ie + w_en)
    force = truth.specific_force_frd_mps2 + quat_rotate(
        q_bn, np.cross(2.0 * w_ie + w_en, truth.vel_ned_mps)
    )
    return omega, force


def temperature_profile_degc(time_s, settings: ImuSettings) -> np.ndarray:
    """Warm-up temperature ``T_amb + ΔT·(1 − e^{−t/τ})`` (°C)."""
    s = settings
    return s.ambient_temp_degc + s.warmup_rise_degc * (
        1.0 - np.exp(-np.asarray(time_s) / s.warmup_tau_s)
    )


def simulate_imu(truth: DeviceTruth, settings: ImuSettings, rng: np.random.Generator) -> ImuSamples:
    """IMU samples at the truth's sample times (see the module docstring)."""
    s = settings
    t = truth.time_s
    n = t.size
    dt = float(np.median(np.diff(t))) if n > 1 else 0.01
    if s.earth_rotation:
        omega, force = sensed_inputs(truth)
    else:
        omega, force = truth.angrate_frd_radps, truth.specific_force_frd_mps2
    d2r = np.pi / 180.0
    # fixed draws (turn-on)
    acc_b0 = MTI_TO_FRD * rng.normal(s.accel_bias_mean_mti_mps2, s.accel_bias_std_mps2)
    acc_sf = 0.01 * rng.normal(s.accel_scale_factor_mean_pct, s.accel_scale_factor_std_pct)
    gyr_b0 = d2r * MTI_TO_FRD * rng.normal(s.gyro_bias_mean_mti_dps, s.gyro_bias_std_dps)
    gyr_sf = 0.01 * s.gyro_scale_factor_std_pct * rng.standard_normal(3)
    m_acc = _nonorthogonality(rng, s.misalignment_std_deg)
    m_gyr = _nonorthogonality(rng, s.misalignment_std_deg)
    dirs = rng.standard_normal((3, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    g_sens = d2r * s.gyro_g_sensitivity_dps_per_g / G0_MPS2 * dirs
    c_acc = s.accel_temp_coeff_std_mps2_per_degc * rng.standard_normal(3)
    c_gyr = d2r * s.gyro_temp_coeff_std_dps_per_degc * rng.standard_normal(3)
    # processes
    acc_gm = gauss_markov(n, dt, s.accel_gm_sigma_mps2, s.accel_gm_tau_s, rng, (3,))
    gyr_gm = gauss_markov(n, dt, d2r * s.gyro_gm_sigma_dps, s.gyro_gm_tau_s, rng, (3,))
    acc_noise = white_noise(n, dt, s.accel_noise_density_mps2_rthz, rng, (3,))
    gyr_noise = white_noise(n, dt, d2r * s.gyro_noise_density_dps_rthz, rng, (3,))
    temp = temperature_profile_degc(t, s)
    temp_out = temp + s.temp_noise_degc * rng.standard_normal(n)
    d_temp = (temp - temp[0])[:, None] if n else temp[:, None]

    acc_bias = acc_b0 + acc_gm + c_acc * d_temp
    gyr_bias = gyr_b0 + gyr_gm + c_gyr * d_temp
    gsens = force @ g_sens.T
    accel = force @ (np.eye(3) + np.diag(acc_sf) + m_acc).T + acc_bias + acc_noise
    gyro = omega @ (np.eye(3) + np.diag(gyr_sf) + m_gyr).T + gyr_bias + gsens + gyr_noise
    np.clip(accel, -s.accel_range_mps2, s.accel_range_mps2, out=accel)
    np.clip(gyro, -d2r * s.gyro_range_dps, d2r * s.gyro_range_dps, out=gyro)
    return ImuSamples(
        time_s=t,
        accel_frd_mps2=accel,
        gyro_frd_radps=gyro,
        temperature_degc=temp_out,
        accel_bias_frd_mps2=acc_bias,
        gyro_bias_frd_radps=gyr_bias,
        gyro_gsens_frd_radps=gsens,
        accel_scale_factor=acc_sf,
        gyro_scale_factor=gyr_sf,
        accel_turn_on_bias_frd_mps2=acc_b0,
        gyro_turn_on_bias_frd_radps=gyr_b0,
        gyro_g_sensitivity_radps_per_mps2=g_sens,
        temperature_true_degc=temp,
    )
