"""Classical strapdown INS in NED and its 15-state error model (THESIS_NOTES §2.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.earth import geodetic_to_ned
from estimators.frames import euler_zyx_to_quat
from estimators.ins import strapdown_ned as sd
from estimators.sim.imu_model import ImuSettings, simulate_imu
from estimators.sim.placement import static_device

LAT0, H0 = math.radians(43.56), 150.0


def test_error_free_static_ins_stays_put():
    """Sensed Earth rate, Coriolis and gravity are exactly compensated (no drift in 60 s)."""
    settings = ImuSettings(accel_bias_mean_mti_mps2=(0, 0, 0), accel_bias_std_mps2=(0, 0, 0),
                           accel_scale_factor_mean_pct=(0, 0, 0),
                           accel_scale_factor_std_pct=(0, 0, 0), accel_noise_density_mps2_rthz=0,
                           accel_gm_sigma_mps2=0, accel_temp_coeff_std_mps2_per_degc=0,
                           gyro_bias_mean_mti_dps=(0, 0, 0), gyro_bias_std_dps=(0, 0, 0),
                           gyro_scale_factor_std_pct=0, gyro_noise_density_dps_rthz=0,
                           gyro_gm_sigma_dps=0, gyro_g_sensitivity_dps_per_g=0,
                           gyro_temp_coeff_std_dps_per_degc=0, misalignment_std_deg=0)
    q = euler_zyx_to_quat(0.02, -0.03, 1.0)
    dev = static_device(60.0, 100.0, q, LAT0, H0)
    imu = simulate_imu(dev, settings, np.random.default_rng(0))
    tr = sd.mechanize_ned(imu.time_s, imu.gyro_frd_radps, imu.accel_frd_mps2,
                          sd.NavState(LAT0, 0.0, H0, np.zeros(3), q))
    ned = geodetic_to_ned(tr.lat_rad, tr.lon_rad, tr.height_m, LAT0, 0.0, H0)
    assert np.abs(ned[-1]).max() < 0.05
    assert np.abs(tr.vel_ned_mps[-1]).max() < 2e-3


def test_streaming_matches_batch():
    dev = static_device(5.0, 100.0, euler_zyx_to_quat(0.1, 0.05, -2.0), LAT0, H0)
    imu = simulate_imu(dev, ImuSettings(), np.random.default_rng(1))
    s0 = sd.NavState(LAT0, 0.2, H0, np.array([1.0, -2.0, 0.1]), dev.quat_nb_wxyz[0])
    tr = sd.mechanize_ned(imu.time_s, imu.gyro_frd_radps, imu.accel_frd_mps2, s0)
    ins = sd.StrapdownNed(s0)
    for k in range(1, imu.time_s.size):
        ins.update(imu.time_s[k] - imu.time_s[k - 1], imu.gyro_frd_radps[k],
                   imu.accel_frd_mps2[k])
    assert ins.state.lat_rad == pytest.approx(tr.lat_rad[-1], abs=1e-12)
    np.testing.assert_allclose(ins.state.vel_ned_mps, tr.vel_ned_mps[-1], atol=1e-9)


def test_vertical_channel_is_unstable():
    F, _ = sd.error_model_matrices(LAT0, H0, np.zeros(3), np.array([0, 0, -9.8]), np.eye(3))
    ev = np.linalg.eigvals(F[[2, 5]][:, [2, 5]])
    assert ev.real.max() > 0  # sqrt(2g/R) ≈ 1.75e-3 /s
    assert ev.real.max() == pytest.approx(math.sqrt(2 * 9.8 / 6378137.0), rel=0.01)


@pytest.fixture(scope="module")
def static_mc():
    """60 s static C-INS after a 10 s alignment, 120 seeds, in-run errors as simulated."""
    dev = static_device(70.0, 100.0, lat0_rad=LAT0, h0_m=H0)
    k0 = 1000
    errs = []
    for seed in range(120):
        imu = simulate_imu(dev, ImuSettings(), np.random.default_rng(seed))
        al = sd.align_static(imu.gyro_frd_radps[:k0], imu.accel_frd_mps2[:k0], LAT0, 0.0, H0)
        st = sd.NavState(LAT0, 0.0, H0, np.zeros(3), al.quat_wxyz_frd2ned)
        tr = sd.mechanize_ned(dev.time_s[k0 - 1:], imu.gyro_frd_radps[k0 - 1:],
                              imu.accel_frd_mps2[k0 - 1:], st, al.gyro_bias_frd_radps,
                              al.accel_bias_frd_mps2)
        errs.append(geodetic_to_ned(tr.lat_rad, tr.lon_rad, tr.height_m, LAT0, 0.0, H0)[::100])
    return np.array(errs)


def test_monte_carlo_matches_covariance_propagation(static_mc):
    rms_h = np.sqrt(np.mean(static_mc[:, :, 0] ** 2 + static_mc[:, :, 1] ** 2, axis=0))
    model = sd.ErrorModel()
    P0 = sd.initial_covariance_after_alignment(model, 10.0)
    _, P = sd.static_error_covariance(P0, LAT0, H0, np.array([1.0, 0, 0, 0]), model, 60.0, 0.01)
    sig_h = np.sqrt(P[::100, 0, 0] + P[::100, 1, 1])
    for k in (20, 40, 60):
        assert rms_h[k] / sig_h[k] == pytest.approx(1.0, abs=0.2), k
    assert 100.0 < rms_h[60] < 1000.0  # hundreds of metres after a minute (thesis: 570 m)
