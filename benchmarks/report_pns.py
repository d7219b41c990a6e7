"""Issue-6 acceptance figures of the PNS on seeded simulations (and walk_0827 when present).

    python benchmarks/report_pns.py [--seed N] [--seeds N ...] [--workdir DIR] [--only NAME ...]
    python benchmarks/report_pns.py --write-prior datasets/pns_speed_prior.json

Sections (``--only``): ``pocket`` (pocket-walk 780 s, GPS only for the first minute, filter vs
gyro heading), ``handheld`` (handheld-walk 240 s, 30 s of GPS after the first fix: unconstrained
vs constrained-only), ``calibration`` (over ``--seeds`` and walkers A and B: distance error with
calibration on the whole walk / its first 20 % / the first minute (+ max and final 2-D error) /
the stored default coefficients only, each with the shipped prior and without it,
``pns.prior=none``), ``collinearity`` (over ``--seeds``: pace spread and singular values of the
calibration epochs — why short calibrations extrapolate badly), ``distance`` (full / first 20 % /
stored-class calibration on the full pocket-walk with GPS), ``frequency`` (step count,
periodogram FREQ RMS against the held 2-step and the window-matched truth, the Appendix D table:
estimator × window, frequency error vs truth and correlation with the true speed), ``features``
(feature-selection correlations), ``person`` (walker A vs B coefficients and cross-use),
``reference`` (calibration on the noisy GPS Doppler speed vs the true speed), ``ins`` (over
``--seeds``: C-INS / E-INS / PNS one minute after a static alignment, at rest and walking,
§6.3.2), ``real`` (walk_0827: calibration on the RTK speed of the first 40 s of walking, then
distance error and 2-D error of the PNS track against RTK, constrained and automatic modes).

Every figure is produced by running the replay pipeline (the same stages as ``navscope replay``)
on ``navscope simulate`` recordings with a sink that only keeps the metrics; scoring reads truth,
the estimators never do. Nothing is tuned to the output.

``--write-prior PATH`` regenerates the shipped speed-model prior
(``datasets/pns_speed_prior.json``): whole-walk GPS calibrations (the stage's own reliable epochs,
method 1 without prior) of pocket walks of walkers A and B on seeds ``PRIOR_SEEDS`` — never the
evaluation seeds of the report or the tests (1–10) — their coefficient mean and covariance and
the residual speed noise; and the same for the trunk placement (``placements.trunk``): the
pocket-walk storyline on the same seeds and walkers with the device in the hand (odd seeds) or at
the ear (even seeds) for the whole walk (``placement.kind=handheld``,
``placement.handheld_moves=0``), never the evaluation seeds (handheld-walk 0–10).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchlib import REAL_WALK, MetricSink, quiet_cli, real_walk_mcap  # noqa: E402

from estimators import frames as fr  # noqa: E402
from estimators.earth import geodetic_to_ned  # noqa: E402
from estimators.ins import strapdown_ned as sd  # noqa: E402
from estimators.pedestrian import features as fe  # noqa: E402
from estimators.pedestrian import placement as pl  # noqa: E402
from estimators.pedestrian import speed_model as sm  # noqa: E402
from estimators.pedestrian import step_frequency as sf  # noqa: E402
from estimators.pedestrian.dead_reckoning import dead_reckon  # noqa: E402
from navscope import config, stages  # noqa: E402
from navscope.pipeline import Pipeline  # noqa: E402
from navscope.source import Drop, load, open_recording  # noqa: E402
from navscope.stages import pns as pns_stage  # noqa: E402
from navscope.stages.attitude import imu_frd  # noqa: E402
from navscope.stages.basic import to_enu  # noqa: E402

FAST = ["spp.enabled=false", "receiver.enabled=false", "attitude.peers=false",
        "attitude.single_gyro=false", "baro.enabled=false"]


def simulate(workdir: Path, scenario: str, seed: int, duration=None, sets=()) -> Path:
    tag = "_".join([scenario, str(seed), str(duration or "full"), *[s.replace("=", "-")
                                                                  for s in sets]])
    path = workdir / f"{tag}.mcap"
    if not path.exists():
        args = ["simulate", scenario, "-o", str(path), "--seed", str(seed)]
        if duration:
            args += ["--duration", str(duration)]
        for s in sets:
            args += ["--set", s]
        quiet_cli(args)
    return path


def replay(mcap: Path, drops=(), sets=()):
    block = load(open_recording(mcap), [Drop.parse(d) for d in drops])
    sink = MetricSink()
    pipe = Pipeline(stages.ALL, config.load_overrides(None, [*FAST, *sets]))
    pipe.run([block], sink)
    return sink.metrics, block


def m(metrics, name):
    return metrics.get(f"/metrics/pns/{name}", float("nan"))


def cmd(mcap, drops, sets):
    d = " ".join(f"--drop '{x}'" for x in drops)
    s = " ".join(f"--set {x}" for x in sets)
    return f"navscope replay {mcap.name} {d} {s}".strip()


def section_pocket(w, seed):
    mcap = simulate(w, "pocket-walk", seed)
    drops = ["/gps/**@60:", "/gnss/**@60:"]
    print(f"\n## pocket-walk 780 s, GPS only for the first minute (seed {seed})")
    rows = {}
    for h in ("filter", "gyro"):
        sets = [f"pns.heading_source={h}"]
        met, _ = replay(mcap, drops, sets)
        rows[h] = met
        print(f"- {h:6s}: max 2-D {m(met, 'max_2d_error_m'):.1f} m "
              f"({m(met, 'max_2d_error_pct_distance'):.2f} % of {m(met, 'distance_walked_m'):.0f}"
              f" m), final {m(met, 'final_2d_error_m'):.1f} m "
              f"({m(met, 'final_2d_error_pct_distance'):.2f} %), distance error "
              f"{m(met, 'distance_error_pct'):+.2f} %, walking-direction error "
              f"{m(met, 'walking_direction_error_mean_deg'):.1f}°, step count "
              f"{m(met, 'step_count_error_pct'):+.2f} %  [`{cmd(mcap, drops, sets)}`]")
    ratio = m(rows["gyro"], "max_2d_error_m") / m(rows["filter"], "max_2d_error_m")
    print(f"- gyro / filter max-error ratio: {ratio:.2f} (target ≥ 3)")


def section_handheld(w, seed):
    mcap = simulate(w, "handheld-walk", seed)
    met0, block = replay(mcap, ["/gps/**@0:1"], ["pns.enabled=false"])
    fix = block.columns["/gps/fix"]
    first = (fix["stamp_ns"][fix["status"] >= 0][0] - block.start_ns) / 1e9
    drops = [f"/gps/**@{first + 30:.0f}:", f"/gnss/**@{first + 30:.0f}:"]
    print(f"\n## handheld-walk 240 s, 30 s of GPS after the first fix at {first:.0f} s "
          f"(seed {seed})")
    for mode in ("auto", "constrained"):
        sets = [f"pns.mode={mode}"]
        met, blk = replay(mcap, drops, sets)
        print(f"- mode {mode}: {blk.products['pns'].get('mode')}: max 2-D "
              f"{m(met, 'max_2d_error_m'):.1f} m, final {m(met, 'final_2d_error_m'):.1f} m, mean "
              f"walking-direction error {m(met, 'walking_direction_error_mean_deg'):.1f}°, "
              f"constrained-only max {m(met, 'constrained_max_2d_error_m'):.1f} m, device moves "
              f"detected {len(blk.products['pns'].get('move_times_ns', []))}, step count "
              f"{m(met, 'step_count_error_pct'):+.2f} %  [`{cmd(mcap, drops, sets)}`]")


def section_distance(w, seed, profile_dir):
    mcap = simulate(w, "pocket-walk", seed)
    print(f"\n## distance error, pocket-walk 780 s with GPS throughout (seed {seed})")
    for label, sets in (("whole walk", ["pns.calibration=gps"]),
                        ("first 20 %", ["pns.calibration=gps_fraction",
                                        "pns.calibration_fraction=0.2"]),
                        ("per-feature (method 2)", ["pns.method=per_feature"])):
        met, _ = replay(mcap, (), sets)
        print(f"- {label}: {m(met, 'distance_error_pct'):+.2f} %  [`{cmd(mcap, (), sets)}`]")
    # class coefficients learnt on another seed, used without GPS on this one
    other = simulate(w, "pocket-walk", seed + 100)
    sets = [f"pns.profile_dir={profile_dir}", "pns.profile=report", "pns.save_profile=true"]
    replay(other, (), sets)
    sets2 = [f"pns.profile_dir={profile_dir}", "pns.profile=report", "pns.calibration=stored"]
    met, _ = replay(mcap, ["/gps/**"], sets2)
    print(f"- stored class coefficients (learnt on seed {seed + 100}, no GPS on seed {seed}): "
          f"{m(met, 'distance_error_pct'):+.2f} %  [`{cmd(other, (), sets)}` then "
          f"`{cmd(mcap, ['/gps/**'], sets2)}`]")


def _truth_steps(block):
    return np.array([e.stamp_ns for e in block.messages["/truth/events"] if e.text == "step"],
                    np.int64)


def section_frequency(w, seed):
    mcap = simulate(w, "pocket-walk", seed)
    met, block = replay(mcap, (), [])
    print(f"\n## steps and step frequency, pocket-walk 780 s (seed {seed})")
    print(f"- step count error {m(met, 'step_count_error'):+.0f} "
          f"({m(met, 'step_count_error_pct'):+.2f} %) of {m(met, 'steps_true'):.0f}")
    imu = block.columns["/imu"]
    t = (imu["stamp_ns"] - block.start_ns) / 1e9
    fs = 1.0 / np.median(np.diff(t))
    a = fe.accel_norm_mps2(imu["accel_mps2"])
    st_true = (_truth_steps(block) - block.start_ns) / 1e9
    f_true = sf.step_timing_frequency_at(t, st_true, 2)  # 2-step truth frequency
    truth = block.columns["/truth/state"]
    v_true = np.hypot(truth["vel_ned_mps"][:, 0], truth["vel_ned_mps"][:, 1])
    walking = block.products["pns"]["walking"]
    inner = walking & np.isfinite(f_true) & (t > 10)
    # the held 2-step truth describes the last two steps (lagging a centred 2 s window by ≈ 0.5 s,
    # 0.2 Hz during a pace change): the window-matched truth is the true step rate over the same
    # centred 2 s window (true step index interpolated between the true step times), scored on
    # windows entirely inside continuous stepping (true steps < 1 s apart: a window straddling
    # a stop or a start has no single frequency)
    f2 = block.products["pns"]["freq_hz"]
    k_true = np.arange(st_true.size, dtype=float)
    f_win = (np.interp(t + 1.0, st_true, k_true, left=np.nan, right=np.nan)
             - np.interp(t - 1.0, st_true, k_true, left=np.nan, right=np.nan)) / 2.0
    j = np.searchsorted(st_true, t) - 1
    valid = (j >= 0) & (j < st_true.size - 1)
    stepping = np.zeros(t.size, bool)
    stepping[valid] = np.diff(st_true)[j[valid]] < 1.0
    full = ndimage.binary_erosion(stepping, np.ones(2 * int(fs) + 1, bool)) & inner

    def rms(x):
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean(x * x)))

    print(f"- periodogram FREQ (2 s centred) RMS error: {rms(f2[inner] - f_true[inner]):.3f} Hz "
          f"vs the held 2-step truth (all walking samples), {rms(f2[inner] - f_win[inner]):.3f}"
          f" Hz vs the window-matched truth, {rms(f2[full] - f_win[full]):.3f} Hz on windows "
          f"entirely inside continuous stepping ({100.0 * full.sum() / inner.sum():.0f} % of the "
          "walking samples; target ≤ 0.05 Hz)")
    print("\nAppendix D: estimator × window, RMS error vs the truth step frequency (Hz) and "
          "correlation with the true speed (2 s mean)")
    print("| estimator | 1 step | 2 steps | 1 s | 2 s |\n|---|---|---|---|---|")
    v2 = np.convolve(v_true, np.ones(int(2 * fs)) / int(2 * fs), mode="same")
    idx = np.searchsorted(t, st_true).clip(0, t.size - 1)
    for name in ("step_timing", "periodogram", "welch", "prony", "levinson", "modcov"):
        cells = []
        for win in ("1step", "2step", 1.0, 2.0):
            if name == "step_timing":
                if not isinstance(win, str):
                    cells.append("—")
                    continue
                f = sf.step_timing_frequency_at(t, st_true, 1 if win == "1step" else 2)
            elif isinstance(win, str):
                k = 1 if win == "1step" else 2
                bounds = np.column_stack([idx[:-k] - int(0.5 * fs), idx[k:] + int(0.5 * fs)])
                vals = sf.window_frequencies(a, fs, bounds[::4], name)
                f = np.interp(t, t[idx[k:][::4]], vals)
            else:
                f = sf.sliding_frequency(a, fs, win, name, hop_s=0.5)
            e = f[inner] - f_true[inner]
            ok = np.isfinite(e)
            rms = np.sqrt(np.mean(e[ok] ** 2))
            corr = np.corrcoef(f[inner][ok], v2[inner][ok])[0, 1]
            cells.append(f"{rms:.3f} / {corr:.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("(step_timing uses the true step times: the reference itself at 2 steps)")


def section_features(w, seed):
    mcap = simulate(w, "pocket-walk", seed)
    block = load(open_recording(mcap))
    imu = block.columns["/imu"]
    fs = 1.0 / np.median(np.diff(imu["stamp_ns"] / 1e9))
    a = fe.accel_norm_mps2(imu["accel_mps2"])
    feats = fe.time_window_features(a, fs, 2.0, True).as_dict()
    truth = block.columns["/truth/state"]
    v = np.hypot(truth["vel_ned_mps"][:, 0], truth["vel_ned_mps"][:, 1])
    v = np.convolve(v, np.ones(int(2 * fs)) / int(2 * fs), mode="same")
    walking = np.isfinite(truth["walking_heading_deg"])
    names = list(feats)
    x = np.column_stack([feats[k][walking] for k in names])
    print(f"\n## feature selection (2 s centred windows, walking samples, seed {seed})")
    print("| feature | corr with speed |\n|---|---|")
    for i, k in enumerate(names):
        print(f"| {k} | {np.corrcoef(x[:, i], v[walking])[0, 1]:.3f} |")
    cc = np.corrcoef(x.T)
    print("cross-correlation: " + ", ".join(
        f"{names[i]}~{names[j]} {cc[i, j]:.2f}" for i in range(len(names))
        for j in range(i + 1, len(names)) if abs(cc[i, j]) > 0.95))


def _fit(mcap, ref="truth"):
    block = load(open_recording(mcap))
    imu = block.columns["/imu"]
    t = (imu["stamp_ns"] - block.start_ns) / 1e9
    fs = 1.0 / np.median(np.diff(t))
    a = fe.accel_norm_mps2(imu["accel_mps2"])
    feats = fe.time_window_features(a, fs, 2.0, True)
    truth = block.columns["/truth/state"]
    walking = np.isfinite(truth["walking_heading_deg"])
    vt = np.hypot(truth["vel_ned_mps"][:, 0], truth["vel_ned_mps"][:, 1])
    if ref == "truth":
        tr, vr = t[::100], np.convolve(vt, np.ones(100) / 100, "same")[::100]
    else:
        vel = block.columns["/gps/velocity"]
        tr = (vel["stamp_ns"] - block.start_ns) / 1e9
        vr = np.hypot(vel["vel_enu_mps"][:, 0], vel["vel_enu_mps"][:, 1])
    model = sm.calibrate_speed_model(t, feats.mean_mps2, feats.freq_hz, feats.rms1_mps2, tr, vr,
                                     walking=walking)
    return model, (t, feats, walking, vt)


def _dist_err(model, data):
    t, feats, walking, vt = data
    v = np.where(walking, model.speed_mps(feats.mean_mps2, feats.freq_hz, feats.rms1_mps2), 0)
    return sm.distance_error_percent(t, v, sm.distance_m(t, vt))


def section_person(w, seed):
    a_mcap = simulate(w, "pocket-walk", seed)
    b_mcap = simulate(w, "pocket-walk", seed, sets=("walk.walker=B",))
    ma, da = _fit(a_mcap)
    mb, db = _fit(b_mcap)
    print(f"\n## person dependence (true-speed calibration, seed {seed})")
    print(f"- walker A coefficients {np.round(ma.coefficients, 4)}, "
          f"B {np.round(mb.coefficients, 4)}")
    print(f"- distance error: A with A {_dist_err(ma, da):+.2f} %, "
          f"B with B {_dist_err(mb, db):+.2f} %, B with A's {_dist_err(ma, db):+.2f} %, "
          f"A with B's {_dist_err(mb, da):+.2f} %")


def section_reference(w, seed):
    mcap = simulate(w, "pocket-walk", seed)
    mt, data = _fit(mcap, "truth")
    mg, _ = _fit(mcap, "gps")
    print(f"\n## reference quality (seed {seed}): calibration on the true speed "
          f"{_dist_err(mt, data):+.2f} %, on the standalone GPS Doppler speed "
          f"{_dist_err(mg, data):+.2f} % (thesis: 1 % vs 27 %)")


def _true_ne(block, t_ns):
    """True north, east (m, the shared ENU origin) at ``t_ns`` (scoring only)."""
    tr = block.columns["/truth/state"]
    tt = np.asarray(tr["stamp_ns"], np.int64)
    ok = np.isfinite(tr["lat_deg"])
    enu = to_enu(block, tr["lat_deg"][ok], tr["lon_deg"][ok], tr["height_m"][ok])
    return np.interp(t_ns, tt[ok], enu[:, 1]), np.interp(t_ns, tt[ok], enu[:, 0])


def ins_minute(block, start_s: float, minute_s: float = 60.0, alignment_s: float = 10.0):
    """Horizontal error (m) after ``minute_s`` of C-INS, E-INS and PNS started together at
    ``start_s`` (s from the recording start, after ``alignment_s`` at rest: the ``ins`` stage's
    static alignment, :mod:`navscope.stages.ins_static`): each one's displacement since the
    start minus the true one. C-INS integrates the gyros, E-INS takes the attitude filter's
    attitude, the PNS is the stage's track (GPS used for its calibration and offset only)."""
    t_ns, t_s, gyro, accel, _ = imu_frd(block)
    t_s = t_s - t_s[0]
    k_al = int(np.searchsorted(t_s, start_s - alignment_s))
    k0 = int(np.searchsorted(t_s, start_s))
    k1 = int(np.searchsorted(t_s, start_s + minute_s))
    tr = block.columns["/truth/state"]
    i0 = int(np.searchsorted(tr["stamp_ns"], t_ns[k0]))
    lat, lon, h = (math.radians(tr["lat_deg"][i0]), math.radians(tr["lon_deg"][i0]),
                   float(tr["height_m"][i0]))
    q_att = np.asarray(block.products["attitude"]["quat_wxyz_frd2ned"], float)
    psi = math.radians(float(fr.device_heading_deg(q_att[k0 - 1][None])[0]))
    al = sd.align_static(gyro[k_al:k0], accel[k_al:k0], lat, psi, h)
    st = sd.NavState(lat, lon, h, np.zeros(3), al.quat_wxyz_frd2ned)
    sl = slice(k0, k1 + 1)
    tracks = {"C-INS": sd.mechanize_ned(t_s[sl], gyro[sl], accel[sl], st,
                                        al.gyro_bias_frd_radps, al.accel_bias_frd_mps2),
              "E-INS": sd.mechanize_ned(t_s[sl], gyro[sl], accel[sl], st, 0.0,
                                        al.accel_bias_frd_mps2, quat_wxyz_frd2ned=q_att[sl])}
    n_t, e_t = _true_ne(block, t_ns[[k0, k1]])
    true_d = np.array([n_t[1] - n_t[0], e_t[1] - e_t[0]])
    out = {}
    for name, trk in tracks.items():
        ne = geodetic_to_ned(trk.lat_rad[[0, -1]], trk.lon_rad[[0, -1]], trk.height_m[[0, -1]],
                             lat, lon, h)[:, :2]
        out[name] = float(np.linalg.norm(ne[1] - ne[0] - true_d))
    pos = block.products["pns"]["pos_ned_m"]
    out["PNS"] = float(np.linalg.norm(pos[k1, :2] - pos[k0, :2] - true_d))
    out["walked_m"] = float(np.linalg.norm(true_d))
    return out


