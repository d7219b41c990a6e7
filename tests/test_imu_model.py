"""IMU error model against its own definition (Allan deviation, PSD, biases) and the thesis's
gyro-only heading drift of 3–8 °/min (THESIS_NOTES §2.1, §3.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from estimators.earth import G0_MPS2
from estimators.frames import quat_conjugate, quat_multiply, quat_to_rotvec
from estimators.sim.imu_model import ImuSettings, simulate_imu
from estimators.sim.pedestrian import WalkSettings, simulate_walk
from estimators.sim.placement import PlacementSettings, simulate_placement, static_device
from estimators.sim.processes import (
    allan_deviation,
    gauss_markov_allan_variance,
    white_noise_allan_variance,
)

LAT0 = np.deg2rad(43.56)
D2R = np.pi / 180.0


def _static_runs(hours: float, rate_hz: float, seeds, **overrides):
    settings = ImuSettings(warmup_rise_degc=0.0, earth_rotation=False, **overrides)
    dev = static_device(hours * 3600.0, rate_hz)
    return [simulate_imu(dev, settings, np.random.default_rng(s)) for s in seeds], settings


@pytest.fixture(scope="module")
def static_imu():
    return _static_runs(6.0, 10.0, range(4))


@pytest.mark.parametrize("sensor", ["gyro", "accel"])
def test_allan_deviation_matches_noise_density_and_bias_instability(static_imu, sensor):
    runs, s = static_imu
    if sensor == "gyro":
        data = [r.gyro_frd_radps for r in runs]
        density, sigma, tau_c = (D2R * s.gyro_noise_density_dps_rthz, D2R * s.gyro_gm_sigma_dps,
                                 s.gyro_gm_tau_s)
    else:
        data = [r.accel_frd_mps2 for r in runs]
        density, sigma, tau_c = (s.accel_noise_density_mps2_rthz, s.accel_gm_sigma_mps2,
                                 s.accel_gm_tau_s)
    taus_req = [0.5, 1.0, 5.0, 50.0, tau_c, 2.0 * tau_c, 4.0 * tau_c]
    adevs = []
    for x in data:
        taus, adev = allan_deviation(x, 0.1, taus_req)
        adevs.append(adev)
    measured = np.sqrt(np.mean(np.concatenate(adevs, axis=1) ** 2, axis=1))
    theory = np.sqrt(white_noise_allan_variance(taus, density)
                     + gauss_markov_allan_variance(taus, sigma, tau_c))
    np.testing.assert_allclose(measured, theory, rtol=0.10)
    # the Gauss–Markov part alone dominates at τ ≥ τ_c: the configured bias instability
    gm_only = np.sqrt(measured[4:] ** 2 - white_noise_allan_variance(taus[4:], density))
    np.testing.assert_allclose(
        gm_only, np.sqrt(gauss_markov_allan_variance(taus[4:], sigma, tau_c)), rtol=0.10)


def test_psd_matches_noise_density():
    rng = np.random.default_rng(11)
    dev = static_device(600.0, 100.0)
    imu = simulate_imu(dev, ImuSettings(warmup_rise_degc=0.0), rng)
    f, p = welch(imu.gyro_frd_radps, fs=100.0, nperseg=4096, axis=0)
    band = (f > 2.0) & (f < 40.0)
    one_sided = np.mean(p[band])
    assert one_sided == pytest.approx(2.0 * (0.1 * D2R) ** 2, rel=0.10)
    f, p = welch(imu.accel_frd_mps2, fs=100.0, nperseg=4096, axis=0)
    assert np.mean(p[(f > 2.0) & (f < 40.0)]) == pytest.approx(2.0 * 0.001**2, rel=0.10)


def test_turn_on_bias_mapped_from_mti_frame_to_frd():
    dev = static_device(2.0, 100.0)
    accel_b, gyro_b, accel_sf = [], [], []
    for seed in range(300):
        imu = simulate_imu(dev, ImuSettings(), np.random.default_rng(seed))
        accel_b.append(imu.accel_turn_on_bias_frd_mps2)
        gyro_b.append(imu.gyro_turn_on_bias_frd_radps)
        accel_sf.append(imu.accel_scale_factor)
    np.testing.assert_allclose(np.mean(accel_b, 0), [-0.061, 0.005, -0.182], atol=0.001)
    np.testing.assert_allclose(np.std(accel_b, 0), [0.003, 0.001, 0.004], rtol=0.15)
    np.testing.assert_allclose(np.mean(gyro_b, 0) / D2R, [0.122, 0.381, 0.622], atol=0.01)
    np.testing.assert_allclose(np.mean(accel_sf, 0), [-0.00096, -0.00076, -0.00058], atol=5e-5)


def test_at_rest_accelerometer_reads_minus_g_plus_bias():
    dev = static_device(60.0, 100.0)
    imu = simulate_imu(dev, ImuSettings(), np.random.default_rng(5))
    mean = imu.accel_frd_mps2.mean(axis=0)
    g = -dev.specific_force_frd_mps2[0, 2]
    expected_z = -g * (1.0 + imu.accel_scale_factor[2]) + imu.accel_turn_on_bias_frd_mps2[2]
    assert mean[2] == pytest.approx(expected_z, abs=0.03)
    assert g == pytest.approx(9.8044, abs=0.002)  # Somigliana at 43.56°, 150 m


def test_g_sensitivity_magnitude_and_temperature_warmup():
    imu = simulate_imu(static_device(1200.0, 25.0), ImuSettings(), np.random.default_rng(6))
    rows = np.linalg.norm(imu.gyro_g_sensitivity_radps_per_mps2, axis=1) * G0_MPS2 / D2R
    np.testing.assert_allclose(rows, 0.01, rtol=1e-9)
    temp = imu.temperature_true_degc
    assert temp[0] == pytest.approx(20.0)
    assert temp[-1] - temp[0] == pytest.approx(8.0 * (1.0 - np.exp(-2.0)), rel=0.01)


def _integrate(q0, gyro, dt):
    w, x, y, z = q0
    out = np.empty((len(gyro), 4))
    out[0] = q0
    for k in range(1, len(gyro)):
        gx, gy, gz = gyro[k - 1] * dt
        a = math.sqrt(gx * gx + gy * gy + gz * gz)
        s = math.sin(0.5 * a) / a if a > 1e-12 else 0.5
        c = math.cos(0.5 * a)
        dw, dx, dy, dz = c, gx * s, gy * s, gz * s
        w, x, y, z = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
                      w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)
        out[k] = (w, x, y, z)
    return out


def test_gyro_only_heading_drift_of_pocket_walk_is_3_to_8_deg_per_min():
    """Strapdown attitude from the gyros alone, started at the true attitude with the bias
    averaged over the initial rest removed (as the thesis did); the heading drift is the
    rotation about the vertical of the attitude error (robust at pitch ±90°, where Euler
    headings of a tilted gyro-only attitude are ill-conditioned)."""
    rates = []
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        walk = simulate_walk(WalkSettings(duration_s=780.0), rng)
        dev = simulate_placement(walk, PlacementSettings(kind="pocket"), rng, LAT0, 150.0)
        imu = simulate_imu(dev, ImuSettings(), rng)
        rest = dev.time_s < 9.0
        gyro = imu.gyro_frd_radps - imu.gyro_frd_radps[rest].mean(axis=0)
        q = _integrate(dev.quat_nb_wxyz[0], gyro, 0.01)
        err = quat_to_rotvec(quat_multiply(q[-1], quat_conjugate(dev.quat_nb_wxyz[-1])))
        rates.append(np.rad2deg(err[2]) / ((dev.time_s[-1] - 10.0) / 60.0))
    rms = float(np.sqrt(np.mean(np.square(rates))))
    assert 3.0 <= rms <= 8.0, rates


def test_same_seed_identical_imu():
    dev = static_device(10.0, 100.0)
    a = simulate_imu(dev, ImuSettings(), np.random.default_rng(9))
    b = simulate_imu(dev, ImuSettings(), np.random.default_rng(9))
    np.testing.assert_array_equal(a.gyro_frd_radps, b.gyro_frd_radps)
    np.testing.assert_array_equal(a.accel_frd_mps2, b.accel_frd_mps2)
