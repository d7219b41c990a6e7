"""WLS PVT on seeded simulations: consistency, fault exclusion, barometer modes, velocity."""

from pathlib import Path

import numpy as np
import pytest

from estimators.gnss import geodesy, pvt, raw_sim
from estimators.gnss.time import C_MPS, F_L1_HZ, gps_to_utc_ns
from recorders.rinex import read_ephemeris_json

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "gps_ephemeris.json"
LAT, LON, H = np.radians(43.5647), np.radians(1.4805), 150.0


@pytest.fixture(scope="module")
def nav():
    return read_ephemeris_json(DATASET)


@pytest.fixture(scope="module")
def sim(nav):
    n = 240
    start = geodesy.geodetic_to_ecef(LAT, LON, H)
    v = geodesy.rot_ecef_to_enu(LAT, LON).T @ np.array([8.0, 6.0, 0.0])
    utc = gps_to_utc_ns(2155, 3 * 86400 + 19 * 3600.0) + np.arange(n) * 2_000_000_000
    pos = start + 2.0 * np.arange(n)[:, None] * v
    vel = np.tile(v, (n, 1))
    eps = raw_sim.simulate_raw(nav.ephemerides, utc, pos, vel, np.random.default_rng(11),
                               iono_alpha=nav.iono_alpha, iono_beta=nav.iono_beta)
    return pos, vel, eps


def _obs(nav, e, pr=None, baro=None, keep=None):
    sl = slice(None) if keep is None else keep
    return pvt.observations_from_ephemerides(
        nav.ephemerides, e.week, e.tow_s, e.prn[sl],
        (e.pseudorange_m if pr is None else pr)[sl], e.doppler_hz[sl], e.cn0_dbhz[sl],
        nav.iono_alpha, nav.iono_beta, baro_height_m=baro)


def test_consistency_against_truth(nav, sim):
    pos, vel, eps = sim
    est = pvt.SppEstimator(pvt.PvtConfig(elevation_mask_deg=5.0))
    nres, nees, verr, derr, uvf = [], [], [], [], []
    for k, e in enumerate(eps):
        s = est.step(_obs(nav, e))
        assert s.valid and s.num_used >= 6
        err = geodesy.ecef_to_enu(s.pos_ecef_m, pos[k])
        nees.append(err @ np.linalg.solve(s.cov_pos_enu_m2, err))
        nres.append(s.normalized_residual[s.used])
        uvf.append(s.unit_variance_factor)
        verr.append(s.vel_ecef_mps - vel[k])
        derr.append(s.clock_drift_mps - C_MPS * e.rx_clock_drift_sps)
        assert s.clock_bias_m["G"] == pytest.approx(C_MPS * e.rx_clock_bias_s, abs=30.0)
    rms_norm = np.sqrt(np.mean(np.concatenate(nres) ** 2))
    assert 0.5 <= rms_norm <= 2.0
    assert 0.5 <= np.sqrt(np.mean(np.square(uvf))) <= 2.0
    assert 0.3 <= np.mean(nees) / 3.0 <= 3.0  # position error consistent with its covariance
    assert np.sqrt(np.mean(np.square(verr))) < 0.1
    assert np.sqrt(np.mean(np.square(derr))) < 0.1
    dop = s.dop
    assert 0.5 < dop.hdop < 2.0 and dop.pdop ** 2 == pytest.approx(dop.hdop**2 + dop.vdop**2)


def test_50m_fault_is_excluded(nav, sim):
    pos, _, eps = sim
    cfg = pvt.PvtConfig(elevation_mask_deg=5.0)
    hits, detected_without, errors, rng = 0, 0, [], np.random.default_rng(4)
    trials = eps[::4]
    for k, e in zip(range(0, len(eps), 4), trials, strict=True):
        j = int(rng.integers(len(e.prn)))
        pr = e.pseudorange_m.copy()
        pr[j] += 50.0
        s = pvt.solve_pvt(_obs(nav, e, pr), cfg)
        hits += s.excluded == [("G", int(e.prn[j]))]
        errors.append(np.linalg.norm(s.pos_ecef_m - pos[k]))
        raw = pvt.solve_pvt(_obs(nav, e, pr), pvt.PvtConfig(elevation_mask_deg=5.0,
                                                              fault_exclusion=False))
        detected_without += raw.chi2 > raw.chi2_threshold
        assert not raw.excluded
    assert hits >= 0.9 * len(trials)
    assert detected_without >= 0.9 * len(trials)
    assert np.sqrt(np.mean(np.square(errors))) < 10.0
    # fault-free epochs: the test rarely fires (Pfa 1e-3 per epoch, coloured multipath aside)
    clean = sum(bool(pvt.solve_pvt(_obs(nav, e), cfg).excluded) for e in trials)
    assert clean <= 0.1 * len(trials)