def section_ins(w, seeds):
    """§6.3.2: one minute of classical INS (gyro attitude), INS with the drift-free attitude and
    the PNS on the same data, at rest (``static``, 75 s) and walking (``pocket-walk``, 300 s:
    10 s at rest for the alignment, the calibration turn, then walking; the PNS calibrated on
    the GPS of the whole recording, as the thesis's protocol allows), over ``seeds``."""
    print(f"\n## C-INS / E-INS / PNS, one minute after a 10 s static alignment (seeds "
          f"{', '.join(map(str, seeds))}; thesis walking: 950 / 90 / 5 m)")
    for scenario, duration in (("static", 75), ("pocket-walk", 300)):
        rows = []
        for seed in seeds:
            mcap = simulate(w, scenario, seed, duration)
            _met, block = replay(mcap)
            r = ins_minute(block, 10.0)
            rows.append([r["C-INS"], r["E-INS"], r["PNS"]])
            print(f"- {scenario} seed {seed}: C-INS {r['C-INS']:.1f} m, E-INS {r['E-INS']:.1f} m,"
                  f" PNS {r['PNS']:.2f} m (true displacement {r['walked_m']:.0f} m)  "
                  f"[`{cmd(mcap, (), ())}`]")
        c, e, p = np.mean(rows, axis=0)
        ratio = f", E-INS / PNS {e / p:.0f}" if p > 0.01 else " (the PNS does not move at rest)"
        print(f"- **{scenario}, mean over {len(seeds)} seeds: C-INS {c:.0f} m, E-INS {e:.1f} m, "
              f"PNS {p:.2f} m; C-INS / E-INS {c / e:.1f}{ratio}** (thesis walking: 10.6 and 18)")


