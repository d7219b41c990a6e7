"""Issue-6 acceptance figures of the PNS on seeded simulations (and walk_0827 when present).

    python benchmarks/report_pns.py [--seed N] [--workdir DIR] [--only NAME ...]

Sections (``--only``): ``pocket`` (pocket-walk 780 s, GPS only for the first minute, filter vs
gyro heading), ``handheld`` (handheld-walk 240 s, 30 s of GPS after the first fix: unconstrained
vs constrained-only), ``distance`` (full / first 20 % / stored-class calibration on the full
pocket-walk with GPS), ``frequency`` (step count, periodogram FREQ RMS, the Appendix D table:
estimator × window, frequency error vs truth and correlation with the true speed), ``features``
(feature-selection correlations), ``person`` (walker A vs B coefficients and cross-use),
``reference`` (calibration on the noisy GPS Doppler speed vs the true speed), ``ins``, ``real``.

Every figure is produced by running the replay pipeline (the same stages as ``navscope replay``)
on ``navscope simulate`` recordings with a sink that only keeps the metrics; scoring reads truth,
the estimators never do. Nothing is tuned to the output.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimators.pedestrian import features as fe  # noqa: E402
from estimators.pedestrian import speed_model as sm  # noqa: E402
from estimators.pedestrian import step_frequency as sf  # noqa: E402
from navscope import config, stages  # noqa: E402
from navscope.cli import main as cli  # noqa: E402
from navscope.pipeline import Pipeline  # noqa: E402
from navscope.source import Drop, load, open_recording  # noqa: E402

FAST = ["spp.enabled=false", "receiver.enabled=false", "attitude.peers=false",
        "attitude.single_gyro=false", "baro.enabled=false"]


class MetricSink:
    """Keeps ``/metrics/...`` values; everything else is discarded."""

    class _Rec:
        def __getattr__(self, name):
            return lambda *a, **k: None

    def __init__(self):
        self.metrics: dict[str, float] = {}
        self.entities: set[str] = set()
        self.rec = self._Rec()

    def metric(self, path, value):
        self.metrics[path] = float(value)

    def __getattr__(self, name):
        return lambda *a, **k: None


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
        cli(args)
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


def section_ins(_w, _seed):
    print("\n## C-INS / E-INS / PNS one-minute comparison: not produced by this report "
          "(estimators/ins/ is being written concurrently; no comparison wired here yet)")


def section_real(_w, _seed):
    print("\n## real walk_0827: not produced by this report yet (see the report notes)")


SECTIONS = {"pocket": section_pocket, "handheld": section_handheld,
            "distance": section_distance, "frequency": section_frequency,
            "features": section_features, "person": section_person,
            "reference": section_reference, "ins": section_ins, "real": section_real}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", default=None, help="where simulated recordings are cached")
    ap.add_argument("--only", nargs="*", choices=sorted(SECTIONS))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="navscope-pns-") as tmp:
        work = Path(args.workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        for name in args.only or list(SECTIONS):
            if name == "distance":
                section_distance(work, args.seed, Path(tmp) / "profiles")
            else:
                SECTIONS[name](work, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
