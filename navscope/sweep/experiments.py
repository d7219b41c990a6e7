"""Monte-Carlo experiments run as sweep points (``function = "navscope.sweep.experiments:..."``).

Each is a function of its grid coordinates and ``seed`` returning ``{metric: value}`` (logged
under ``/metrics/<name>``). They reproduce the thesis's Monte-Carlo figures:

* :func:`acquisition_duration` — Fig. 2.21, the signal duration needed to acquire one PRN with
  the maximum-cell detector and added non-coherent dwells, on top of
  :func:`estimators.acquisition.montecarlo.required_duration_semi_analytic`;
* :func:`baro_lsq` — Fig. 4.7, least-squares position error against the barometric altitude
  error with 4 satellites (σρ = 3 m), for GPS only, the altitude as a fictitious pseudorange from
  the Earth's centre and the altitude as a fixed coordinate, with
  :func:`estimators.gnss.pvt.solve_pvt`.
"""

from __future__ import annotations

import numpy as np

from estimators.acquisition import montecarlo
from estimators.acquisition.search import doppler_bins_hz
from estimators.gnss import geodesy, pvt
from estimators.gnss.orbit import sagnac_rotate
from estimators.gnss.time import C_MPS

# Fig. 4.7 geometry: four satellites (azimuth, elevation in degrees) around a Toulouse user
BARO_GEOMETRY_AZ_EL_DEG = ((20.0, 75.0), (110.0, 35.0), (220.0, 25.0), (310.0, 45.0))
USER_LAT_LON_H = (43.6045, 1.4440, 150.0)  # degrees, degrees, metres (ellipsoidal)
GPS_ORBIT_RADIUS_M = 26_559_700.0


def acquisition_duration(cn0_dbhz: float, coherent_ms: float, seed: int = 0,
                         trials: int = 10_000, pfa: float = 1e-5, pfa_scope: str = "grid",
                         doppler_halfwidth_hz: float = 5000.0, code_bins: int = 2046,
                         max_duration_s: float = 60.0) -> dict[str, float]:
    """Required signal duration (s) over ``trials`` acquisitions at ``cn0_dbhz`` with coherent
    integration ``coherent_ms``: the grid is ``code_bins`` code phases × Doppler bins of
    1/(2·Tp) over ±``doppler_halfwidth_hz``; Pfa ``pfa`` of the whole grid (``pfa_scope``)."""
    n_cells = int(code_bins) * len(doppler_bins_hz(0.0, doppler_halfwidth_hz,
                                                   1.0 / (2.0 * coherent_ms * 1e-3)))
    durations = montecarlo.required_duration_semi_analytic(
        float(cn0_dbhz), float(coherent_ms), n_cells, np.random.default_rng(seed), int(trials),
        pfa=pfa, pfa_scope=pfa_scope, max_duration_s=max_duration_s, workers=1)
    stats = montecarlo.duration_statistics(durations)
    finite = durations[np.isfinite(durations)]
    return {
        "acquisition/duration_mean_s": stats.mean_s,
        "acquisition/duration_median_s": stats.median_s,
        "acquisition/duration_p90_s": stats.p90_s,
        "acquisition/duration_p95_s": float(np.percentile(finite, 95)) if finite.size
        else float("inf"),
        "acquisition/acquired_fraction": stats.acquired,
        "acquisition/n_cells": float(n_cells),
    }


def _baro_geometry():
    lat, lon, h = np.radians(USER_LAT_LON_H[0]), np.radians(USER_LAT_LON_H[1]), \
        USER_LAT_LON_H[2]
    user = geodesy.geodetic_to_ecef(lat, lon, h)
    rot = geodesy.rot_ecef_to_enu(lat, lon)  # ENU = rot @ ECEF
    sats = []
    for az_deg, el_deg in BARO_GEOMETRY_AZ_EL_DEG:
        az, el = np.radians(az_deg), np.radians(el_deg)
        los = rot.T @ np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
        # slant range r with |user + r·los| = orbit radius
        b = float(user @ los)
        r = -b + np.sqrt(b * b - (user @ user - GPS_ORBIT_RADIUS_M ** 2))
        sats.append(user + r * los)
    return user, np.array(sats), h, rot


def baro_lsq(baro_error_m: float, seed: int = 0, trials: int = 1000,
             sigma_pseudorange_m: float = 3.0, sigma_baro_m: float = 3.0) -> dict[str, float]:
    """Position errors (m) of ``trials`` least-squares fixes with pseudorange noise
    ``sigma_pseudorange_m`` and a barometric altitude biased by ``baro_error_m`` (the
    weight of the baro row uses ``sigma_baro_m``), for the three cases of Fig. 4.7:
    ``gps_only`` (4 unknowns), ``pseudorange`` (altitude as a fictitious pseudorange from the
    Earth's centre), ``fixed_height`` (altitude as a fixed coordinate, 3 unknowns). Returns RMS
    3-D, horizontal and vertical errors per case, and the PDOP of each."""
    rng = np.random.default_rng(seed)
    user, sats, h_true, rot = _baro_geometry()
    ranges = np.linalg.norm(sats - user, axis=1)
    for _ in range(3):  # the solver rotates transmit-time positions by the Earth (Sagnac)
        ranges = np.linalg.norm(sagnac_rotate(sats, ranges / C_MPS) - user, axis=1)
    clock_m = 1000.0  # receiver clock bias (m), estimated
    modes = {"gps_only": "none", "pseudorange": "pseudorange", "fixed_height": "fixed_height"}
    errors = {k: np.full((trials, 3), np.nan) for k in modes}
    pdop = {k: np.nan for k in modes}
    for i in range(trials):
        pr = ranges + clock_m + rng.normal(0.0, sigma_pseudorange_m, len(ranges))
        obs = pvt.GnssObservations(
            rx_tow_s=0.0, prn=np.arange(1, len(ranges) + 1), sat_pos_ecef_m=sats,
            sat_clock_s=np.zeros(len(ranges)), pseudorange_m=pr,
            baro_height_m=h_true + float(baro_error_m))
        for name, mode in modes.items():
            cfg = pvt.PvtConfig(elevation_mask_deg=0.0, sigma_pseudorange_m=sigma_pseudorange_m,
                                cn0_weighting=False, apply_troposphere=False,
                                apply_ionosphere=False, baro_mode=mode,
                                sigma_baro_m=sigma_baro_m, fault_exclusion=False)
            sol = pvt.solve_pvt(obs, cfg, initial_pos_ecef_m=user + 100.0)
            if sol.valid:
                errors[name][i] = rot @ (sol.pos_ecef_m - user)
                pdop[name] = sol.dop.pdop
    out = {}
    for name, e in errors.items():
        ok = np.isfinite(e).all(axis=1)
        e = e[ok]
        out[f"baro_lsq/{name}_rms_3d_m"] = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
        out[f"baro_lsq/{name}_rms_horizontal_m"] = float(np.sqrt(np.mean(
            np.sum(e[:, :2] ** 2, axis=1))))
        out[f"baro_lsq/{name}_rms_vertical_m"] = float(np.sqrt(np.mean(e[:, 2] ** 2)))
        out[f"baro_lsq/{name}_pdop"] = float(pdop[name])
        out[f"baro_lsq/{name}_valid_fraction"] = float(ok.mean())
    return out