REAL_CALIBRATION_S = 40.0
"""Issue 6, real data: the speed model is calibrated on the RTK speed of the first 40 s of
walking of walk_0827; GPS is dropped after them."""


def section_real(w, _seed):
    """walk_0827 (hand-held, real): calibrate on the RTK speed of the first 40 s of walking (GPS
    dropped after them: the device-to-walking offset and the initial position come from those
    40 s of NAV-PVT), then the distance error over the rest and the 2-D error of the PNS track,
    dead-reckoned from the RTK position at the calibration end, against RTK. Reported, not
    tuned to."""
    mcap = real_walk_mcap(w)
    if mcap is None:
        print(f"\n## real walk_0827: skipped ({REAL_WALK} not present)")
        return
    _met, block = replay(mcap)
    pns = block.products["pns"]
    t0 = block.start_ns
    walk0 = (pns["t_ns"][pns["walking"]][0] - t0) / 1e9
    cal_end = walk0 + REAL_CALIBRATION_S
    drops = [f"/gps/**@{cal_end:.0f}:", f"/gnss/**@{cal_end:.0f}:"]
    tr = block.columns["/truth/state"]
    tt = (np.asarray(tr["stamp_ns"], np.int64) - t0) / 1e9
    v_rtk = np.hypot(tr["vel_ned_mps"][:, 0], tr["vel_ned_mps"][:, 1])
    cal = tt <= cal_end
    print(f"\n## real walk_0827 (hand-held, {tt[-1] - tt[0]:.0f} s of RTK): walking from "
          f"{walk0:.1f} s, speed model calibrated on the RTK speed of {walk0:.0f}–{cal_end:.0f} s,"
          f" GPS dropped after it")
    priors = pns_stage.load_placement_priors("default")
    for mode in ("auto", "constrained"):
        sets = [f"pns.mode={mode}"]
        met, block = replay(mcap, drops, sets)
        pns = block.products["pns"]
        t = (pns["t_ns"] - t0) / 1e9
        feats = (pns["mean_mps2"], pns["freq_hz"], pns["std_mps2"])
        print(f"- walking direction {pns.get('mode')} (`pns.mode={mode}`); the stage's own track "
              f"(NAV-PVT speed calibration, prior): distance error after the GPS "
              f"{m(met, 'distance_error_no_gps_pct'):+.1f} %, max 2-D "
              f"{m(met, 'max_2d_error_m'):.1f} m  [`{cmd(mcap, drops, sets)}`]")
        rest = t >= cal_end
        n_t, e_t = _true_ne(block, pns["t_ns"][rest])
        d_rtk = float(np.sum(np.hypot(np.diff(n_t), np.diff(e_t))))
        k0 = int(np.flatnonzero(rest)[0])
        az = np.radians(pns["walking_heading_deg"][k0:])
        for label, prior in (("least squares", None),
                             ("shipped prior (trunk)", priors.get(pl.TRUNK) if priors else None)):
            model = sm.calibrate_speed_model(t, *feats, tt[cal], v_rtk[cal],
                                             walking=pns["walking"], prior=prior)
            speed = np.where(pns["walking"], model.speed_mps(*feats), 0.0)
            d = sm.distance_m(t[rest], speed[rest])
            north, east = dead_reckon(t[k0:], speed[k0:], np.nan_to_num(az), n_t[0], e_t[0])
            err = np.hypot(north - n_t, east - e_t)
            print(f"  - RTK calibration, {label} {np.round(model.coefficients, 3)}: distance "
                  f"error {100 * (d - d_rtk) / d_rtk:+.1f} % over {d_rtk:.0f} m "
                  f"({t[-1] - cal_end:.0f} s); 2-D error max {err.max():.1f} m "
                  f"({100 * err.max() / d_rtk:.1f} % of the distance), final {err[-1]:.1f} m, "
                  f"p95 {np.percentile(err, 95):.1f} m")