def test_barometer_modes_shrink_vdop_and_fix_with_three_satellites(nav, sim):
    pos, _, eps = sim
    vdop = {m: [] for m in pvt.BARO_MODES}
    verr = {m: [] for m in pvt.BARO_MODES}
    for k, e in enumerate(eps[::10]):
        truth_h = geodesy.ecef_to_geodetic(pos[10 * k])[2]
        for m in pvt.BARO_MODES:
            s = pvt.solve_pvt(_obs(nav, e, baro=truth_h + 1.0),
                              pvt.PvtConfig(baro_mode=m, sigma_baro_m=2.0))
            assert s.valid and s.baro_mode == m
            vdop[m].append(s.dop.vdop)
            verr[m].append(s.height_m - truth_h)
    assert np.all(np.array(vdop["pseudorange"]) < np.array(vdop["none"]))
    assert np.all(np.array(vdop["fixed_height"]) == 0.0)
    assert np.sqrt(np.mean(np.square(verr["pseudorange"]))) < np.sqrt(np.mean(
        np.square(verr["none"])))
    np.testing.assert_allclose(verr["fixed_height"], 1.0, atol=1e-6)
    # three satellites: only the fixed-height mode (3 unknowns) gives a fix
    e = eps[0]
    top3 = np.argsort(e.el_rad)[-3:]
    truth_h = geodesy.ecef_to_geodetic(pos[0])[2]
    none3 = pvt.solve_pvt(_obs(nav, e, keep=top3), pvt.PvtConfig())
    fixed3 = pvt.solve_pvt(_obs(nav, e, keep=top3, baro=truth_h),
                           pvt.PvtConfig(baro_mode="fixed_height"))
    assert not none3.valid and fixed3.valid and fixed3.dof == 0
    assert np.linalg.norm(fixed3.pos_ecef_m - pos[0]) < 50.0
    with pytest.raises(ValueError):
        pvt.PvtConfig(baro_mode="bogus")


def test_elevation_mask_and_cn0_weights(nav, sim):
    _, _, eps = sim
    e = eps[5]
    obs = _obs(nav, e)
    s = pvt.solve_pvt(obs, pvt.PvtConfig(elevation_mask_deg=30.0))
    assert s.valid
    assert np.all(np.degrees(s.el_rad[s.used]) >= 30.0)
    assert np.all(~s.used[np.degrees(s.el_rad) < 30.0])
    np.testing.assert_allclose(s.sigma_m[s.used], pvt.pseudorange_sigma_m(obs.cn0_dbhz)[s.used])
    assert np.ptp(s.sigma_m[s.used]) > 0.2  # weights really differ between satellites
    flat = pvt.solve_pvt(_obs(nav, e), pvt.PvtConfig(cn0_weighting=False))
    assert np.all(flat.sigma_m[flat.used] == 3.0)


def test_two_constellations_two_clocks(nav, sim):
    pos, _, eps = sim
    e = eps[20]
    obs = _obs(nav, e)
    system = np.where(np.arange(len(obs.prn)) % 2 == 0, "G", "E")
    pr = obs.pseudorange_m + np.where(system == "E", 120.0, 0.0)  # inter-system bias 120 m
    multi = pvt.GnssObservations(
        rx_tow_s=obs.rx_tow_s, prn=obs.prn, sat_pos_ecef_m=obs.sat_pos_ecef_m,
        sat_clock_s=obs.sat_clock_s, pseudorange_m=pr, sat_vel_ecef_mps=obs.sat_vel_ecef_mps,
        sat_clock_drift_sps=obs.sat_clock_drift_sps, doppler_hz=obs.doppler_hz,
        cn0_dbhz=obs.cn0_dbhz, system=system, iono_alpha=obs.iono_alpha,
        iono_beta=obs.iono_beta, rx_week=obs.rx_week)
    s = pvt.solve_pvt(multi, pvt.PvtConfig(elevation_mask_deg=5.0))
    single = pvt.solve_pvt(obs, pvt.PvtConfig(elevation_mask_deg=5.0))
    assert set(s.clock_bias_m) == {"E", "G"}
    assert s.clock_bias_m["E"] - s.clock_bias_m["G"] == pytest.approx(120.0, abs=8.0)
    assert np.linalg.norm(s.pos_ecef_m - pos[20]) < 25.0
    assert s.dof == single.dof - 1


