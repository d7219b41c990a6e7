"""Single-point positioning: iterative weighted least squares PVT (thesis §2.1.3, Appendix C).

Position and one receiver clock bias per constellation from pseudoranges; velocity and clock
drift from Dopplers; DOPs; residuals; a chi-square residual test with one-at-a-time fault
exclusion (largest normalised residual); elevation mask; C/N0 weighting; and the three barometer
modes of thesis §4.1.3 (THESIS_NOTES §3.1):

- ``"none"``: GNSS only (x, y, z, clocks);
- ``"pseudorange"``: the barometric altitude as a fictitious pseudorange measured from the
  Earth's centre (range |r_user| to a "satellite" at the origin, no clock term);
- ``"fixed_height"``: the altitude taken as a known vertical coordinate; 3 unknowns
  (east, north, clock) — usable with only 3 satellites.

Measurement models (metres, ECEF, reception frame; b = receiver clock in m, dt_s = sat clock):
``pr = |r_s - r_u| + b_sys - c*dt_s + I + T + e`` and
``-lambda*doppler = u.(v_s - v_u) + c*drift_u - c*drift_s + e`` (u = unit vector user->sat,
Doppler positive when approaching). Inputs are a :class:`GnssObservations`; satellite states may
come from any constellation's orbit code, :func:`observations_from_ephemerides` does it for GPS.

The per-epoch loops (Gauss-Newton, elevation mask, exclusions, Doppler WLS) run over all
satellites of the epoch in the compiled kernel :mod:`estimators.gnss._pvt_kernel` (numba);
the satellite states of many epochs are evaluated at once by :func:`observations_for_epochs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.stats import chi2 as _chi2

from estimators.gnss import _pvt_kernel as _kernel
from estimators.gnss.geodesy import ecef_to_geodetic, geodetic_to_ecef
from estimators.gnss.orbit import (
    EphemerisTable,
    satellite_state,
    select_index_table,
    transmit_time,
)
from estimators.gnss.time import C_MPS, F_L1_HZ

BARO_MODES = ("none", "pseudorange", "fixed_height")


def pseudorange_sigma_m(cn0_dbhz, sigma_ref_m: float = 3.0, cn0_ref_dbhz: float = 45.0):
    """1-sigma pseudorange noise (m) for C/N0 (dB-Hz): ``sigma_ref * 10^((cn0_ref - cn0)/20)``.

    Code-tracking jitter variance is inversely proportional to C/N0 (Kaplan & Hegarty §5.6);
    NaN C/N0 gives ``sigma_ref``. Shared by the simulator and the estimators.
    """
    cn0 = np.asarray(cn0_dbhz, dtype=np.float64)
    scale = np.where(np.isfinite(cn0), 10.0 ** ((cn0_ref_dbhz - cn0) / 20.0), 1.0)
    return sigma_ref_m * scale


@dataclass
class PvtConfig:
    """Settings of :func:`solve_pvt` (all explicit, logged by navscope)."""

    elevation_mask_deg: float = 10.0
    sigma_pseudorange_m: float = 3.0  # 1-sigma at cn0_ref_dbhz (or for every satellite)
    sigma_doppler_hz: float = 0.2  # 1-sigma at cn0_ref_dbhz
    cn0_weighting: bool = True
    cn0_ref_dbhz: float = 45.0
    apply_troposphere: bool = True
    apply_ionosphere: bool = True  # Klobuchar, when the observations carry alpha/beta
    baro_mode: str = "none"  # one of BARO_MODES
    sigma_baro_m: float = 3.0
    chi2_pfa: float = 1e-3  # false-alarm probability of the residual test
    fault_exclusion: bool = True
    max_exclusions: int = 3
    max_iterations: int = 15
    convergence_m: float = 1e-4
    relative_humidity: float = 0.5

    def __post_init__(self):
        if self.baro_mode not in BARO_MODES:
            raise ValueError(f"baro_mode must be one of {BARO_MODES}, got {self.baro_mode!r}")


@dataclass
class GnssObservations:
    """One epoch of measurements with the satellite states at their transmit times.

    Arrays have length N (one entry per measurement). ``sat_pos_ecef_m``/``sat_vel_ecef_mps``:
    ECEF at transmit time, frame of the transmit instant (the solver applies the Earth rotation).
    ``sat_clock_s``: satellite clock correction incl. relativistic and group delay terms (s);
    ``system``: constellation letter per measurement ('G', 'E', ...), one clock bias each.
    ``baro_height_m``: barometric ellipsoidal height for the baro modes (None: not available).
    """

    rx_tow_s: float
    prn: np.ndarray
    sat_pos_ecef_m: np.ndarray
    sat_clock_s: np.ndarray
    pseudorange_m: np.ndarray
    sat_vel_ecef_mps: np.ndarray | None = None
    sat_clock_drift_sps: np.ndarray | None = None
    doppler_hz: np.ndarray | None = None
    cn0_dbhz: np.ndarray | None = None
    system: np.ndarray | None = None
    freq_hz: np.ndarray | None = None
    iono_alpha: tuple | None = None
    iono_beta: tuple | None = None
    baro_height_m: float | None = None
    rx_week: int = 0

    def __post_init__(self):
        n = len(self.prn)
        self.prn = np.asarray(self.prn, dtype=np.int64)
        self.sat_pos_ecef_m = np.asarray(self.sat_pos_ecef_m, dtype=np.float64).reshape(n, 3)
        self.sat_clock_s = np.asarray(self.sat_clock_s, dtype=np.float64)
        self.pseudorange_m = np.asarray(self.pseudorange_m, dtype=np.float64)
        if self.system is None:
            self.system = np.full(n, "G")
        self.system = np.asarray(self.system).astype(str)
        if self.freq_hz is None:
            self.freq_hz = np.full(n, F_L1_HZ)
        self.freq_hz = np.broadcast_to(np.asarray(self.freq_hz, dtype=np.float64), (n,))
        if self.cn0_dbhz is None:
            self.cn0_dbhz = np.full(n, np.nan)
        self.cn0_dbhz = np.asarray(self.cn0_dbhz, dtype=np.float64)


def observations_from_ephemerides(ephemerides, rx_week: int, rx_tow_s: float, prn,
                                  pseudorange_m, doppler_hz=None, cn0_dbhz=None,
                                  iono_alpha=None, iono_beta=None, baro_height_m=None,
                                  tgd_scale: float = 1.0) -> GnssObservations:
    """GPS L1 observations with satellite states from broadcast ephemerides.

    ``rx_tow_s`` is the receiver time tag (GPS time of week, receiver clock). Satellites with
    no valid ephemeris are dropped. Transmit time per IS-GPS-200 §20.3.3.3.3.1.
    """
    return observations_for_epochs(ephemerides, [dict(
        rx_week=rx_week, rx_tow_s=rx_tow_s, prn=prn, pseudorange_m=pseudorange_m,
        doppler_hz=doppler_hz, cn0_dbhz=cn0_dbhz, iono_alpha=iono_alpha, iono_beta=iono_beta,
        baro_height_m=baro_height_m)], tgd_scale)[0]


def observations_for_epochs(ephemerides, epochs: list[dict], tgd_scale: float = 1.0
                            ) -> list[GnssObservations]:
    """:func:`observations_from_ephemerides` for many epochs (each a dict of its keyword
    arguments) with one vectorised ephemeris selection and orbit evaluation for all of them."""
    ephs = list(ephemerides)
    prns = [np.asarray(e["prn"], dtype=np.int64) for e in epochs]
    weeks = np.array([int(e["rx_week"]) for e in epochs], np.int64)
    tows = np.array([float(e["rx_tow_s"]) for e in epochs], np.float64)
    prn_all = np.unique(np.concatenate(prns)) if epochs else np.zeros(0, np.int64)
    sel = (select_index_table(ephs, prn_all, weeks, tows) if ephs and prn_all.size
           else np.full((len(epochs), prn_all.size), -1, np.int64))
    rows = [sel[k, np.searchsorted(prn_all, prn)] for k, prn in enumerate(prns)]
    keeps = [r >= 0 for r in rows]
    rows = [r[keep] for r, keep in zip(rows, keeps, strict=True)]
    ep = np.repeat(np.arange(len(rows)), [r.size for r in rows])
    flat = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    pr_flat = np.concatenate([np.asarray(e["pseudorange_m"], np.float64)[keep]
                              for e, keep in zip(epochs, keeps, strict=True)] or [np.zeros(0)])
    if flat.size:
        tab = EphemerisTable.from_list(ephs).take(flat)
        _, tx_tow = transmit_time(tab, weeks[ep], tows[ep], pr_flat, tgd_scale)
        st = satellite_state(tab, weeks[ep], tx_tow, tgd_scale)
    out, start = [], 0
    for e, prn, keep in zip(epochs, prns, keeps, strict=True):
        n = int(keep.sum())
        dop = None if e.get("doppler_hz") is None else np.asarray(e["doppler_hz"], np.float64)
        cn0 = None if e.get("cn0_dbhz") is None else np.asarray(e["cn0_dbhz"], np.float64)
        common = dict(rx_tow_s=e["rx_tow_s"], iono_alpha=e.get("iono_alpha"),
                      iono_beta=e.get("iono_beta"), baro_height_m=e.get("baro_height_m"),
                      rx_week=e["rx_week"])
        if n == 0:
            empty = np.zeros(0)
            out.append(GnssObservations(
                prn=np.zeros(0, int), sat_pos_ecef_m=np.zeros((0, 3)), sat_clock_s=empty,
                pseudorange_m=empty, sat_vel_ecef_mps=np.zeros((0, 3)),
                sat_clock_drift_sps=empty, doppler_hz=empty if dop is not None else None,
                cn0_dbhz=empty, system=None, freq_hz=None, **common))
            continue
        sl = slice(start, start + n)
        start += n
        out.append(GnssObservations(
            prn=prn[keep], sat_pos_ecef_m=st.pos_ecef_m[sl], sat_clock_s=st.clock_bias_s[sl],
            pseudorange_m=pr_flat[sl], sat_vel_ecef_mps=st.vel_ecef_mps[sl],
            sat_clock_drift_sps=st.clock_drift_sps[sl],
            doppler_hz=None if dop is None else dop[keep],
            cn0_dbhz=None if cn0 is None else cn0[keep], **common))
    return out


@dataclass
class Dop:
    """Dilutions of precision (unitless). Baro rows enter with weight (sigma_pr/sigma_baro)^2;
    ``vdop`` is 0 in ``fixed_height`` mode (the height is not estimated)."""

    gdop: float = np.nan
    pdop: float = np.nan
    hdop: float = np.nan
    vdop: float = np.nan
    tdop: float = np.nan


@dataclass
class PvtSolution:
    """Result of one epoch. Per-measurement arrays follow the order of the observations."""

    valid: bool
    pos_ecef_m: np.ndarray
    lat_rad: float
    lon_rad: float
    height_m: float
    clock_bias_m: dict
    vel_ecef_mps: np.ndarray
    vel_enu_mps: np.ndarray
    clock_drift_mps: float
    dop: Dop
    cov_pos_enu_m2: np.ndarray
    prn: np.ndarray
    system: np.ndarray
    used: np.ndarray
    excluded: list = field(default_factory=list)  # [(system, prn)] removed by the chi2 test
    residual_m: np.ndarray | None = None
    normalized_residual: np.ndarray | None = None
    sigma_m: np.ndarray | None = None
    el_rad: np.ndarray | None = None
    az_rad: np.ndarray | None = None
    chi2: float = np.nan
    chi2_threshold: float = np.nan
    dof: int = 0
    unit_variance_factor: float = np.nan  # sqrt(chi2/dof): ~1 when the sigmas are right
    doppler_used: np.ndarray | None = None
    doppler_residual_mps: np.ndarray | None = None
    velocity_chi2: float = np.nan
    velocity_dof: int = 0
    iterations: int = 0
    baro_mode: str = "none"
    message: str = ""

    @property
    def num_used(self) -> int:
        return int(np.count_nonzero(self.used))


def _invalid(obs: GnssObservations, mode: str, message: str, n_iter: int = 0) -> PvtSolution:
    n = len(obs.prn)
    nan3 = np.full(3, np.nan)
    return PvtSolution(
        valid=False, pos_ecef_m=nan3, lat_rad=np.nan, lon_rad=np.nan, height_m=np.nan,
        clock_bias_m={}, vel_ecef_mps=nan3, vel_enu_mps=nan3, clock_drift_mps=np.nan, dop=Dop(),
        cov_pos_enu_m2=np.full((3, 3), np.nan), prn=obs.prn, system=obs.system,
        used=np.zeros(n, bool), residual_m=np.full(n, np.nan),
        normalized_residual=np.full(n, np.nan), sigma_m=np.full(n, np.nan),
        el_rad=np.full(n, np.nan), az_rad=np.full(n, np.nan), doppler_used=np.zeros(n, bool),
        doppler_residual_mps=np.full(n, np.nan), iterations=n_iter, baro_mode=mode,
        message=message,
    )


def _initial_position(obs: GnssObservations, mask: np.ndarray, height_m: float) -> np.ndarray:
    """A start on the Earth's surface below the mean direction of the satellites in view."""
    u = obs.sat_pos_ecef_m[mask] / np.linalg.norm(obs.sat_pos_ecef_m[mask], axis=1)[:, None]
    d = u.mean(axis=0)
    lat, lon, _ = ecef_to_geodetic(d * 6.4e6)
    return geodetic_to_ecef(lat, lon, height_m)


