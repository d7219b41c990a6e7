"""Tests of estimators.pedestrian.speed_model (thesis §3.5.2, eq. 3.39/3.40)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimators.pedestrian import features as fe
from estimators.pedestrian import speed_model as sm
from estimators.pedestrian import steps as st
from tests.ped_signals import make_walk


def _walk_features(seed, step_length_m=(0.25, 0.25), freq_range_hz=(1.4, 2.3)):
    w = make_walk(300.0, seed=seed, stops=((60.0, 70.0), (150.0, 155.0)),
                  freq_range_hz=freq_range_hz, step_length_m=step_length_m)
    feat = fe.time_window_features(w.accel_norm_mps2, 100.0, 2.0, centred=True)
    det = st.detect_steps(w.accel_norm_mps2, 100.0)
    walking = st.walking_from_steps(w.time_s, det.step_times_s)
    rng = np.random.default_rng(seed)
    ref_t = np.arange(0.0, 300.0, 1.0)  # 1 Hz reference speed (RTK-like: 2 cm/s noise)
    ref_v = np.maximum(np.interp(ref_t, w.time_s, w.speed_mps) + rng.normal(0, 0.02, 300), 0)
    return w, feat, walking, ref_t, ref_v


def _distance_error(w, feat, walking, model):
    v = np.where(walking, model.speed_mps(feat.mean_mps2, feat.freq_hz, feat.rms1_mps2), 0.0)
    return sm.distance_error_percent(w.time_s, v, sm.distance_m(w.time_s, w.speed_mps))


@pytest.mark.parametrize("seed", [4, 5])
def test_calibration_distance_errors(seed):
    w, feat, walking, ref_t, ref_v = _walk_features(seed)
    args = (w.time_s, feat.mean_mps2, feat.freq_hz, feat.rms1_mps2, ref_t, ref_v)
    whole = sm.calibrate_speed_model(*args, method="global", walking=walking)
    part = sm.calibrate_speed_model(*args, method="global", fraction=0.2, walking=walking)
    assert abs(_distance_error(w, feat, walking, whole)) <= 1.0
    assert abs(_distance_error(w, feat, walking, part)) <= 3.0
    # method 2 (per-feature LSQ, equal weights): thesis ±5 % with 20 % of the reference
    m2 = sm.calibrate_speed_model(*args, method="per_feature", walking=walking)
    m2p = sm.calibrate_speed_model(*args, method="per_feature", fraction=0.2, walking=walking)
    assert abs(_distance_error(w, feat, walking, m2)) <= 2.0
    assert abs(_distance_error(w, feat, walking, m2p)) <= 5.0


def test_noisy_reference_degrades_calibration():
    w, feat, walking, ref_t, ref_v = _walk_features(6)
    rng = np.random.default_rng(0)
    noisy = np.abs(ref_v + rng.normal(0, 0.6, ref_v.size))  # standalone-GPS-like speed noise
    args = (w.time_s, feat.mean_mps2, feat.freq_hz, feat.rms1_mps2, ref_t)
    good = sm.calibrate_speed_model(*args, ref_v, walking=walking)
    bad = sm.calibrate_speed_model(*args, noisy, walking=walking)
    assert abs(_distance_error(w, feat, walking, bad)) > 3 * abs(
        _distance_error(w, feat, walking, good))


def test_method_fits_recover_exact_linear_model():
    rng = np.random.default_rng(1)
    mean = 9.8 + rng.normal(0, 0.1, 500)
    freq = rng.uniform(1.4, 2.4, 500)
    std = rng.uniform(1, 3, 500)
    v = 0.02 * mean + 0.5 * freq + 0.1 * std
    m1 = sm.fit_linear_speed_model(mean, freq, std, v)
    np.testing.assert_allclose(m1.coefficients, [0.02, 0.5, 0.1], atol=1e-9)
    m2 = sm.fit_linear_speed_model(mean, freq, std, v, method="per_feature")
    k = [np.dot(x, v) / np.dot(x, x) for x in (mean, freq, std)]
    np.testing.assert_allclose(m2.coefficients, np.array(k) / 3)


def test_power_model_fits_power_law():
    rng = np.random.default_rng(2)
    mean = 9.8 + rng.normal(0, 0.2, 400)
    freq = rng.uniform(1.4, 2.4, 400)
    std = rng.uniform(1, 3, 400)
    v = 0.01 * mean + 0.3 * freq**1.5 + 0.05 * std**0.8
    pm = sm.fit_power_speed_model(mean, freq, std, v)
    assert np.sqrt(np.mean((pm.speed_mps(mean, freq, std) - v) ** 2)) < 0.005
    pf = sm.fit_power_speed_model(mean, freq, std, v, method="per_feature")
    assert np.all(np.isfinite(pf.alpha)) and pf.method == "per_feature"
    assert sm.PowerSpeedModel.from_dict(pm.to_dict()).speed_mps([9.8], [2.0], [2.0]) == (
        pytest.approx(pm.speed_mps([9.8], [2.0], [2.0])))


def test_class_table_round_trip_and_person_dependence():
    # walker A: short steps; walker B: long steps (person-dependent coefficients, Fig. 3.31)
    edges = [1.7, 2.0]
    cal = []
    for seed, rng_hz in ((7, (1.4, 1.7)), (8, (1.7, 2.0)), (9, (2.0, 2.3))):
        w, feat, walking, ref_t, ref_v = _walk_features(seed, freq_range_hz=rng_hz)
        m = sm.calibrate_speed_model(w.time_s, feat.mean_mps2, feat.freq_hz, feat.rms1_mps2,
                                     ref_t, ref_v, method="per_feature", walking=walking)
        cal.append((float(np.mean(feat.freq_hz[walking])), m))
    table = sm.SpeedClassTable.from_calibrations(edges, cal, profile="walker_a")
    assert all(m is not None for m in table.models)
    table2 = sm.SpeedClassTable.from_dict(json.loads(json.dumps(table.to_dict())))
    assert table2.profile == "walker_a"
    np.testing.assert_allclose(table2.model_for(1.5).coefficients,
                               table.model_for(1.5).coefficients)
    # a new walk of the same walker: stored class coefficients give ≤ 5 %
    w, feat, walking, *_ = _walk_features(10)
    assert abs(_distance_error(w, feat, walking, table2)) <= 5.0
    # another person (longer steps for the same frequency): the table is clearly off
    wb, fb, walkb, *_ = _walk_features(11, step_length_m=(0.40, 0.25))
    assert abs(_distance_error(wb, fb, walkb, table2)) > 10.0


def test_class_table_fills_empty_classes_from_nearest():
    t = sm.SpeedClassTable([1.6, 1.9, 2.2])
    t.models[2] = sm.LinearSpeedModel(0.0, 0.7, 0.0)
    assert t.model_for(1.0).coef_freq_m == pytest.approx(0.7)
    assert t.speed_mps([9.8], [1.0], [1.0])[0] == pytest.approx(0.7)
    with pytest.raises(ValueError):
        sm.SpeedClassTable([1.6]).speed_mps([9.8], [1.7], [1.0])


def _paced_features(rng, freq_hz):
    """(MEAN, FREQ, STD) rows of a walker whose features all rise with the pace, and the speed of
    ``c_true`` (the one-pace collinearity of a short calibration, thesis §3.5.2.3.4)."""
    n = freq_hz.size
    mean = 10.0 + 0.3 * (freq_hz - 1.85) + rng.normal(0, 0.05, n)
    std = 1.5 + 0.6 * (freq_hz - 1.85) + rng.normal(0, 0.05, n)
    x = np.column_stack([mean, freq_hz + rng.normal(0, 0.01, n), std])
    return x, x @ np.array([-0.22, 1.8, 0.2]) + rng.normal(0, 0.05, n)


def test_prior_update_extrapolates_from_one_pace():
    rng = np.random.default_rng(3)
    x_cal, v_cal = _paced_features(rng, 2.0 + rng.normal(0, 0.03, 60))  # one brisk pace
    x_all, v_all = _paced_features(rng, rng.uniform(1.5, 2.2, 2000))
    # stored coefficients of other walkers: off by a few % from this one
    prior = sm.SpeedModelPrior.from_models([[-0.25, 1.75, 0.3], [-0.27, 1.95, 0.3],
                                            [-0.23, 1.8, 0.2]], 0.1)
    plain = sm.fit_linear_speed_model(*x_cal.T, v_cal)
    post = sm.fit_linear_speed_model_prior(*x_cal.T, v_cal, prior)
    assert post.method == "prior_update"
    err_plain = np.abs(plain.speed_mps(*x_all.T) - v_all).mean()
    err_post = np.abs(post.speed_mps(*x_all.T) - v_all).mean()
    err_prior = np.abs(prior.model.speed_mps(*x_all.T) - v_all).mean()
    assert err_post < 0.5 * err_plain, (err_post, err_plain)
    assert err_post < 0.5 * err_prior, (err_post, err_prior)
    # at the calibration pace the data win: the posterior matches the calibration speed
    assert abs(np.mean(post.speed_mps(*x_cal.T) - v_cal)) < 0.02


def test_prior_weight_limits_and_validation():
    rng = np.random.default_rng(4)
    x, v = _paced_features(rng, rng.uniform(1.4, 2.3, 500))
    prior = sm.SpeedModelPrior.from_models([[-0.3, 1.5, 0.5], [-0.1, 2.0, 0.0]], 0.1)
    exact, *_ = np.linalg.lstsq(x, v, rcond=None)
    strong_data = sm.fit_linear_speed_model_prior(*x.T, v, prior, weight=1e9)
    np.testing.assert_allclose(strong_data.coefficients, exact, rtol=1e-4, atol=1e-5)
    strong_prior = sm.fit_linear_speed_model_prior(*x.T, v, prior, weight=1e-9)
    np.testing.assert_allclose(strong_prior.coefficients, prior.mean, atol=1e-5)
    # no data: the prior mean
    none = sm.fit_linear_speed_model_prior([], [], [], [], prior)
    np.testing.assert_allclose(none.coefficients, prior.mean)
    back = sm.SpeedModelPrior.from_dict(json.loads(json.dumps(prior.to_dict())))
    np.testing.assert_allclose(back.cov, prior.cov)
    assert back.noise_mps == prior.noise_mps == pytest.approx(0.1 * np.sqrt(2.0))
    bad = prior.to_dict()
    bad["cov"] = [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]
    with pytest.raises(ValueError, match="positive definite"):
        sm.SpeedModelPrior.from_dict(bad)
    with pytest.raises(ValueError, match="two"):
        sm.SpeedModelPrior.from_models([[0.0, 1.0, 0.0]], 0.1)
    with pytest.raises(ValueError, match="weight"):
        sm.fit_linear_speed_model_prior(*x.T, v, prior, weight=0.0)


def test_placement_model_uses_each_class_and_prior_per_class():
    """One prior-based model per placement class: a class with calibration epochs follows them,
    a class without epochs keeps its own prior mean (not the other placement's coefficients)."""
    from estimators.pedestrian import placement as pl

    leg_prior = sm.SpeedModelPrior.from_models([[-0.25, 1.8, 0.25], [-0.24, 1.9, 0.3]], 0.1)
    trunk_prior = sm.SpeedModelPrior.from_models([[-0.19, 1.4, 0.3], [-0.2, 1.45, 0.33]], 0.1)
    rng = np.random.default_rng(3)
    n = 200
    x = np.column_stack([rng.normal(10.0, 0.1, n), rng.uniform(1.6, 2.0, n),
                         rng.uniform(1.2, 2.0, n)])
    truth = np.array([-0.2, 1.5, 0.5])
    v = x @ truth
    cls = np.full(n, pl.LEG)
    model, counts = sm.fit_placement_prior(x, v, cls, {pl.LEG: leg_prior,
                                                       pl.TRUNK: trunk_prior})
    assert counts == {pl.LEG: n, pl.TRUNK: 0}
    np.testing.assert_allclose(model.models[pl.TRUNK].coefficients, trunk_prior.mean)
    err_post = np.abs(model.models[pl.LEG].speed_mps(*x.T) - v).mean()
    err_prior = np.abs(leg_prior.model.speed_mps(*x.T) - v).mean()
    assert err_post < 0.3 * err_prior, (err_post, err_prior)
    # per-sample selection
    placement = np.where(np.arange(n) % 2 == 0, pl.LEG, pl.TRUNK)
    speed = model.speed_mps(*x.T, placement)
    np.testing.assert_allclose(speed[::2], model.models[pl.LEG].speed_mps(*x[::2].T))
    np.testing.assert_allclose(speed[1::2], trunk_prior.model.speed_mps(*x[1::2].T))


def test_stair_speed_is_one_tread_per_step_and_intervals_are_closed():
    v = sm.stair_speed_mps(np.array([1.9, np.nan]), 0.28)
    assert v[0] == pytest.approx(0.532) and np.isnan(v[1])
    assert 0.25 <= sm.STAIR_GOING_M <= 0.32  # building-code range of the tread
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert sm.in_intervals(t, [(1.0, 2.0), (4.0, 4.5)]).tolist() == [False, True, True, False,
                                                                   True, False]
    assert not sm.in_intervals(t, []).any()
