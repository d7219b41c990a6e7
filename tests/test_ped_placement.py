"""Tests of estimators.pedestrian.placement (leg vs trunk placement from the gyro) on synthetic
rates and on seeded simulations scored against the simulator's device-move truth events."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.pedestrian import features as fe
from estimators.pedestrian import placement as pl
from estimators.pedestrian import steps as st
from navscope.cli import main
from navscope.source import load, open_recording

FS = 100.0


def _rates(t, swing_deg, stride_hz, turn_radps=0.0, rng=None):
    """Gyro (rad/s, 3 axes) of a pitch oscillation ``swing_deg·sin(2π f t)`` about y plus a
    constant yaw rate and white noise."""
    rng = rng or np.random.default_rng(0)
    w = 2 * np.pi * stride_hz
    g = rng.normal(0.0, 0.01, (t.size, 3))
    g[:, 1] += np.radians(swing_deg) * w * np.cos(w * t)
    g[:, 2] += turn_radps
    return g


def test_rotation_rate_spread_ignores_turns_and_axes():
    t = np.arange(0, 20, 1 / FS)
    g = _rates(t, 25.0, 0.9)
    s0 = pl.rotation_rate_spread_radps(g, FS)
    s_turn = pl.rotation_rate_spread_radps(g + [0.0, 0.0, 0.5], FS)  # a steady 29 °/s turn
    np.testing.assert_allclose(s_turn, s0, atol=1e-9)
    rot = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    np.testing.assert_allclose(pl.rotation_rate_spread_radps(g @ rot.T, FS), s0, atol=1e-9)
    # amplitude·ω/√2 for a sinusoid (25° at 0.9 Hz: 1.73 rad/s)
    inner = slice(int(2 * FS), int(18 * FS))
    assert np.median(s0[inner]) == pytest.approx(np.radians(25) * 2 * np.pi * 0.9 / np.sqrt(2),
                                                 rel=0.02)


def test_classify_switches_with_the_placement():
    t = np.arange(0, 60, 1 / FS)
    leg = _rates(t, 22.0, 0.8)                     # slow walker, thigh swing
    hand = _rates(t, 2.0, 0.9, turn_radps=0.3)     # hand bob while turning
    g = np.where((t < 30)[:, None], leg, hand)
    cls = pl.classify_placement(g, FS)
    assert np.all(cls[t < 27] == pl.LEG)
    assert np.all(cls[t > 33] == pl.TRUNK)
    assert cls.dtype == np.int8


def _truth_poses(block, t_s):
    """Pose per sample from the simulator's 'device move a -> b' truth events (scoring only)."""
    moves = [((e.stamp_ns - block.start_ns) / 1e9, e.text.split()[-1])
             for e in block.messages["/truth/events"] if e.text.startswith("device move")]
    first = next(e.text.split()[2] for e in block.messages["/truth/events"]
                 if e.text.startswith("device move"))
    pose = np.full(t_s.size, first, object)
    near = np.zeros(t_s.size, bool)
    for tm, to in moves:
        pose[t_s >= tm] = to
        near |= np.abs(t_s - tm - 0.75) < 3.0  # the 1.5 s move and the 2 s + 5 s windows
    return pose, near


def _imu(path):
    block = load(open_recording(path))
    imu = block.columns["/imu"]
    t = (imu["stamp_ns"] - block.start_ns) / 1e9
    fs = 1 / np.median(np.diff(t))
    walking = st.detect_walking(fe.accel_norm_mps2(imu["accel_mps2"]), fs)
    return block, t, fs, imu["gyro_radps"], walking


@pytest.mark.parametrize("walker", ["A", "B"])
def test_handheld_walk_placement_against_truth(tmp_path, walker):
    path = tmp_path / "hh.mcap"
    assert main(["simulate", "handheld-walk", "-o", str(path), "--duration", "240",
                 "--seed", "3", "--set", f"walk.walker={walker}"]) == 0
    block, t, fs, gyro, walking = _imu(path)
    cls = pl.classify_placement(gyro, fs)
    pose, near = _truth_poses(block, t)
    score = walking & ~near
    expect = np.where(pose == "pocket", pl.LEG, pl.TRUNK)
    assert score.sum() > 100 * fs
    assert (pose[score] == "pocket").any() and (pose[score] != "pocket").any()
    assert np.mean(cls[score] == expect[score]) >= 0.99


def test_pocket_walk_is_leg_while_walking(tmp_path):
    path = tmp_path / "pw.mcap"
    assert main(["simulate", "pocket-walk", "-o", str(path), "--duration", "120",
                 "--seed", "2", "--set", "walk.walker=B"]) == 0
    _block, _t, fs, gyro, walking = _imu(path)
    cls = pl.classify_placement(gyro, fs)
    assert np.mean(cls[walking] == pl.LEG) >= 0.97