def test_observations_for_many_epochs_equal_one_by_one(nav, sim):
    """The vectorised orbit evaluation over epochs returns each epoch's own observations,
    also with an unknown PRN and an epoch without any usable satellite."""
    _, _, eps = sim
    epochs = []
    for k, e in enumerate(eps[:20]):
        prn = np.array(e.prn)
        if k == 3:
            prn[0] = 99  # no ephemeris: dropped from that epoch only
        if k == 7:
            prn[:] = 99
        epochs.append(dict(rx_week=e.week, rx_tow_s=e.tow_s, prn=prn,
                           pseudorange_m=e.pseudorange_m, doppler_hz=e.doppler_hz,
                           cn0_dbhz=e.cn0_dbhz, iono_alpha=nav.iono_alpha,
                           iono_beta=nav.iono_beta))
    batch = pvt.observations_for_epochs(nav.ephemerides, epochs)
    assert len(batch[7].prn) == 0 and len(batch[3].prn) == len(eps[3].prn) - 1
    for kw, b in zip(epochs, batch, strict=True):
        one = pvt.observations_from_ephemerides(nav.ephemerides, **kw)
        np.testing.assert_array_equal(b.prn, one.prn)
        np.testing.assert_allclose(b.sat_pos_ecef_m, one.sat_pos_ecef_m, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b.sat_clock_s, one.sat_clock_s, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(b.pseudorange_m, one.pseudorange_m)
        np.testing.assert_array_equal(b.doppler_hz, one.doppler_hz)
    sol = pvt.SppEstimator(pvt.PvtConfig()).step(batch[3])
    assert sol.valid


def test_compiled_models_equal_the_vectorised_ones():
    """The scalar models of the compiled solver kernel = the numpy models of geodesy and
    atmosphere (troposphere, Klobuchar on L1 and L5, geodetic conversion)."""
    from estimators.gnss import _pvt_kernel as kern
    from estimators.gnss import atmosphere as atm
    from estimators.gnss.time import F_L5_HZ

    rng = np.random.default_rng(8)
    alpha = np.array([0.1118e-07, -0.7451e-08, -0.5961e-07, 0.1192e-06])
    beta = np.array([0.1167e+06, -0.2294e+06, -0.1311e+06, 0.1049e+07])
    coef = np.empty(6)
    for _ in range(200):
        lat, lon = rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(-np.pi, np.pi)
        h = rng.uniform(-700.0, 1.2e4)
        pos = geodesy.geodetic_to_ecef(lat, lon, h)
        np.testing.assert_allclose(kern.geodetic(*pos), geodesy.ecef_to_geodetic(pos),
                                   rtol=0, atol=1e-7)
        el = rng.uniform(-0.2, np.pi / 2, 6)
        az = rng.uniform(0.0, 2 * np.pi, 6)
        ok, zhd, zwd = kern.tropo_site(lat, h, 0.5, coef)
        slant = [kern.tropo_slant(e, h, zhd, zwd, coef) if ok else 0.0 for e in el]
        np.testing.assert_allclose(slant, atm.tropo_delay_m(lat, h, el), rtol=1e-13, atol=1e-15)
        tow = rng.uniform(0.0, 604800.0)
        for f in (F_L1_HZ, F_L5_HZ):
            iono = [kern.klobuchar_m(lat, lon, e, a, tow, alpha, beta, f)
                    for e, a in zip(np.abs(el), az, strict=True)]
            np.testing.assert_allclose(iono, atm.klobuchar_delay_m(lat, lon, np.abs(el), az, tow,
                                                                   alpha, beta, f),
                                       rtol=1e-12)
    # the Niell table's latitudes and ends, both hemispheres, the height limits
    el = np.array([-0.1, 0.0, np.radians(0.5), np.radians(1.0), 0.3, 1.2, np.pi / 2])
    for lat in np.radians([0.0, 10.0, 15.0, 30.0, 37.5, 45.0, 60.0, 75.0, 80.0, 90.0]):
        for sign in (1.0, -1.0):
            for h in (-600.0, -500.0, -100.0, 0.0, 2500.0, 9999.0, 1e4, 4e4):
                ok, zhd, zwd = kern.tropo_site(sign * lat, h, 0.6, coef)
                slant = [kern.tropo_slant(e, h, zhd, zwd, coef) if ok else 0.0 for e in el]
                np.testing.assert_allclose(slant, atm.tropo_delay_m(sign * lat, h, el, 0.6),
                                           rtol=1e-13, atol=1e-15)


def test_degenerate_inputs_give_invalid_solutions(nav, sim):
    """Singular geometry, a start far from the Earth, no finite measurement."""
    pos, _, eps = sim
    obs = _obs(nav, eps[0])
    same = pvt.GnssObservations(
        rx_tow_s=obs.rx_tow_s, prn=obs.prn, sat_pos_ecef_m=np.tile(obs.sat_pos_ecef_m[0],
                                                                   (len(obs.prn), 1)),
        sat_clock_s=obs.sat_clock_s, pseudorange_m=obs.pseudorange_m, rx_week=obs.rx_week)
    bad = pvt.solve_pvt(same, pvt.PvtConfig(elevation_mask_deg=0.0))
    assert not bad.valid and "no convergence" in bad.message and not bad.used.any()
    # from 100 km off the Earth's centre: no atmosphere until near the Earth, same fix
    far = pvt.solve_pvt(obs, pvt.PvtConfig(), initial_pos_ecef_m=np.array([1e5, 0.0, 0.0]))
    near = pvt.solve_pvt(obs, pvt.PvtConfig())
    assert far.valid and np.linalg.norm(far.pos_ecef_m - near.pos_ecef_m) < 1e-6
    nan_obs = pvt.GnssObservations(
        rx_tow_s=obs.rx_tow_s, prn=obs.prn, sat_pos_ecef_m=obs.sat_pos_ecef_m,
        sat_clock_s=obs.sat_clock_s, pseudorange_m=np.full(len(obs.prn), np.nan))
    assert pvt.solve_pvt(nan_obs).message == "no usable measurement"
    assert not pvt.solve_pvt(nan_obs, initial_pos_ecef_m=pos[0]).valid