@lru_cache(maxsize=256)
def _chi2_threshold(pfa: float, dof: int) -> float:
    """χ² test threshold for false-alarm probability ``pfa`` (one scipy call per (pfa, dof))."""
    return float(_chi2.ppf(1 - pfa, dof))


def _weights(obs, cfg, idx):
    if cfg.cn0_weighting:
        sig = pseudorange_sigma_m(obs.cn0_dbhz[idx], cfg.sigma_pseudorange_m, cfg.cn0_ref_dbhz)
    else:
        sig = np.full(idx.size, cfg.sigma_pseudorange_m)
    return sig


_BARO_CODE = {"none": 0, "pseudorange": 1, "fixed_height": 2}
_NO_IONO = np.zeros(4)
_NO_N, _NO_N3 = np.zeros(0), np.zeros((0, 3))


@lru_cache(maxsize=64)
def _chi2_table(pfa: float, size: int) -> np.ndarray:
    """χ² thresholds indexed by the degrees of freedom (NaN at 0) for dof < ``size``."""
    return np.array([np.nan] + [_chi2_threshold(pfa, d) for d in range(1, max(size, 2))])


def solve_pvt(obs: GnssObservations, config: PvtConfig | None = None,
              initial_pos_ecef_m=None, initial_clock_m: dict | None = None) -> PvtSolution:
    """Iterative WLS position/clock (+ Doppler velocity/drift) for one epoch.

    Steps: Gauss-Newton from ``initial_pos_ecef_m`` (default: Earth surface below the mean
    satellite direction); elevation mask and atmospheric corrections once the estimate is near
    the Earth; chi-square test of the weighted residuals (Pfa ``chi2_pfa``); if it fails and two
    or more redundant measurements remain, the largest normalised residual is excluded and the
    solution recomputed, up to ``max_exclusions`` times. The per-epoch loops run in the compiled
    kernel :func:`estimators.gnss._pvt_kernel.solve_pvt_epoch`.
    """
    cfg = config or PvtConfig()
    mode = cfg.baro_mode
    n = len(obs.prn)
    sat = obs.sat_pos_ecef_m
    finite = np.isfinite(obs.pseudorange_m) & np.isfinite(sat).all(axis=1)
    if mode == "fixed_height" and obs.baro_height_m is None:
        return _invalid(obs, mode, "fixed_height mode needs baro_height_m")
    h0 = obs.baro_height_m if obs.baro_height_m is not None else 0.0
    if initial_pos_ecef_m is not None and np.isfinite(initial_pos_ecef_m).all():
        x0 = np.array(initial_pos_ecef_m, dtype=np.float64).reshape(3)
    elif finite.any():
        x0 = _initial_position(obs, finite, h0)
    else:
        return _invalid(obs, mode, "no usable measurement")
    # system codes in sorted name order (one receiver clock each)
    names = np.unique(obs.system[finite]).tolist()
    if len(names) == 1:
        code = np.zeros(n, np.int64)
    else:
        code = np.maximum(np.searchsorted(np.array(names), obs.system), 0).astype(np.int64)
        code = np.minimum(code, len(names) - 1)
    init_clk = initial_clock_m or {}
    clocks0 = np.array([float(init_clk.get(s, 0.0)) for s in names], np.float64)
    use_baro = mode != "none" and obs.baro_height_m is not None
    iono = cfg.apply_ionosphere and obs.iono_alpha is not None and obs.iono_beta is not None
    with_doppler = obs.doppler_hz is not None and obs.sat_vel_ecef_mps is not None
    lam = C_MPS / obs.freq_hz
    if with_doppler:
        dop_all = np.asarray(obs.doppler_hz, np.float64)
        vel_all = np.ascontiguousarray(obs.sat_vel_ecef_mps, np.float64)
        drift_all = (np.zeros(n) if obs.sat_clock_drift_sps is None
                     else np.asarray(obs.sat_clock_drift_sps, np.float64))
        if cfg.cn0_weighting:
            sig_dop = lam * pseudorange_sigma_m(obs.cn0_dbhz, cfg.sigma_doppler_hz,
                                                cfg.cn0_ref_dbhz)
        else:
            sig_dop = np.broadcast_to(lam * cfg.sigma_doppler_hz, (n,)).copy()
    else:
        dop_all, vel_all, drift_all, sig_dop = _NO_N, _NO_N3, _NO_N, _NO_N
    out = _kernel.solve_pvt_epoch(
        np.ascontiguousarray(sat), np.ascontiguousarray(obs.pseudorange_m), C_MPS * obs.sat_clock_s,
        _weights(obs, cfg, np.arange(n)), code, len(names), finite, x0, clocks0,
        bool(cfg.apply_troposphere), float(cfg.relative_humidity), bool(iono),
        np.asarray(obs.iono_alpha, np.float64) if iono else _NO_IONO,
        np.asarray(obs.iono_beta, np.float64) if iono else _NO_IONO, float(obs.rx_tow_s),
        np.ascontiguousarray(obs.freq_hz), _BARO_CODE[mode] if use_baro else 0,
        float(obs.baro_height_m) if use_baro else 0.0, float(cfg.sigma_baro_m),
        float(cfg.sigma_pseudorange_m), int(cfg.max_iterations), float(cfg.convergence_m),
        float(np.radians(cfg.elevation_mask_deg)), bool(cfg.fault_exclusion),
        int(cfg.max_exclusions), _chi2_table(cfg.chi2_pfa, n + 2), with_doppler,
        np.ascontiguousarray(dop_all), vel_all, np.ascontiguousarray(drift_all),
        np.ascontiguousarray(lam), np.ascontiguousarray(sig_dop))
    (status, active, excl, clocks, in_final, x, geo, residual, norm_res, sigma, el, az, chi2,
     threshold, dof, n_iter, dopv, cov_enu, vel) = out
    if status != 0:
        return _invalid(obs, mode, "no convergence or too few measurements" if status == 1
                        else "too few measurements above the elevation mask")
    excluded = [(str(obs.system[i]), int(obs.prn[i])) for i in excl]
    rot = geo[3:].reshape(3, 3)
    dop_used = np.zeros(n, bool)
    dop_res = np.full(n, np.nan)
    v_ok, v, drift, vused, vres, vchi2, vdof = vel
    if v_ok:
        idx = np.flatnonzero(active)
        dop_used[idx] = vused
        dop_res[idx] = vres
        v_enu = rot @ v
        drift, vchi2 = float(drift), float(vchi2)
    else:
        v, drift, vchi2, vdof = np.full(3, np.nan), np.nan, np.nan, 0
        v_enu = np.full(3, np.nan)
    chi2, dof = float(chi2), int(dof)
    return PvtSolution(
        valid=True, pos_ecef_m=x, lat_rad=float(geo[0]), lon_rad=float(geo[1]),
        height_m=float(geo[2]),
        clock_bias_m={s: float(clocks[k]) for k, s in enumerate(names) if in_final[k]},
        vel_ecef_mps=v, vel_enu_mps=v_enu, clock_drift_mps=drift,
        dop=Dop(*(float(d) for d in dopv)), cov_pos_enu_m2=cov_enu, prn=obs.prn,
        system=obs.system, used=active, excluded=excluded, residual_m=residual,
        normalized_residual=norm_res, sigma_m=sigma, el_rad=el, az_rad=az, chi2=chi2,
        chi2_threshold=float(threshold), dof=dof,
        unit_variance_factor=float(np.sqrt(chi2 / dof)) if dof > 0 else np.nan,
        doppler_used=dop_used, doppler_residual_mps=dop_res, velocity_chi2=vchi2,
        velocity_dof=int(vdof), iterations=int(n_iter), baro_mode=mode,
        message="ok" if not excluded else f"excluded {excluded}",
    )


class SppEstimator:
    """Streaming single-point positioning: ``step(obs)`` per epoch, warm-started from the last
    valid fix (position and clocks). ``config`` is a :class:`PvtConfig`."""

    def __init__(self, config: PvtConfig | None = None):
        self.config = config or PvtConfig()
        self.last: PvtSolution | None = None

    def step(self, obs: GnssObservations) -> PvtSolution:
        init_pos = self.last.pos_ecef_m if self.last is not None and self.last.valid else None
        init_clk = self.last.clock_bias_m if self.last is not None and self.last.valid else None
        sol = solve_pvt(obs, self.config, init_pos, init_clk)
        if sol.valid:
            self.last = sol
        return sol
