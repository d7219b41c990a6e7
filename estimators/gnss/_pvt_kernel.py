"""Compiled (numba) kernel of :func:`estimators.gnss.pvt.solve_pvt`: one epoch of iterative WLS.

The measurement models of :mod:`estimators.gnss.pvt` (thesis §2.1.3, Appendix C) in scalar loops
over the satellites of the epoch: Sagnac-rotated line of sight (IS-GPS-200 §20.3.3.4.3.4),
elevation/azimuth from the geodetic position (the iteration of
:func:`estimators.gnss.geodesy.ecef_to_geodetic`), Saastamoinen + Niell troposphere
(:func:`estimators.gnss.atmosphere.tropo_delay_m`, annual mean), Klobuchar ionosphere
(:func:`estimators.gnss.atmosphere.klobuchar_delay_m`), the barometer rows of thesis §4.1.3, the
elevation mask, the chi-square test with one-at-a-time exclusion and the Doppler WLS. Compiled
because per-epoch Python/numpy-call overhead dominated (issue #12: ~1.7 ms per epoch);
tests/test_pvt.py checks the scalar models here against the vectorised numpy ones.

Units: metres, seconds, radians; ECEF (WGS-84). ``mode``: 0 GNSS only, 1 barometric pseudorange,
2 fixed height (as ``BARO_MODES``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from estimators import _numba_cache
from estimators.gnss import atmosphere, geodesy
from estimators.gnss import time as gnss_time
from estimators.gnss.atmosphere import _NMF_HT, _NMF_LAT_DEG, _NMF_ROWS, _NMF_SLOPES
from estimators.gnss.geodesy import WGS84_A_M, WGS84_B_M, WGS84_E2, WGS84_EP2, WGS84_F
from estimators.gnss.time import C_MPS, F_L1_HZ, OMEGA_E_RADPS

# the kernels freeze these modules' constants: recompile when one of them changes
_numba_cache.drop_stale(__file__, atmosphere.__file__, geodesy.__file__, gnss_time.__file__)

_MIN_VALID_RADIUS_M = 6.0e6  # below this the estimate is not yet a position near the Earth
_COND_MAX = 1e14
_HT_A, _HT_B, _HT_C = _NMF_HT
_LAT0, _LAT1 = float(_NMF_LAT_DEG[0]), float(_NMF_LAT_DEG[-1])
_SEMI = 1.0 / np.pi  # radians -> semicircles
_RAD_1DEG = math.radians(1.0)

# status codes of solve_epoch
OK, TOO_FEW, SINGULAR, NOT_CONVERGED = 0, 1, 2, 3


@numba.njit(cache=True)
def geodetic(x, y, z):
    """(lat_rad, lon_rad, height_m) of one ECEF point (Bowring start + two refinements)."""
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    beta = math.atan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = math.atan2(z + WGS84_EP2 * WGS84_B_M * math.sin(beta) ** 3,
                     p - WGS84_E2 * WGS84_A_M * math.cos(beta) ** 3)
    for _ in range(2):
        beta = math.atan2((1.0 - WGS84_F) * math.sin(lat), math.cos(lat))
        lat = math.atan2(z + WGS84_EP2 * WGS84_B_M * math.sin(beta) ** 3,
                         p - WGS84_E2 * WGS84_A_M * math.cos(beta) ** 3)
    sin_lat = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    h = p * math.cos(lat) + z * sin_lat - n * (1.0 - WGS84_E2 * sin_lat**2)
    return lat, lon, h


@numba.njit(cache=True)
def _marini(sin_el, a, b, c):
    return (1.0 + a / (1.0 + b / (1.0 + c))) / (sin_el + a / (sin_el + b / (sin_el + c)))


@numba.njit(cache=True)
def tropo_site(lat, h, rh, coef):
    """Site terms of the troposphere: fills ``coef`` (6,) with the Niell annual-mean
    coefficients (a, b, c, a_w, b_w, c_w) and returns (valid, zhd_m, zwd_m)."""
    if not (-500.0 < h < 1e4):
        return False, 0.0, 0.0
    hc = min(max(h, 0.0), 4.4e4)
    pres = 1013.25 * (1.0 - 2.2557e-5 * hc) ** 5.2568
    temp = 15.0 - 6.5e-3 * hc + 273.15
    e = 6.108 * rh * math.exp((17.15 * temp - 4684.0) / (temp - 38.45))
    zhd = 0.0022768 * pres / (1.0 - 0.00266 * math.cos(2.0 * lat) - 0.00028 * max(h, 0.0) / 1e3)
    zwd = 0.002277 * (1255.0 / temp + 0.05) * e
    abs_lat = abs(math.degrees(lat))
    if abs_lat <= _LAT0:
        for k in range(6):
            coef[k] = _NMF_ROWS[k, 0]
    elif abs_lat >= _LAT1:
        for k in range(6):
            coef[k] = _NMF_ROWS[k, -1]
    else:
        j = np.searchsorted(_NMF_LAT_DEG, abs_lat, side="right") - 1
        for k in range(6):
            coef[k] = _NMF_SLOPES[k, j] * (abs_lat - _NMF_LAT_DEG[j]) + _NMF_ROWS[k, j]
    return True, zhd, zwd


@numba.njit(cache=True)
def tropo_slant(el, h, zhd, zwd, coef):
    """Slant delay (m) at elevation ``el`` from the site terms of :func:`tropo_site`."""
    if not el > 0.0:
        return 0.0
    sin_el = math.sin(max(el, _RAD_1DEG))
    m_hyd = (_marini(sin_el, coef[0], coef[1], coef[2])
             + (1.0 / sin_el - _marini(sin_el, _HT_A, _HT_B, _HT_C)) * (h / 1e3))
    m_wet = _marini(sin_el, coef[3], coef[4], coef[5])
    return zhd * m_hyd + zwd * m_wet


@numba.njit(cache=True)
def klobuchar_m(lat, lon, el, az, tow, alpha, beta, freq):
    """Klobuchar group delay (m) on carrier ``freq`` (IS-GPS-200 §20.3.3.5.2.5), one satellite."""
    el_s = el * _SEMI
    lat_s = lat * _SEMI
    lon_s = lon * _SEMI
    psi = 0.0137 / (el_s + 0.11) - 0.022
    phi_i = min(max(lat_s + psi * math.cos(az), -0.416), 0.416)
    lam_i = lon_s + psi * math.sin(az) / math.cos(phi_i * np.pi)
    phi_m = phi_i + 0.064 * math.cos((lam_i - 1.617) * np.pi)
    t = (4.32e4 * lam_i + tow) % 86400.0
    slant = 1.0 + 16.0 * (0.53 - el_s) ** 3
    amp = max(alpha[0] + phi_m * (alpha[1] + phi_m * (alpha[2] + phi_m * alpha[3])), 0.0)
    per = max(beta[0] + phi_m * (beta[1] + phi_m * (beta[2] + phi_m * beta[3])), 72000.0)
    x = 2.0 * np.pi * (t - 50400.0) / per
    day = 5.0e-9 + amp * (1.0 - x**2 / 2.0 + x**4 / 24.0) if abs(x) < 1.57 else 5.0e-9
    return C_MPS * (F_L1_HZ / freq) ** 2 * (slant * day)


@numba.njit(cache=True)
def _fill_geo(x, geo):
    """``geo`` (12,) = lat, lon (rad), h (m) of the ECEF position ``x`` and the ECEF→ENU
    rotation (rows e, n, u); returns (lat, lon, h)."""
    lat, lon, hgt = geodetic(x[0], x[1], x[2])
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    geo[0], geo[1], geo[2] = lat, lon, hgt
    geo[3], geo[4], geo[5] = -so, co, 0.0
    geo[6], geo[7], geo[8] = -sl * co, -sl * so, cl
    geo[9], geo[10], geo[11] = cl * co, cl * so, sl
    return lat, lon, hgt


@numba.njit(cache=True)
def _linearise(sat, pr, csat, sys_k, x, clocks, tropo, rh, iono, alpha, beta, tow, freq,
               u, el, az, resid, cs, geo):
    """Fills u (n,3), el, az (NaN when not near the Earth), resid (n), cs (n,2) = cos/sin of the
    Sagnac angle; ``geo`` (12,) = lat, lon, h, rot (9, rows e, n, u). Returns position_ok."""
    n = sat.shape[0]
    radius = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    ok = radius > _MIN_VALID_RADIUS_M
    coef = np.empty(6)
    t_ok, zhd, zwd = False, 0.0, 0.0
    if ok:
        lat, _, hgt = _fill_geo(x, geo)
        if tropo:
            t_ok, zhd, zwd = tropo_site(lat, hgt, rh, coef)
    for i in range(n):
        dx, dy, dz = sat[i, 0] - x[0], sat[i, 1] - x[1], sat[i, 2] - x[2]
        theta = OMEGA_E_RADPS * (math.sqrt(dx * dx + dy * dy + dz * dz) / C_MPS)
        c, s = math.cos(theta), math.sin(theta)
        cs[i, 0], cs[i, 1] = c, s
        rx = c * sat[i, 0] + s * sat[i, 1] - x[0]
        ry = -s * sat[i, 0] + c * sat[i, 1] - x[1]
        rng = math.sqrt(rx * rx + ry * ry + dz * dz)
        u[i, 0], u[i, 1], u[i, 2] = rx / rng, ry / rng, dz / rng
        predicted = rng + clocks[sys_k[i]] - csat[i]
        if ok:
            e = geo[3] * u[i, 0] + geo[4] * u[i, 1] + geo[5] * u[i, 2]
            nn = geo[6] * u[i, 0] + geo[7] * u[i, 1] + geo[8] * u[i, 2]
            up = geo[9] * u[i, 0] + geo[10] * u[i, 1] + geo[11] * u[i, 2]
            el[i] = math.asin(min(max(up, -1.0), 1.0))
            az[i] = math.atan2(e, nn) % (2.0 * np.pi)
            if t_ok:
                predicted += tropo_slant(el[i], geo[2], zhd, zwd, coef)
            if iono:
                predicted += klobuchar_m(geo[0], geo[1], el[i], az[i], tow, alpha, beta, freq[i])
        else:
            el[i] = np.nan
            az[i] = np.nan
        resid[i] = pr[i] - predicted
    return ok


@numba.njit(cache=True)
def _design(u, sys_k, n_sys, x, geo, resid, w, baro_row, fixed, w_baro, baro_h, h_use, y, wy):
    """Design matrix rows (GNSS + optional baro row) in ``h_use``, residuals ``y``, weights
    ``wy``; fixed height: east/north columns instead of x, y, z. Returns (rows, cols)."""
    n = u.shape[0]
    n_pos = 2 if fixed else 3
    cols = n_pos + n_sys
    for i in range(n):
        for j in range(cols):
            h_use[i, j] = 0.0
        if fixed:
            for j in range(2):
                h_use[i, j] = -(u[i, 0] * geo[3 + 3 * j] + u[i, 1] * geo[4 + 3 * j]
                                + u[i, 2] * geo[5 + 3 * j])
        else:
            h_use[i, 0], h_use[i, 1], h_use[i, 2] = -u[i, 0], -u[i, 1], -u[i, 2]
        h_use[i, n_pos + sys_k[i]] = 1.0
        y[i] = resid[i]
        wy[i] = w[i]
    rows = n
    if baro_row:
        lat, lon = geo[0], geo[1]
        sin_lat = math.sin(lat)
        nr = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat**2)
        cos_lat = math.cos(lat)
        bx = (nr + baro_h) * cos_lat * math.cos(lon)
        by = (nr + baro_h) * cos_lat * math.sin(lon)
        bz = (nr * (1.0 - WGS84_E2) + baro_h) * sin_lat
        r_meas = math.sqrt(bx * bx + by * by + bz * bz)
        radius = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        for j in range(cols):
            h_use[n, j] = 0.0
        for j in range(3):
            h_use[n, j] = x[j] / radius
        y[n] = r_meas - radius
        wy[n] = w_baro
        rows = n + 1
    return rows, cols


@numba.njit(cache=True)
def _normal(h_use, wy, rows, cols):
    normal = np.zeros((cols, cols))
    for i in range(rows):
        for a in range(cols):
            ha = h_use[i, a] * wy[i]
            for b in range(cols):
                normal[a, b] += ha * h_use[i, b]
    return normal


@numba.njit(cache=True)
def _inverse(normal):
    """(inverse, ok): ok False if singular, not finite or cond > 1e14 (as np.linalg.cond)."""
    try:
        cov = np.linalg.inv(normal)
    except Exception:  # noqa: BLE001 - numba raises a generic LinAlgError
        return normal, False
    if not np.all(np.isfinite(cov)):
        return cov, False
    try:
        s = np.linalg.svd(normal)[1]
    except Exception:  # noqa: BLE001
        return cov, False
    if not s[-1] > 0.0 or not s[0] / s[-1] <= _COND_MAX:
        return cov, False
    return cov, True


@numba.njit(cache=True)
def solve_epoch(sat, pr, csat, sig, sys_k, n_sys, x0, clocks0, tropo, rh, iono, alpha, beta, tow,
                freq, mode, baro_h, sigma_baro, sigma_pr_ref, max_iter, conv_m):
    """Gauss-Newton from (x0, clocks0) to convergence, then the final linearisation.

    ``sig``: pseudorange 1-sigma (m) per satellite. Returns (status, n_iter, x, clocks,
    geo (lat, lon, h, rot 9), u, el, az, cs (cos/sin of the Sagnac angle), resid (GNSS rows),
    norm_res, chi2, dof, cov (unknowns), q (DOP matrix)).
    """
    n = sat.shape[0]
    cols_max = 3 + n_sys
    u = np.empty((n, 3))
    el = np.empty(n)
    az = np.empty(n)
    resid = np.empty(n)
    cs = np.empty((n, 2))
    geo = np.full(12, np.nan)
    h_use = np.empty((n + 1, cols_max))
    y = np.empty(n + 1)
    wy = np.empty(n + 1)
    w = 1.0 / sig**2
    w_baro = 1.0 / sigma_baro**2
    x = x0.copy()
    clocks = clocks0.copy()
    empty = np.zeros((0, 0))
    n_iter = 0
    converged = False
    while n_iter < max_iter:
        n_iter += 1
        ok = _linearise(sat, pr, csat, sys_k, x, clocks, tropo, rh, iono, alpha, beta, tow, freq,
                        u, el, az, resid, cs, geo)
        fixed = mode == 2 and ok
        rows, cols = _design(u, sys_k, n_sys, x, geo, resid, w, mode == 1 and ok, fixed, w_baro,
                             baro_h, h_use, y, wy)
        if rows < cols:
            return (TOO_FEW, n_iter, x, clocks, geo, u, el, az, cs, resid, resid, 0.0, 0, empty,
                    empty)
        normal = _normal(h_use, wy, rows, cols)
        cov, good = _inverse(normal)
        if not good:
            return (SINGULAR, n_iter, x, clocks, geo, u, el, az, cs, resid, resid, 0.0, 0, empty,
                    empty)
        g = np.zeros(cols)
        for i in range(rows):
            for a in range(cols):
                g[a] += h_use[i, a] * (wy[i] * y[i])
        dx = np.zeros(cols)
        for a in range(cols):
            for b in range(cols):
                dx[a] += cov[a, b] * g[b]
        n_pos = 2 if fixed else 3
        if fixed:
            xe = x.copy()
            for k in range(3):
                xe[k] = x[k] + (geo[3 + k] * dx[0] + geo[6 + k] * dx[1])
            lat, lon, _ = geodetic(xe[0], xe[1], xe[2])
            sin_lat = math.sin(lat)
            nr = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sin_lat**2)
            cos_lat = math.cos(lat)
            x[0] = (nr + baro_h) * cos_lat * math.cos(lon)
            x[1] = (nr + baro_h) * cos_lat * math.sin(lon)
            x[2] = (nr * (1.0 - WGS84_E2) + baro_h) * sin_lat
        else:
            for k in range(3):
                x[k] = x[k] + dx[k]
        for k in range(n_sys):
            clocks[k] = clocks[k] + dx[n_pos + k]
        step = 0.0
        for k in range(n_pos):
            step += dx[k] * dx[k]
        if math.sqrt(step) < conv_m and ok:
            converged = True
            break
    if not converged:
        return (NOT_CONVERGED, n_iter, x, clocks, geo, u, el, az, cs, resid, resid, 0.0, 0, empty,
                empty)
    # final linearisation at the solution: residuals, normalised residuals, chi2, DOPs
    ok = _linearise(sat, pr, csat, sys_k, x, clocks, tropo, rh, iono, alpha, beta, tow, freq,
                    u, el, az, resid, cs, geo)
    if not ok:  # converged only with the position near the Earth: geodetic terms for the DOPs
        _fill_geo(x, geo)
    fixed = mode == 2
    rows, cols = _design(u, sys_k, n_sys, x, geo, resid, w, mode == 1, fixed, w_baro, baro_h,
                         h_use, y, wy)
    cov = np.linalg.inv(_normal(h_use, wy, rows, cols))
    norm_res = np.empty(n)
    chi2 = 0.0
    for i in range(rows):
        sig2 = sig[i] ** 2 if i < n else sigma_baro**2
        qh = 0.0
        for a in range(cols):
            for b in range(cols):
                qh += h_use[i, a] * cov[a, b] * h_use[i, b]
        qv = sig2 - qh
        if i < n:
            norm_res[i] = y[i] / math.sqrt(max(qv, 1e-12 * sig2))
        chi2 += wy[i] * y[i] ** 2
    # DOPs: unit weights for GNSS rows, (sigma_pr/sigma_baro)^2 for the baro row
    for i in range(rows):
        wy[i] = 1.0 if i < n else (sigma_pr_ref / sigma_baro) ** 2
    q = np.linalg.inv(_normal(h_use, wy, rows, cols))
    return (OK, n_iter, x, clocks, geo, u, el, az, cs, resid, norm_res, chi2, rows - cols, cov, q)


@numba.njit(cache=True)
def _subset_systems(code, active, n_codes):
    """(codes of the systems present among the active measurements in sorted order, per-code
    position in that list or -1)."""
    present = np.zeros(n_codes, np.bool_)
    for i in range(code.size):
        if active[i]:
            present[code[i]] = True
    pos = np.full(n_codes, -1, np.int64)
    k = 0
    for c in range(n_codes):
        if present[c]:
            pos[c] = k
            k += 1
    return pos, k


@numba.njit(cache=True)
def _solve_subset(active, clocks_code, x0, sat, pr, csat, sig, code, n_codes, tropo, rh, iono,
                  alpha, beta, tow, freq, mode, baro_h, sigma_baro, sigma_pr_ref, max_iter,
                  conv_m):
    """:func:`solve_epoch` on the active measurements, clocks taken from / kept per system
    code. Returns (ok, idx, pos (code -> clock column), solve_epoch's tuple)."""
    idx = np.flatnonzero(active)
    pos, n_sys = _subset_systems(code, active, n_codes)
    sys_k = np.empty(idx.size, np.int64)
    for j in range(idx.size):
        sys_k[j] = pos[code[idx[j]]]
    clocks0 = np.empty(n_sys)
    for c in range(n_codes):
        if pos[c] >= 0:
            clocks0[pos[c]] = clocks_code[c]
    sub_sat = np.empty((idx.size, 3))
    for j in range(idx.size):
        for k in range(3):
            sub_sat[j, k] = sat[idx[j], k]
    out = solve_epoch(sub_sat, pr[idx], csat[idx], sig[idx], sys_k, n_sys, x0, clocks0, tropo,
                      rh, iono, alpha, beta, tow, freq[idx], mode, baro_h, sigma_baro,
                      sigma_pr_ref, max_iter, conv_m)
    return idx.size > 0 and out[0] == OK, idx, pos, out


@numba.njit(cache=True)
def _first_argmax_abs(v):
    """np.argmax(np.abs(v)) (the first NaN wins, as numpy)."""
    best, k = -np.inf, 0
    for i in range(v.size):
        a = abs(v[i])
        if a != a:
            return i
        if a > best:
            best, k = a, i
    return k


@numba.njit(cache=True)
def _doppler(u, cs, idx, dop_all, vel_all, drift_all, lam_all, sig_all, fault_exclusion,
             max_exclusions, chi2_thr):
    """Doppler WLS velocity + clock drift with chi2 exclusion (``-lambda*D = u.(v_s - v_u) +
    c*drift_u - c*drift_s``). Returns (ok, v (3), drift, used, res, chi2, dof) over ``idx``."""
    m = idx.size
    used = np.zeros(m, np.bool_)
    res = np.full(m, np.nan)
    nv = 0
    for j in range(m):
        if np.isfinite(dop_all[idx[j]]):
            used[j] = True
            nv += 1
    sol = np.full(4, np.nan)
    if nv < 4:
        return False, sol[:3], np.nan, used, res, np.nan, 0
    y = np.empty(m)
    h = np.empty((m, 4))
    sig = np.empty(m)
    for j in range(m):
        i = idx[j]
        c, s = cs[j, 0], cs[j, 1]
        vx = c * vel_all[i, 0] + s * vel_all[i, 1]
        vy = -s * vel_all[i, 0] + c * vel_all[i, 1]
        y[j] = (-lam_all[i] * dop_all[i] - (u[j, 0] * vx + u[j, 1] * vy + u[j, 2] * vel_all[i, 2])
                + C_MPS * drift_all[i])
        h[j, 0], h[j, 1], h[j, 2], h[j, 3] = -u[j, 0], -u[j, 1], -u[j, 2], 1.0
        sig[j] = sig_all[i]
    chi2, dof = 0.0, 0
    for _ in range(max_exclusions + 1):
        normal = np.zeros((4, 4))
        g = np.zeros(4)
        for j in range(m):
            if used[j]:
                wj = 1.0 / sig[j] ** 2
                for a in range(4):
                    g[a] += h[j, a] * (wj * y[j])
                    for b in range(4):
                        normal[a, b] += h[j, a] * wj * h[j, b]
        cov = np.linalg.inv(normal)
        for a in range(4):
            sol[a] = 0.0
            for b in range(4):
                sol[a] += cov[a, b] * g[b]
        chi2, dof = 0.0, -4
        for j in range(m):
            res[j] = y[j] - (h[j, 0] * sol[0] + h[j, 1] * sol[1] + h[j, 2] * sol[2]
                             + h[j, 3] * sol[3])
            if used[j]:
                chi2 += (1.0 / sig[j] ** 2) * res[j] ** 2
                dof += 1
        if not fault_exclusion or dof < 2 or chi2 <= chi2_thr[dof]:
            break
        worst, best = -1, -np.inf
        for j in range(m):
            if used[j]:
                qh = 0.0
                for a in range(4):
                    for b in range(4):
                        qh += h[j, a] * cov[a, b] * h[j, b]
                z = abs(res[j]) / math.sqrt(max(sig[j] ** 2 - qh, 1e-12))
                if z != z:
                    worst = j
                    break
                if z > best:
                    best, worst = z, j
        used[worst] = False
    for j in range(m):
        if not used[j]:
            res[j] = np.nan
    return True, sol[:3], sol[3], used, res, chi2, dof


@numba.njit(cache=True)
def solve_pvt_epoch(sat, pr, csat, sig, code, n_codes, finite, x0, clocks_code, tropo, rh, iono,
                    alpha, beta, tow, freq, mode, baro_h, sigma_baro, sigma_pr_ref, max_iter,
                    conv_m, mask_rad, fault_exclusion, max_exclusions, chi2_thr, with_doppler,
                    dop_all, vel_all, drift_all, lam_all, sig_dop_all):
    """One epoch of :func:`estimators.gnss.pvt.solve_pvt` after its input checks: elevation mask
    (up to three solutions), chi2 test with one-at-a-time exclusion of the largest normalised
    residual, elevation/azimuth of every finite measurement at the fix, Doppler velocity.

    ``code``: system code per measurement (codes in sorted system-name order), ``clocks_code``:
    initial clock (m) per code; ``chi2_thr[dof]``: test threshold (NaN at 0). Returns
    (status 0 ok / 1 no convergence / 2 too few above the mask, active, excluded (indices),
    clocks_code, in_final (codes of the solution), x, geo (lat, lon, h, rot 9), residual,
    normalised residual, sigma, el, az (all n, NaN where unused), chi2, threshold, dof, n_iter,
    dop (gdop, pdop, hdop, vdop, tdop), cov_enu (3, 3), velocity tuple of :func:`_doppler`)."""
    n = pr.size
    active = finite.copy()
    clocks = clocks_code.copy()
    excluded = np.empty(0, np.int64)
    x = x0.copy()
    ok, idx, pos, out = _solve_subset(active, clocks, x, sat, pr, csat, sig, code, n_codes,
                                      tropo, rh, iono, alpha, beta, tow, freq, mode, baro_h,
                                      sigma_baro, sigma_pr_ref, max_iter, conv_m)
    status = 0 if ok else 1
    n_mask = 0
    while status == 0:
        el = out[6]
        drop = False
        for j in range(idx.size):
            if not el[j] >= mask_rad:
                active[idx[j]] = False
                drop = True
        if not drop:
            break
        n_mask += 1
        for c in range(n_codes):
            if pos[c] >= 0:
                clocks[c] = out[3][pos[c]]
        x = out[2]
        ok, idx, pos, out = _solve_subset(active, clocks, x, sat, pr, csat, sig, code, n_codes,
                                          tropo, rh, iono, alpha, beta, tow, freq, mode, baro_h,
                                          sigma_baro, sigma_pr_ref, max_iter, conv_m)
        if not ok:
            status = 2 if n_mask == 2 else 1
        elif n_mask == 2:
            break
    nan_n = np.full(n, np.nan)
    no_vel = (False, np.full(3, np.nan), np.nan, np.zeros(0, np.bool_), np.zeros(0), np.nan, 0)
    if status != 0:
        return (status, active, excluded, clocks, pos >= 0, x, np.full(12, np.nan), nan_n,
                nan_n, nan_n, nan_n, nan_n, np.nan, np.nan, 0, 0, np.full(5, np.nan),
                np.full((3, 3), np.nan), no_vel)
    dof = out[12]
    thr = chi2_thr[dof] if dof > 0 else np.nan
    n_exc = 0
    exc = np.empty(max(max_exclusions, 0), np.int64)
    while fault_exclusion and dof >= 2 and out[11] > thr and n_exc < max_exclusions:
        worst = idx[_first_argmax_abs(out[10])]
        trial = active.copy()
        trial[worst] = False
        for c in range(n_codes):
            if pos[c] >= 0:
                clocks[c] = out[3][pos[c]]
        ok_t, idx_t, pos_t, out_t = _solve_subset(trial, clocks, out[2], sat, pr, csat, sig,
                                                  code, n_codes, tropo, rh, iono, alpha, beta,
                                                  tow, freq, mode, baro_h, sigma_baro,
                                                  sigma_pr_ref, max_iter, conv_m)
        if not ok_t:
            break
        exc[n_exc] = worst
        n_exc += 1
        active, idx, pos, out = trial, idx_t, pos_t, out_t
        dof = out[12]
        thr = chi2_thr[dof] if dof > 0 else np.nan
    excluded = exc[:n_exc].copy()
    (_, n_iter, x, clk, geo, u, el, az, cs, resid, norm_res, chi2, dof, cov, q) = out
    for c in range(n_codes):
        if pos[c] >= 0:
            clocks[c] = clk[pos[c]]
    residual, normalized, sigma = nan_n.copy(), nan_n.copy(), nan_n.copy()
    for j in range(idx.size):
        residual[idx[j]] = resid[j]
        normalized[idx[j]] = norm_res[j]
        sigma[idx[j]] = sig[idx[j]]
    # elevation/azimuth of every finite measurement seen from the solution (for sky plots)
    el_all, az_all = nan_n.copy(), nan_n.copy()
    for i in range(n):
        if finite[i]:
            dx, dy, dz = sat[i, 0] - x[0], sat[i, 1] - x[1], sat[i, 2] - x[2]
            theta = OMEGA_E_RADPS * (math.sqrt(dx * dx + dy * dy + dz * dz) / C_MPS)
            c, s = math.cos(theta), math.sin(theta)
            rx = c * sat[i, 0] + s * sat[i, 1] - x[0]
            ry = -s * sat[i, 0] + c * sat[i, 1] - x[1]
            rng = math.sqrt(rx * rx + ry * ry + dz * dz)
            ux, uy, uz = rx / rng, ry / rng, dz / rng
            e = geo[3] * ux + geo[4] * uy + geo[5] * uz
            nn = geo[6] * ux + geo[7] * uy + geo[8] * uz
            up = geo[9] * ux + geo[10] * uy + geo[11] * uz
            el_all[i] = math.asin(min(max(up, -1.0), 1.0))
            az_all[i] = math.atan2(e, nn) % (2.0 * np.pi)
    # DOPs and the ENU position covariance (fixed height: the height is not estimated)
    rot = geo[3:].copy().reshape(3, 3)
    fixed = mode == 2
    n_pos = 2 if fixed else 3
    q_enu = np.zeros((3, 3))
    cov_enu = np.zeros((3, 3))
    if fixed:
        q_enu[:2, :2] = q[:2, :2]
        cov_enu[:2, :2] = cov[:2, :2]
    else:
        q_enu = rot @ np.ascontiguousarray(q[:3, :3]) @ rot.T
        cov_enu = rot @ np.ascontiguousarray(cov[:3, :3]) @ rot.T
    tr_pos = q_enu[0, 0] + q_enu[1, 1] + q_enu[2, 2]
    tr_clk = 0.0
    for k in range(n_pos, q.shape[0]):
        tr_clk += q[k, k]
    dop = np.array([np.sqrt(tr_pos + tr_clk), np.sqrt(tr_pos), np.sqrt(q_enu[0, 0] + q_enu[1, 1]),
                    np.sqrt(q_enu[2, 2]), np.sqrt(q[n_pos, n_pos])])
    if with_doppler:
        vel = _doppler(u, cs, idx, dop_all, vel_all, drift_all, lam_all, sig_dop_all,
                       fault_exclusion, max_exclusions, chi2_thr)
    else:
        vel = no_vel
    return (0, active, excluded, clocks, pos >= 0, x, geo, residual, normalized, sigma, el_all,
            az_all, chi2, thr, dof, n_iter, dop, cov_enu, vel)
