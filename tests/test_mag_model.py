"""Magnetometer model: iron, noise, and the two disturbance kinds (detectable / undetectable)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.frames import quat_rotate
from estimators.sim.mag_model import MagDisturbance, MagSettings, simulate_mag
from estimators.sim.placement import static_device

FIELD = np.array([22279e-9 * np.cos(np.deg2rad(-1.3)), 22279e-9 * np.sin(np.deg2rad(-1.3)),
                  36681e-9])  # Toulouse 2005 (THESIS_NOTES §3.2): 42 921 nT, dip 58.73°


def _calibrated_ned(mag):
    body = np.linalg.solve(mag.soft_iron, (mag.mag_frd_T - mag.hard_iron_frd_T).T).T
    return body


def test_noise_and_iron_without_disturbance():
    dev = static_device(60.0, 100.0)
    mag = simulate_mag(dev, FIELD, MagSettings(), np.random.default_rng(1))
    assert not mag.disturbed.any()
    body = _calibrated_ned(mag)
    ned = quat_rotate(dev.quat_nb_wxyz, body)
    b = np.linalg.norm(FIELD)
    np.testing.assert_allclose(ned.mean(axis=0), FIELD, atol=0.001 * b)
    resid = mag.mag_frd_T - (quat_rotate(dev.quat_nb_wxyz * [1, -1, -1, -1], FIELD)
                             @ mag.soft_iron.T + mag.hard_iron_frd_T)
    assert np.std(resid) == pytest.approx(0.002 * b, rel=0.05)
    assert np.linalg.norm(mag.hard_iron_frd_T) > 0.0


def test_rotation_disturbance_keeps_magnitude_and_dip_magnitude_one_does_not():
    dev = static_device(60.0, 100.0)
    dist = [MagDisturbance(10.0, 20.0, "rotation", 40.0),
            MagDisturbance(30.0, 45.0, "magnitude", 0.5, (0.6, 0.0, 0.8))]
    mag = simulate_mag(dev, FIELD, MagSettings(), np.random.default_rng(2), disturbances=dist)
    total = mag.field_ned_T + mag.disturbance_ned_T
    norm = np.linalg.norm(total, axis=1)
    dip = np.arctan2(total[:, 2], np.hypot(total[:, 0], total[:, 1]))
    rot = (mag.time_s > 11.0) & (mag.time_s < 19.0)
    np.testing.assert_allclose(norm[rot], np.linalg.norm(FIELD), rtol=1e-12)
    np.testing.assert_allclose(dip[rot], np.deg2rad(58.73), atol=1e-3)
    azimuth = np.rad2deg(np.arctan2(total[rot, 1], total[rot, 0]))
    np.testing.assert_allclose(azimuth, -1.3 + 40.0, atol=1e-6)
    magn = (mag.time_s > 31.0) & (mag.time_s < 44.0)
    assert np.min(np.abs(norm[magn] / np.linalg.norm(FIELD) - 1.0)) > 0.2
    assert mag.disturbed[rot].all() and mag.disturbed[magn].all()
    assert not mag.disturbed[mag.time_s < 9.9].any()


def test_disturbances_at_given_times_last_3_to_20_s():
    s = MagSettings(disturbance_times_s=(5.0, 40.0, 80.0, 120.0))
    mag = simulate_mag(static_device(150.0, 50.0), FIELD, s, np.random.default_rng(3))
    kinds = [d.kind for d in mag.disturbances]
    assert kinds == ["magnitude", "rotation", "magnitude", "rotation"]
    for d in mag.disturbances:
        assert 3.0 <= d.end_s - d.start_s <= 20.0


def test_vehicle_signature_shrinks_field_and_adds_dashboard_disturbances():
    s = MagSettings(vehicle=True, dashboard_rate_per_min=3.0)
    mag = simulate_mag(static_device(600.0, 25.0), FIELD, s, np.random.default_rng(4))
    assert any(d.kind == "dashboard" for d in mag.disturbances)
    assert 0.6 < np.linalg.norm(mag.soft_iron, 2) < 1.0


def test_same_seed_identical():
    dev = static_device(5.0, 100.0)
    a = simulate_mag(dev, FIELD, MagSettings(), np.random.default_rng(5))
    b = simulate_mag(dev, FIELD, MagSettings(), np.random.default_rng(5))
    np.testing.assert_array_equal(a.mag_frd_T, b.mag_frd_T)
