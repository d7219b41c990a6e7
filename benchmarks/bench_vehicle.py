"""Speed: one hour of 100 Hz IMU through the along-track INS + tight EKF (budget ≤ 5 s).

    /tmp/venv/bin/python benchmarks/bench_vehicle.py [--minutes 60] [--json OUT]

The simulated drive, the attitude filter and the satellite states (prepare_epochs, vectorised)
are built first and not timed; timed: the along-track inputs (eq. 6.7–6.10) and
:func:`estimators.ins.tight_ekf.run_tight_ekf` (INS at 100 Hz, filter at 10 Hz, GNSS at 1 Hz,
all satellites, Doppler + pseudorange, baro, ZUPT at the attitude filter's rest flags, heading
state initialised from the first SPP course), warm
(a first short run compiles the kernels); separately, the vehicle stage's SPP of every epoch
(:func:`navscope.stages.vehicle.spp_fixes`: one vectorised satellite-state call, WLS per epoch).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from benchlib import add_json_arg, figure, write_json

from estimators.earth import normal_gravity_mps2
from estimators.ins import tight_ekf as te
from tests.vehicle_drive import raw_inputs, shared_drive


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--minutes", type=float, default=60.0)
    add_json_arg(p)
    args = p.parse_args()
    t_build = time.perf_counter()
    sim, att = shared_drive(seed=5, duration_s=args.minutes * 60.0)
    raw = raw_inputs(sim)
    epochs = te.prepare_epochs(sim.nav.ephemerides, raw["t_tag_s"], raw["week"], raw["tow_s"],
                               raw["prn"], raw["pseudorange_m"], raw["doppler_hz"],
                               raw["cn0_dbhz"])
    sel = te.select_satellites([e.prn for e in epochs], "all")
    build_s = time.perf_counter() - t_build
    from navscope.stages.vehicle import _inputs_with_axes, spp_fixes

    spp = spp_fixes({k: (v[:60] if isinstance(v, list) else v[:60]) for k, v in raw.items()},
                    sim.nav.ephemerides, sim.nav.iono_alpha, sim.nav.iono_beta)
    i0 = int(np.flatnonzero(np.isfinite(spp.lat_rad) & (spp.t_s > 11))[0])
    origin = (spp.lat_rad[i0], spp.lon_rad[i0], spp.height_m[i0])
    init = te.TightInit(*origin, clock_bias_m=spp.clock_bias_m[i0],
                        clock_drift_mps=spp.clock_drift_mps[i0])
    s = te.TightSettings(iono_alpha=sim.nav.iono_alpha, iono_beta=sim.nav.iono_beta)
    t = sim.imu_t_s
    q = np.where(np.isfinite(att.quat_wxyz).all(axis=1)[:, None], att.quat_wxyz, [1, 0, 0, 0])
    g = float(normal_gravity_mps2(origin[0], origin[2]))
    axes = np.tile([1.0, 0.0, 0.0], (t.size, 1))
    bt = sim.baro_t_s[::10]
    bh = np.full(bt.size, origin[2])
    # warm-up (numba compilation) on the first 30 s
    n30 = 3000
    inp = _inputs_with_axes(q[:n30], sim.imu.accel_frd_mps2[:n30], g, axes[:n30])
    te.run_tight_ekf(t[:n30], inp, epochs[:30], sel[:30], s, origin, init, spp.t_s[i0])
    t0, c0 = time.perf_counter(), time.process_time()
    inp = _inputs_with_axes(q, sim.imu.accel_frd_mps2, g, axes)
    # GNSS course of the first SPP epochs (initialises the heading-error state, so the timed
    # run includes the heading and levelling couplings)
    course = np.full(len(epochs), np.nan)
    v = spp.vel_ned_mps
    fast = np.hypot(v[:, 0], v[:, 1]) >= s.heading_init_speed_mps
    course[:v.shape[0]][fast] = np.arctan2(v[fast, 1], v[fast, 0])
    res = te.run_tight_ekf(t, inp, epochs, sel, s, origin, init, spp.t_s[i0], bt, bh,
                           at_rest=att.at_rest, course_rad=course)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = t.size
    print(f"INS + tight EKF: {n} IMU samples ({n / 360000:.2f} h at 100 Hz), "
          f"{len(epochs)} GNSS epochs, {int(np.sum(res.n_pr + res.n_dop))} GNSS rows: "
          f"{dt:.2f} s wall, {cpu:.2f} s CPU ({cpu / n * 1e6:.2f} µs/sample; budget 5 s/h) "
          f"[setup not timed: {build_s:.1f} s]")
    h = n / 360000
    c0 = time.process_time()
    spp_all = spp_fixes(raw, sim.nav.ephemerides, sim.nav.iono_alpha, sim.nav.iono_beta)
    cpu_spp = time.process_time() - c0
    print(f"SPP fixes: {spp_all.t_s.size} epochs, {cpu_spp:.2f} s CPU")
    write_json(args.json, __file__, [
        figure("vehicle_ins_tight_ekf_cpu_s_per_h", "s", cpu / h),
        figure("vehicle_ins_tight_ekf_wall_s_per_h", "s", dt / h),
        figure("vehicle_spp_fixes_cpu_s_per_h", "s", cpu_spp / h),
    ])


if __name__ == "__main__":
    main()