PRIOR_SEEDS = (1001, 1002, 1003, 1004)
PRIOR_WALKERS = ("A", "B")
FIRST_MINUTE = ["/gps/**@60:", "/gnss/**@60:"]


def calibration_samples(mcap: Path) -> dict:
    """The stage's calibration epochs (features (M, 3), GPS speed (M,)) of the whole walk, of
    the first 20 % of the reliable-GPS span and of the first minute of the recording."""
    _met, block = replay(mcap, (), ["pns.prior=none", "attitude.enabled=false"])
    pr = block.products["pns"]
    s = pns_stage.PnsStageSettings()
    gps = pns_stage.gps_reference(block, s)
    rel = gps.reliable
    t0 = int(pr["t_ns"][0])
    t_s = (pr["t_ns"] - t0) / 1e9
    tg = (gps.t_ns[rel] - t0) / 1e9
    vg = np.hypot(gps.vel_enu_mps[rel, 0], gps.vel_enu_mps[rel, 1])
    out = {}
    for label, frac, t_max in (("whole", 1.0, np.inf), ("first 20 %", 0.2, np.inf),
                               ("first minute", 1.0, 60.0)):
        keep = tg < t_max
        out[label] = sm.reference_samples(t_s, pr["mean_mps2"], pr["freq_hz"], pr["std_mps2"],
                                          tg[keep], vg[keep], frac, pr["walking"],
                                          s.min_calibration_speed_mps)
    return out


