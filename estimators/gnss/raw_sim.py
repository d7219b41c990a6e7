"""Raw GNSS measurement simulation (pseudorange, Doppler, C/N0) with the estimators' own models.

The same orbit (:mod:`estimators.gnss.orbit`), atmosphere and geodesy code as the estimators;
deterministic given the ``numpy.random.Generator`` (all random draws are made up front, in a
fixed order, for every epoch and every PRN 1..32, whatever the visibility).

Measurement model at receiver time tag t_r (receiver clock, = the epoch given), true GPS time
t = t_r - b_u, transmit time t - tau (light-time solution, Earth rotation included):

- ``pseudorange_m = range_true_m + c*b_u - c*dt_sat + iono_m + tropo_m + multipath_m + noise_m``
- ``doppler_hz = doppler_sat_true_hz + doppler_user_true_hz + doppler_rx_clock_hz + noise_hz``
  with ``doppler_sat_true_hz = -(f/c) u.v_sat + f*drift_sat``, ``doppler_user_true_hz =
  (f/c) u.v_user`` and ``doppler_rx_clock_hz = -f*drift_u`` (positive = approaching).

Receiver clock: two-state (bias s, drift s/s) TCXO from Allan constants with the continuous
model of THESIS_NOTES §5.2 (Brown & Hwang values h0 = 2e-19, h-1 = 7e-21, h-2 = 2e-20); no clock
steering. Truth positions are taken at the tag times (the ~1 ms tag/true offset moves a 30 m/s
vehicle by 3 cm; ignored).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.gnss.atmosphere import klobuchar_delay_m, tropo_delay_m
from estimators.gnss.geodesy import ecef_to_geodetic, rot_ecef_to_enu
from estimators.gnss.orbit import as_table, satellite_state_at_reception, select_index_table
from estimators.gnss.pvt import pseudorange_sigma_m
from estimators.gnss.time import C_MPS, F_L1_HZ, utc_ns_to_gps
from estimators.sim.processes import gauss_markov_coefficients

N_PRN = 32


@dataclass(frozen=True)
class ClockAllan:
    """Oscillator Allan-variance (power-law) coefficients: h0 (white FM), h_m1 (flicker FM),
    h_m2 (random-walk FM). Defaults: TCXO (Brown & Hwang). OCXO: 8e-20, 2e-21, 4e-23;
    rubidium: 2e-20, 7e-24, 4e-29."""

    h0: float = 2e-19
    h_m1: float = 7e-21
    h_m2: float = 2e-20


def clock_process_noise_s2(dt_s: float, allan: ClockAllan = ClockAllan()) -> np.ndarray:
    """2x2 process-noise covariance of the (bias s, drift s/s) clock over ``dt_s`` seconds.

    Continuous model valid at any step: S_f = h0/2, S_g = 2 pi^2 h-2; q11 = S_f dt +
    S_g dt^3/3 + 2 h-1 dt^2 (flicker folded into q11), q12 = S_g dt^2/2, q22 = S_g dt
    (THESIS_NOTES §5.2). Multiply by c^2 for metres.
    """
    s_f = allan.h0 / 2.0
    s_g = 2.0 * np.pi**2 * allan.h_m2
    q11 = s_f * dt_s + s_g * dt_s**3 / 3.0 + 2.0 * allan.h_m1 * dt_s**2
    q12 = s_g * dt_s**2 / 2.0
    q22 = s_g * dt_s
    return np.array([[q11, q12], [q12, q22]])


@dataclass
class RawSimConfig:
    """Settings of :func:`simulate_raw` (documented defaults; estimators do not read them)."""

    elevation_mask_deg: float = 5.0
    sigma_pseudorange_m: float = 3.0  # white code noise at cn0_ref_dbhz
    sigma_doppler_hz: float = 0.1  # white Doppler noise at cn0_ref_dbhz
    cn0_ref_dbhz: float = 45.0
    multipath_sigma_m: float = 1.0  # first-order Gauss-Markov, per satellite
    multipath_tau_s: float = 20.0
    cn0_zenith_dbhz: float = 50.0  # C/N0 = horizon + (zenith - horizon) * sin(el)
    cn0_horizon_dbhz: float = 35.0
    cn0_noise_db: float = 0.5
    allan: ClockAllan = field(default_factory=ClockAllan)
    initial_clock_bias_s: float | None = None  # None: drawn U(-1e-4, 1e-4) s
    initial_clock_drift_sps: float | None = None  # None: drawn N(0, (2e-7)^2)
    apply_ionosphere: bool = True  # needs alpha/beta
    apply_troposphere: bool = True
    relative_humidity: float = 0.5
    tgd_scale: float = 1.0  # 1 for L1 C/A
    freq_hz: float = F_L1_HZ


@dataclass
class RawEpoch:
    """Measurements of one epoch (arrays over the K satellites tracked, sorted by PRN).

    Truth fields: ``range_true_m`` (geometric, reception ECEF frame), ``doppler_sat_true_hz``
    (satellite motion + satellite clock drift), ``doppler_user_true_hz`` (user motion),
    ``doppler_rx_clock_hz`` (receiver oscillator), and the error terms that build the pseudorange.
    """

    utc_ns: int  # receiver time tag, Unix UTC ns
    week: int  # receiver time tag, GPS week
    tow_s: float  # receiver time tag, GPS time of week
    rx_clock_bias_s: float
    rx_clock_drift_sps: float
    prn: np.ndarray
    pseudorange_m: np.ndarray
    doppler_hz: np.ndarray
    cn0_dbhz: np.ndarray
    el_rad: np.ndarray
    az_rad: np.ndarray
    range_true_m: np.ndarray
    doppler_sat_true_hz: np.ndarray
    doppler_user_true_hz: np.ndarray
    doppler_rx_clock_hz: np.ndarray
    sat_clock_m: np.ndarray  # c * dt_sat (incl. relativistic and TGD)
    iono_m: np.ndarray
    tropo_m: np.ndarray
    multipath_m: np.ndarray
    noise_m: np.ndarray
    doppler_noise_hz: np.ndarray
    sat_pos_ecef_m: np.ndarray  # at transmit time, reception ECEF frame


def simulate_clock(utc_ns, rng: np.random.Generator, allan: ClockAllan = ClockAllan(),
                   initial_bias_s: float | None = None, initial_drift_sps: float | None = None):
    """(bias_s (T,), drift_sps (T,)) of a free-running receiver clock at the epochs ``utc_ns``.

    Exact discrete propagation x_k+1 = [[1, dt], [0, 1]] x_k + w_k, w_k ~ N(0, Q(dt)).
    Draws: 2 initial values (always drawn, used unless given) then 2 normals per epoch.
    """
    t = np.asarray(utc_ns, dtype=np.int64)
    draw_bias = rng.uniform(-1e-4, 1e-4)
    draw_drift = 2e-7 * rng.standard_normal()
    bias0 = draw_bias if initial_bias_s is None else initial_bias_s
    drift0 = draw_drift if initial_drift_sps is None else initial_drift_sps
    white = rng.standard_normal((t.size, 2))
    bias = np.empty(t.size)
    drift = np.empty(t.size)
    b, d = bias0, drift0
    for k in range(t.size):
        if k > 0:
            dt = (t[k] - t[k - 1]) * 1e-9
            chol = np.linalg.cholesky(clock_process_noise_s2(dt, allan) + np.diag([1e-40, 1e-40]))
            w = chol @ white[k]
            b, d = b + d * dt + w[0], d + w[1]
        bias[k], drift[k] = b, d
    return bias, drift


def gauss_markov(utc_ns, sigma, tau_s: float, white: np.ndarray) -> np.ndarray:
    """First-order Gauss-Markov sequences (T, M) from unit normals ``white`` (T, M).

    Stationary start; x_k+1 = a x_k + sigma sqrt(1 - a^2) w, a = exp(-dt/tau), with the shared
    coefficients of :func:`estimators.sim.processes.gauss_markov_coefficients` (any epoch spacing).
    """
    t = np.asarray(utc_ns, dtype=np.int64)
    out = np.empty_like(white)
    out[0] = sigma * white[0]
    for k in range(1, t.size):
        phi, q = gauss_markov_coefficients((t[k] - t[k - 1]) * 1e-9, sigma, tau_s)
        out[k] = phi * out[k - 1] + q * white[k]
    return out


def simulate_raw(ephemerides, utc_ns, pos_ecef_m, vel_ecef_mps, rng: np.random.Generator,
                 config: RawSimConfig | None = None, iono_alpha=None, iono_beta=None,
                 visibility_mask=None, cn0_offset_db=None) -> list[RawEpoch]:
    """Simulate raw L1 C/A measurements for a receiver trajectory.

    ``utc_ns`` (T,) receiver time tags (Unix UTC ns); ``pos_ecef_m``/``vel_ecef_mps`` (T, 3)
    truth at those epochs. ``ephemerides``: list of GpsEphemeris (closest valid toe used per
    epoch/PRN). ``visibility_mask`` (T, 32) bool, True = PRN (column prn-1) may be tracked;
    ``cn0_offset_db`` (T, 32) added to the elevation C/N0 model (e.g. urban attenuation).
    Satellites below the elevation mask or without a valid ephemeris are not output.
    """
    cfg = config or RawSimConfig()
    ephs = list(ephemerides)
    t_ns = np.asarray(utc_ns, dtype=np.int64)
    n_t = t_ns.size
    pos = np.asarray(pos_ecef_m, dtype=np.float64).reshape(n_t, 3)
    vel = np.asarray(vel_ecef_mps, dtype=np.float64).reshape(n_t, 3)
    # random draws, fixed order
    bias, drift = simulate_clock(t_ns, rng, cfg.allan, cfg.initial_clock_bias_s,
                                 cfg.initial_clock_drift_sps)
    mp = gauss_markov(t_ns, cfg.multipath_sigma_m, cfg.multipath_tau_s,
                      rng.standard_normal((n_t, N_PRN)))
    w_pr = rng.standard_normal((n_t, N_PRN))
    w_dop = rng.standard_normal((n_t, N_PRN))
    w_cn0 = rng.standard_normal((n_t, N_PRN))

    week, tow = utc_ns_to_gps(t_ns)
    week = np.atleast_1d(week)
    tow = np.atleast_1d(tow)
    prns = np.arange(1, N_PRN + 1)
    sel = select_index_table(ephs, prns, week, tow) if ephs else np.full((n_t, N_PRN), -1)
    ok = sel >= 0
    if visibility_mask is not None:
        ok &= np.asarray(visibility_mask, dtype=bool).reshape(n_t, N_PRN)
    ti, pj = np.nonzero(ok)
    f = cfg.freq_hz
    if ti.size:
        table = as_table(ephs).take(sel[ti, pj])
        true_tow = tow[ti] - bias[ti]
        geo = satellite_state_at_reception(table, week[ti], true_tow, pos[ti],
                                           tgd_scale=cfg.tgd_scale)
        st = geo.state
        rng_true, sat_pos = geo.range_m, st.pos_ecef_m
        u = (sat_pos - pos[ti]) / rng_true[:, None]
        lat, lon, hgt = ecef_to_geodetic(pos[ti])
        enu = np.einsum("nij,nj->ni", rot_ecef_to_enu(lat, lon), u)
        el = np.arcsin(np.clip(enu[:, 2], -1, 1))
        az = np.mod(np.arctan2(enu[:, 0], enu[:, 1]), 2 * np.pi)
        iono = np.zeros(ti.size)
        if cfg.apply_ionosphere and iono_alpha is not None and iono_beta is not None:
            iono = klobuchar_delay_m(lat, lon, el, az, true_tow, iono_alpha, iono_beta, f)
        tropo = (tropo_delay_m(lat, hgt, el, cfg.relative_humidity) if cfg.apply_troposphere
                 else np.zeros(ti.size))
        cn0 = cfg.cn0_horizon_dbhz + (cfg.cn0_zenith_dbhz - cfg.cn0_horizon_dbhz) * np.sin(
            np.maximum(el, 0.0))
        if cn0_offset_db is not None:
            cn0 = cn0 + np.asarray(cn0_offset_db, dtype=np.float64).reshape(n_t, N_PRN)[ti, pj]
        cn0 = cn0 + cfg.cn0_noise_db * w_cn0[ti, pj]
        noise = pseudorange_sigma_m(cn0, cfg.sigma_pseudorange_m, cfg.cn0_ref_dbhz) * w_pr[ti, pj]
        dnoise = pseudorange_sigma_m(cn0, cfg.sigma_doppler_hz, cfg.cn0_ref_dbhz) * w_dop[ti, pj]
        multipath = mp[ti, pj]
        sat_clock_m = C_MPS * st.clock_bias_s
        pr = rng_true + C_MPS * bias[ti] - sat_clock_m + iono + tropo + multipath + noise
        d_sat = -f / C_MPS * np.sum(u * st.vel_ecef_mps, axis=1) + f * st.clock_drift_sps
        d_user = f / C_MPS * np.sum(u * vel[ti], axis=1)
        d_clk = -f * drift[ti]
        dop = d_sat + d_user + d_clk + dnoise
        visible = el >= np.radians(cfg.elevation_mask_deg)
    else:
        z = np.zeros(0)
        rng_true = el = az = iono = tropo = cn0 = noise = dnoise = multipath = z
        sat_clock_m = pr = d_sat = d_user = d_clk = dop = z
        sat_pos = np.zeros((0, 3))
        visible = np.zeros(0, bool)
    starts = np.searchsorted(ti, np.arange(n_t + 1))
    epochs: list[RawEpoch] = []
    for k in range(n_t):
        rows = np.arange(starts[k], starts[k + 1])
        sl = rows[visible[rows]]
        epochs.append(RawEpoch(
            utc_ns=int(t_ns[k]), week=int(week[k]), tow_s=float(tow[k]),
            rx_clock_bias_s=float(bias[k]), rx_clock_drift_sps=float(drift[k]),
            prn=prns[pj[sl]], pseudorange_m=pr[sl], doppler_hz=dop[sl], cn0_dbhz=cn0[sl],
            el_rad=el[sl], az_rad=az[sl], range_true_m=rng_true[sl],
            doppler_sat_true_hz=d_sat[sl], doppler_user_true_hz=d_user[sl],
            doppler_rx_clock_hz=d_clk[sl], sat_clock_m=sat_clock_m[sl], iono_m=iono[sl],
            tropo_m=tropo[sl], multipath_m=multipath[sl], noise_m=noise[sl],
            doppler_noise_hz=dnoise[sl], sat_pos_ecef_m=sat_pos[sl],
        ))
    return epochs
