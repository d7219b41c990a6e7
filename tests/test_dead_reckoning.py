"""Tests of estimators.pedestrian.dead_reckoning (thesis §3.5.1, §3.5.4)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import frames
from estimators.pedestrian import dead_reckoning as dr
from estimators.pedestrian import speed_model as sm
from estimators.pedestrian import step_frequency as sf
from estimators.pedestrian import steps as st
from tests.ped_signals import make_walk, square_azimuth


def test_dead_reckoning_exact_on_square():
    fs = 10.0
    side_s = 50.0
    t = np.arange(0, 4 * side_s + 1 / fs / 2, 1 / fs)
    v = np.full(t.size, 1.2)
    psi = np.deg2rad(90.0) * np.floor(t / side_s)  # N, E, S, W legs
    n, e = dr.dead_reckon(t, v, psi, 5.0, -3.0)
    corners = (np.array([0, 1, 2, 3, 4]) * side_s * fs).astype(int)
    side_m = 1.2 * side_s
    np.testing.assert_allclose(n[corners], 5.0 + np.array([0, side_m, side_m, 0, 0]), atol=1e-9)
    np.testing.assert_allclose(e[corners], -3.0 + np.array([0, 0, side_m, side_m, 0]), atol=1e-9)
    ns, es = dr.dead_reckon_steps(np.full(8, 0.5), np.deg2rad([0, 0, 90, 90, 180, 180, 270, 270]))
    np.testing.assert_allclose([ns[-1], es[-1]], [0, 0], atol=1e-12)
    np.testing.assert_allclose([ns[2], es[4]], [1.0, 1.0])


def test_heading_offset_from_gps_course():
    rng = np.random.default_rng(0)
    heading = rng.uniform(-np.pi, np.pi, 300)
    course = frames.wrap_rad(heading + np.deg2rad(170.0) + rng.normal(0, 0.1, 300))
    speed = np.where(np.arange(300) < 50, 0.1, 1.3)
    course[:50] = rng.uniform(-np.pi, np.pi, 50)  # course is noise at standstill
    off, std, n = dr.estimate_heading_offset(course, heading, speed)
    assert n == 250
    assert abs(np.rad2deg(frames.wrap_rad(off - np.deg2rad(170.0)))) < 2.0
    assert std == pytest.approx(0.1, abs=0.02)


@pytest.mark.parametrize("device,moves", [
    ("pocket", ()),
    ("hand", ((60.0, 100.0), (130.0, -40.0), (180.0, 170.0))),
])
def test_unconstrained_walking_direction_error(device, moves):
    w = make_walk(240.0, seed=7, device=device, stops=((100.0, 106.0),),
                  azimuth_fn=square_azimuth(40.0, 10.0),
                  move_times_s=tuple(m[0] for m in moves),
                  move_offsets_deg=tuple(m[1] for m in moves))
    freq = sf.sliding_periodogram_frequency(w.accel_norm_mps2, 100.0, 2.0)
    walking = st.sliding_variance(w.accel_norm_mps2, 100.0, 1.0) > 0.25
    u = dr.unconstrained_walking_azimuth(w.specific_force_frd_mps2, w.quat_b2n_wxyz, 100.0,
                                         freq, walking)
    m = walking & w.walking & (w.time_s > 5.0)
    err = np.rad2deg(np.abs(frames.wrap_rad(u.azimuth_rad - w.walking_azimuth_rad)))
    assert err[m].mean() <= 5.0, err[m].mean()
    # device moves: each one detected within 3 s, no false alarm
    t_moves = w.time_s[u.move_indices]
    assert len(t_moves) == len(moves)
    for (tm, _), td in zip(moves, t_moves, strict=True):
        assert 0.0 <= td - tm <= 3.0
    # the raw sign-resolved estimate is never flipped by 180°
    raw_err = np.rad2deg(np.abs(frames.wrap_rad(u.raw_azimuth_rad - w.walking_azimuth_rad)))
    assert np.mean(raw_err[m] > 90.0) < 0.01


def test_wrong_phase_convention_flips_direction():
    w = make_walk(40.0, seed=3, device="flat")
    freq = sf.sliding_periodogram_frequency(w.accel_norm_mps2, 100.0, 2.0)
    m = w.walking & (w.time_s > 5)
    for lead, expect in ((True, 0.0), (False, 180.0)):
        wd = dr.walking_direction(w.specific_force_frd_mps2, w.quat_b2n_wxyz, 100.0, freq,
                                  forward_leads_vertical=lead)
        err = np.rad2deg(np.abs(frames.wrap_rad(wd.azimuth_rad - w.walking_azimuth_rad)))
        assert np.median(np.abs(err[m] - expect)) < 5.0


def test_constrained_pns_track_and_streaming_equals_batch():
    w = make_walk(60.0, seed=9, device="pocket", stops=(), azimuth_fn=square_azimuth(15.0))
    model = sm.LinearSpeedModel(0.0, 0.7, 0.0)
    offset = float(np.median(w.offset_rad))
    track = dr.pns_batch(w.time_s, w.specific_force_frd_mps2, model, 100.0,
                         device_heading_rad=w.device_heading_rad, heading_offset_rad=offset)
    err_az = np.rad2deg(np.abs(frames.wrap_rad(track.walking_azimuth_rad -
                                               w.walking_azimuth_rad)))
    assert err_az.max() < 1e-6
    nav = dr.PnsNavigator(100.0, model, heading_offset_rad=offset)
    outs = [nav.update(t, f, device_heading_rad=h) for t, f, h in
            zip(w.time_s[:1500], w.specific_force_frd_mps2[:1500], w.device_heading_rad[:1500],
                strict=True)]
    np.testing.assert_allclose([o.north_m for o in outs], track.north_m[:1500], atol=1e-9)
    np.testing.assert_allclose([o.speed_mps for o in outs], track.speed_mps[:1500], atol=1e-9)


def test_unconstrained_streaming_equals_batch():
    w = make_walk(25.0, seed=7, device="hand", move_times_s=(12.0,), move_offsets_deg=(120.0,))
    model = sm.LinearSpeedModel(-0.09, 1.1, 0.06)
    s = dr.PnsSettings(unconstrained=True)
    batch = dr.pns_batch(w.time_s, w.specific_force_frd_mps2, model, 100.0, w.quat_b2n_wxyz,
                         settings=s)
    nav = dr.PnsNavigator(100.0, model, s)
    outs = [nav.update(t, f, q) for t, f, q in
            zip(w.time_s, w.specific_force_frd_mps2, w.quat_b2n_wxyz, strict=True)]
    np.testing.assert_allclose([o.east_m for o in outs], batch.east_m, atol=1e-8)
    psi = np.array([o.walking_azimuth_rad for o in outs])
    late = w.time_s > 2.0  # the first samples are degenerate (sign tie at ~zero amplitude)
    assert np.abs(frames.wrap_rad(psi - batch.walking_azimuth_rad))[late].max() < 1e-8
    assert [i for i, o in enumerate(outs) if o.device_moved] == batch.move_indices.tolist()
    assert batch.move_indices.size == 1