def whole_walk_samples(mcap: Path):
    return calibration_samples(mcap)["whole"]


def section_collinearity(w, seeds):
    print(f"\n## why short calibrations extrapolate badly (pocket-walk, seeds "
          f"{', '.join(map(str, seeds))}): pace spread of the calibration epochs and the "
          "singular values of the unit-RMS (MEAN, FREQ, STD) design (σ2/σ1, σ3/σ1; method 1 "
          f"drops directions below RCOND = {sm.RCOND:g})")
    print("| walk | calibration | epochs | GPS speed m/s | FREQ Hz | corr(FREQ, STD) | "
          "σ2/σ1, σ3/σ1 | (A, B, C) plain |\n|---|---|---|---|---|---|---|---|")
    for walker in ("A", "B"):
        for seed in seeds:
            mcap = simulate(w, "pocket-walk", seed,
                            sets=() if walker == "A" else ("walk.walker=B",))
            for label, (x, v) in calibration_samples(mcap).items():
                scale = np.sqrt(np.mean(x * x, axis=0))
                sv = np.linalg.svd(x / scale, compute_uv=False)
                model = sm.fit_linear_speed_model(x[:, 0], x[:, 1], x[:, 2], v)
                print(f"| {walker} seed {seed} | {label} | {v.size} | {v.mean():.2f} ± "
                      f"{v.std():.2f} | {x[:, 1].mean():.2f} ± {x[:, 1].std():.3f} | "
                      f"{np.corrcoef(x[:, 1], x[:, 2])[0, 1]:.2f} | {sv[1] / sv[0]:.4f}, "
                      f"{sv[2] / sv[0]:.4f} | {np.round(model.coefficients, 3)} |")


