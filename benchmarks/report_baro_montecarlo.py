"""Thesis Fig. 4.7/4.8: 3-D RMS position error and DOPs of a 4-satellite least-squares fix
versus the barometric altitude error, for the three barometer modes of §4.1.3.

Monte Carlo: for each barometer error e = 0, 1, ..., 50 m, ``N = 1000`` LSQ solutions with white
pseudorange noise σρ = 3 m on 4 satellites (a fixed geometry, below) and the barometric altitude
off by +e m (a bias: weather/calibration error, the thesis's x-axis):

- case 1 ``none``: GNSS only, unknowns x, y, z, clock (4 equations, 4 unknowns);
- case 2 ``pseudorange``: the altitude as a fictitious pseudorange from the Earth's centre (range
  |r| = R + h_baro, no clock term), weight 1/σ_baro² with σ_baro = σρ = 3 m;
- case 3 ``fixed_height``: the altitude as a known vertical coordinate, unknowns east, north,
  clock (3 unknowns).

Solutions come from :func:`estimators.gnss.pvt.solve_pvt` (the navscope solver, iterated to
convergence). Geometry: GPS broadcast orbits of ``datasets/gps_ephemeris.json``; the four
satellites above 10° with VDOP ≥ 0.6·PDOP (the vertical as the weak direction, as usual for
four satellites) whose PDOP is closest to ``--pdop`` (default 6); the crossover moves with the
geometry (≈ 10 m for a set with a small VDOP); user at 43.56 N, 1.47 E, 150 m.

Run: ``/tmp/venv/bin/python benchmarks/report_baro_montecarlo.py [--trials 1000 --step 5]``.
Prints, per barometer error, 3-D RMS of each case and the DOPs, then the crossover where case 2
stops being better than case 1 (thesis: ≈ 15-20 m).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from estimators.gnss.geodesy import ecef_to_enu, geodetic_to_ecef, rot_ecef_to_enu  # noqa: E402
from estimators.gnss.orbit import (  # noqa: E402
    as_table,
    satellite_state_at_reception,
    select_ephemerides,
)
from estimators.gnss.pvt import GnssObservations, PvtConfig, solve_pvt  # noqa: E402
from estimators.gnss.time import C_MPS  # noqa: E402
from recorders.rinex import read_ephemeris_json  # noqa: E402

USER_LLH = (np.radians(43.5605), np.radians(1.4685), 150.0)
SIGMA_PR_M = 3.0


def pick_geometry(target_pdop: float = 4.5):
    nav = read_ephemeris_json(REPO / "datasets" / "gps_ephemeris.json")
    ephs = nav.ephemerides
    e0 = ephs[0]
    user = geodetic_to_ecef(*USER_LLH)
    best = None
    for dt in range(0, 7200, 300):
        tow = e0.toe_s + dt - 3600.0
        table = select_ephemerides(ephs, e0.week, tow)
        prns = sorted(table)
        geo = satellite_state_at_reception(as_table([table[p] for p in prns]), e0.week, tow,
                                           user)
        enu = ecef_to_enu(geo.state.pos_ecef_m, user)
        el = np.arcsin(enu[:, 2] / np.linalg.norm(enu, axis=1))
        vis = np.flatnonzero(el > np.radians(10.0))
        for combo in itertools.combinations(vis, 4):
            u = -(geo.state.pos_ecef_m[list(combo)] - user)
            u /= np.linalg.norm(u, axis=1)[:, None]
            h = np.hstack([u, np.ones((4, 1))])
            try:
                q = np.linalg.inv(h.T @ h)
            except np.linalg.LinAlgError:
                continue
            pdop = np.sqrt(max(np.trace(q[:3, :3]), 0.0)) or np.inf
            rot = rot_ecef_to_enu(*USER_LLH[:2])
            vdop = np.sqrt(max((rot @ q[:3, :3] @ rot.T)[2, 2], 0.0))
            if vdop < 0.6 * pdop:  # a typical four-satellite fix: vertical the weak direction
                continue
            if best is None or abs(pdop - target_pdop) < abs(best[0] - target_pdop):
                best = (pdop, e0.week, tow, geo.state.pos_ecef_m[list(combo)],
                        [prns[i] for i in combo], np.degrees(el[list(combo)]))
    return best


def run(trials: int = 1000, errors=range(0, 51), seed: int = 1, target_pdop: float = 4.5):
    pdop, week, tow, sats, prns, el = pick_geometry(target_pdop)
    user = geodetic_to_ecef(*USER_LLH)
    ranges = np.linalg.norm(sats - user, axis=1)
    rng = np.random.default_rng(seed)
    noise = SIGMA_PR_M * rng.standard_normal((trials, 4))
    base = dict(elevation_mask_deg=0.0, sigma_pseudorange_m=SIGMA_PR_M, cn0_weighting=False,
                apply_troposphere=False, apply_ionosphere=False, fault_exclusion=False,
                sigma_baro_m=SIGMA_PR_M)
    # satellite positions given in the reception frame: pre-rotate back by the Sagnac angle so
    # the solver's own rotation restores them
    theta = -7.2921151467e-5 * ranges / C_MPS
    c, s = np.cos(theta), np.sin(theta)
    sats_tx = np.column_stack([c * sats[:, 0] + s * sats[:, 1], -s * sats[:, 0] + c * sats[:, 1],
                               sats[:, 2]])
    rows = []
    for e in errors:
        out = {}
        for mode in ("none", "pseudorange", "fixed_height"):
            cfg = PvtConfig(baro_mode=mode, **base)
            err = np.empty((trials, 3))
            dop = None
            for k in range(trials):
                obs = GnssObservations(tow, np.array(prns), sats_tx, np.zeros(4),
                                       ranges + noise[k],
                                       baro_height_m=None if mode == "none" else USER_LLH[2] + e)
                sol = solve_pvt(obs, cfg, initial_pos_ecef_m=user)
                err[k] = ecef_to_enu(sol.pos_ecef_m, user)
                dop = sol.dop
            out[mode] = (float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), dop)
        rows.append((e, out))
    return pdop, prns, el, rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--step", type=int, default=5)
    ap.add_argument("--pdop", type=float, default=6.0,
                    help="PDOP of the 4-satellite geometry searched for (default 6)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    pdop, prns, el, rows = run(args.trials, range(0, 51, args.step), target_pdop=args.pdop)
    print(f"geometry: PRN {prns}, elevations {np.round(el, 1).tolist()} deg, PDOP {pdop:.2f}; "
          f"σρ = {SIGMA_PR_M} m, {args.trials} solutions per barometer error")
    d1, d2, d3 = (rows[0][1][m][1] for m in ("none", "pseudorange", "fixed_height"))
    print("DOPs (gdop pdop hdop vdop):")
    for name, d in (("case 1 GPS only", d1), ("case 2 fictitious pseudorange", d2),
                    ("case 3 fixed height", d3)):
        print(f"  {name:30s} {d.gdop:6.2f} {d.pdop:6.2f} {d.hdop:6.2f} {d.vdop:6.2f}")
    print(f"{'baro err m':>10s} {'case1 3D RMS':>13s} {'case2 3D RMS':>13s} {'case3 3D RMS':>13s}")
    crossover = None
    for e, out in rows:
        r1, r2, r3 = (out[m][0] for m in ("none", "pseudorange", "fixed_height"))
        print(f"{e:10.0f} {r1:13.2f} {r2:13.2f} {r3:13.2f}")
        if crossover is None and r2 > r1:
            crossover = e
    print(f"crossover (case 2 no longer better than GPS only): {crossover} m "
          f"(thesis: about 15-20 m); run time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
