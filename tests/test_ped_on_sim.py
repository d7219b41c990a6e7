"""PNS estimators on the project's walking simulator (estimators.sim), true attitude given."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from estimators import frames
from estimators.pedestrian import dead_reckoning as dr
from estimators.pedestrian import features as fe
from estimators.pedestrian import step_frequency as sf
from estimators.pedestrian import steps as st

sim_ped = pytest.importorskip("estimators.sim.pedestrian")
sim_pl = pytest.importorskip("estimators.sim.placement")


@pytest.fixture(scope="module")
def walk():
    return sim_ped.simulate_walk(sim_ped.WalkSettings(), np.random.default_rng(1))


@pytest.mark.parametrize("kind,dir_tol_deg", [("pocket", 5.0), ("belt", 5.0),
                                              ("handheld", 7.0)])
def test_sim_steps_frequency_direction(walk, kind, dir_tol_deg):
    fs = walk.time_s.size / (walk.time_s[-1] - walk.time_s[0] + 1 / 100.0)
    dev = sim_pl.simulate_placement(walk, sim_pl.PlacementSettings(kind=kind),
                                    np.random.default_rng(2), 0.76, 150.0)
    a = fe.accel_norm_mps2(dev.specific_force_frd_mps2)
    det = st.detect_steps(a, fs)
    n_true = walk.step_times_s.size
    assert abs(det.count - n_true) <= max(0.02 * n_true, 2), (det.count, n_true)
    f = sf.sliding_periodogram_frequency(a, fs, 2.0, centred=True)
    inner = ndimage.binary_erosion(walk.is_walking, iterations=int(1.5 * fs))
    assert np.sqrt(np.mean((f[inner] - walk.step_freq_hz[inner]) ** 2)) <= 0.05
    walking = st.sliding_variance(a, fs, 1.0) > 0.25
    fc = sf.sliding_periodogram_frequency(a, fs, 2.0)
    u = dr.unconstrained_walking_azimuth(dev.specific_force_frd_mps2, dev.quat_nb_wxyz, fs, fc,
                                         walking)
    err = np.rad2deg(np.abs(frames.wrap_rad(u.azimuth_rad - walk.walking_heading_rad)))
    m = walk.is_walking & walking
    assert err[m].mean() <= dir_tol_deg, err[m].mean()