def trunk_walk_sets(seed: int, walker: str) -> tuple[str, ...]:
    """Simulator settings of a trunk-placement calibration walk: the pocket-walk storyline (pace
    changes, stops) with the device in the hand (odd seeds) or at the ear (even seeds) for the
    whole walk (hand-held placement without moves)."""
    pose = "hand" if seed % 2 else "ear"
    return (f"walk.walker={walker}", "placement.kind=handheld", "placement.handheld_moves=0",
            f"placement.handheld_initial_pose={pose}")


def _prior_from_walks(w: Path, walks, label: str, source: str):
    """Whole-walk method-1 fits of ``walks`` = [(walker, seed, sets), ...] → (prior, training)."""
    training, coefs, resid = [], [], []
    for walker, seed, sets in walks:
        mcap = simulate(w, "pocket-walk", seed, sets=sets)
        x, v = whole_walk_samples(mcap)
        model = sm.fit_linear_speed_model(x[:, 0], x[:, 1], x[:, 2], v)
        r = v - x @ model.coefficients
        coefs.append(model.coefficients)
        resid.append(r)
        training.append({"scenario": "pocket-walk", "walker": walker, "seed": seed,
                         "settings": list(sets), "epochs": int(v.size),
                         "coefficients": model.coefficients.tolist(),
                         "residual_rms_mps": float(np.sqrt(np.mean(r * r)))})
        print(f"- {label} walker {walker} seed {seed}: {v.size} epochs, (A, B, C) = "
              f"{np.round(model.coefficients, 4)}, residual "
              f"{training[-1]['residual_rms_mps']:.3f} m/s")
    rms = float(np.sqrt(np.mean(np.concatenate(resid) ** 2)))
    window_s = pns_stage.PnsStageSettings().window_s
    prior = sm.SpeedModelPrior.from_models(
        coefs, rms, epochs_per_window=window_s * 1.0,
        source=source)
    return prior, training


def write_prior(w: Path, out: Path) -> None:
    walkers, seeds = "/".join(PRIOR_WALKERS), ", ".join(map(str, PRIOR_SEEDS))
    trunk, trunk_training = _prior_from_walks(
        w, [(walker, seed, trunk_walk_sets(seed, walker)) for walker in PRIOR_WALKERS
            for seed in PRIOR_SEEDS], "trunk (hand / ear)",
        f"whole-walk GPS calibrations, pocket-walk storyline, trunk (hand / ear) placement, "
        f"walkers {walkers}, seeds {seeds}")
    prior, training = _prior_from_walks(
        w, [(walker, seed, (f"walk.walker={walker}",)) for walker in PRIOR_WALKERS
            for seed in PRIOR_SEEDS], "leg (pocket)",
        f"whole-walk GPS calibrations, pocket-walk, walkers {walkers}, seeds {seeds}")
    doc = {"format": pns_stage.PRIOR_FORMAT, "version": 2,
           "description": "Gaussian prior on the PNS speed model v = A·MEAN + B·FREQ + C·STD "
                          "(m/s from m/s², Hz, m/s²; thesis §3.5.2.3 stored coefficients): mean "
                          "and covariance of whole-walk calibrations of two simulated walkers; "
                          "noise_mps = residual RMS × sqrt(epochs per 2 s feature window at 1 Hz)."
                          " `prior`: device in the trouser pocket (leg placement); "
                          "`placements.trunk`: device in the hand or at the ear (trunk "
                          "placement: no leg-swing lever arm, so a different MEAN and STD of |f|"
                          " at the same pace)",
           "generator": "python benchmarks/report_pns.py --write-prior "
                        "datasets/pns_speed_prior.json",
           "prior": prior.to_dict(), "training": training,
           "placements": {"trunk": trunk.to_dict()},
           "placement_training": {"trunk": trunk_training}}
    out.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"prior mean {np.round(prior.mean, 4)}, noise {prior.noise_mps:.3f} m/s; trunk "
          f"{np.round(trunk.mean, 4)}, noise {trunk.noise_mps:.3f} m/s → {out}")


def section_calibration(w, seeds):
    print(f"\n## speed-model calibration, pocket-walk 780 s, seeds {', '.join(map(str, seeds))}"
          " (distance error %; prior = shipped datasets/pns_speed_prior.json, none = "
          "`pns.prior=none`)")
    print("| walk | prior | whole | first 20 % | first minute | first-minute max / final 2-D "
          "(% of distance) | stored default only |\n|---|---|---|---|---|---|---|")
    cases = (("whole", (), ["pns.calibration=gps"]),
             ("20", (), ["pns.calibration=gps_fraction", "pns.calibration_fraction=0.2"]),
             ("minute", FIRST_MINUTE, []),
             ("stored", ["/gps/**"], ["pns.calibration=stored", "pns.profile_dir=/nonexistent"]))
    summary: dict[tuple, list] = {}
    for walker in ("A", "B"):
        for seed in seeds:
            mcap = simulate(w, "pocket-walk", seed,
                            sets=() if walker == "A" else ("walk.walker=B",))
            for prior in ("default", "none"):
                cells = []
                for name, drops, sets in cases:
                    if name == "stored" and prior == "none":
                        cells.append("no track")
                        continue
                    # the distance error needs no attitude; the first-minute track does
                    fast = [] if name == "minute" else ["attitude.enabled=false"]
                    met, _ = replay(mcap, drops, [*sets, *fast, f"pns.prior={prior}"])
                    d = m(met, "distance_error_pct")
                    summary.setdefault((prior, name), []).append(abs(d))
                    cells.append(f"{d:+.2f}")
                    if name == "minute":
                        mx, fin = (m(met, "max_2d_error_pct_distance"),
                                   m(met, "final_2d_error_pct_distance"))
                        summary.setdefault((prior, "max2d"), []).append(mx)
                        cells.append(f"{mx:.2f} / {fin:.2f}")
                print(f"| {walker} seed {seed} | {prior} | " + " | ".join(cells) + " |")
    for prior in ("default", "none"):
        worst = {k[1]: max(v) for k, v in summary.items() if k[0] == prior}
        print(f"- worst |distance error| with prior {prior}: " + ", ".join(
            f"{k} {v:.2f} %" for k, v in worst.items() if k != "max2d")
            + f"; worst first-minute max 2-D {worst['max2d']:.2f} % of the distance")
    print("(targets: whole ≤ 1 %, first 20 % ≤ 3 %, stored only ≤ 5 %, first-minute max 2-D "
          "≤ 2 % and final ≤ 1.5 % of the distance)")


SECTIONS = {"pocket": section_pocket, "handheld": section_handheld,
            "calibration": section_calibration, "collinearity": section_collinearity,
            "distance": section_distance,
            "frequency": section_frequency,
            "features": section_features, "person": section_person,
            "reference": section_reference, "ins": section_ins, "real": section_real}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", default=None, help="where simulated recordings are cached")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="seeds of the calibration, collinearity and ins sections (default: "
                         "--seed)")
    ap.add_argument("--only", nargs="*", choices=sorted(SECTIONS))
    ap.add_argument("--write-prior", metavar="PATH", default=None,
                    help="regenerate the speed-model prior file and exit")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="navscope-pns-") as tmp:
        work = Path(args.workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.write_prior:
            write_prior(work, Path(args.write_prior))
            return 0
        for name in args.only or list(SECTIONS):
            if name == "distance":
                section_distance(work, args.seed, Path(tmp) / "profiles")
            elif name in ("calibration", "collinearity", "ins"):
                SECTIONS[name](work, args.seeds or [args.seed])
            else:
                SECTIONS[name](work, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
