"""Attitude scoring against the reference (runs only when ``/truth/state`` exists).

The truth heading is recomputed from ``/truth/state`` quaternions with the attitude stage's
``easr_threshold_deg`` through :func:`estimators.frames.device_heading_deg` (the definition of
``/heading/truth``) and interpolated (unwrapped) onto each source's times. Scoring starts
``alignment_s`` after the recording start. One static value each, under ``/metrics/heading/``:

* ``<source>_rmse_deg``, ``<source>_mean_deg``, ``<source>_p99_deg`` (99th percentile of the
  absolute error), ``<source>_max_deg`` (maximum absolute error) for every heading source;
* ``gyro_drift_deg_per_min``: magnitude of the least-squares slope of the unwrapped ``gyro`` error;
* ``filter_normalised_error_rms``: RMS of error / filter σ (consistency, ideal 1);
* interference detection against the truth disturbance intervals of ``/truth/events``:
  ``interference_recall`` (fraction of the scored time inside disturbances that change the field
  magnitude or dip — kinds ``magnitude``, ``dashboard`` or unnamed — with the flag raised),
  ``interference_false_alarm_rate`` (fraction of the undisturbed time flagged),
  ``interference_rotation_detected_fraction`` (rotation-only disturbances: undetectable by design);
  ``mag_rmse_disturbed_deg``, ``filter_rmse_disturbed_deg``, ``filter_max_disturbed_deg`` and the
  same with ``_rotation_`` for rotation-only disturbances, when there are any.

* ``truth_tilt_gain_p95``, ``truth_tilt_gain_above_5_fraction``: the sensitivity of the EASR
  heading to the tilt along the true attitude (:func:`estimators.attitude.filter.
  heading_tilt_gain`, degrees of heading per degree of tilt; every 10th truth sample after the
  alignment): its 95th percentile and the fraction of the time above 5. A heading error of
  a few degrees at 1° of tilt error is then the definition's, not the filter's (the EASR rule
  of eq. 3.18 is near-singular for a device upside down at |pitch| ≈ 75°).

* ``easr_dr_error_ratio`` (thesis Fig. 4.28; when ``/truth/state`` has ``vel_ned_mps`` and
  ``pos_enu_m`` and the attitude product its ``quat_wxyz_frd2ned``): dead reckoning on the true
  travelled distance with the raw-Euler heading of the filter attitude and with its EASR heading,
  each with its own constant device-to-walking offset (circular mean against the true walking
  direction while walking faster than 0.3 m/s); the ratio of the final position errors (raw /
  EASR), with ``easr_dr_final_error_raw_m`` and ``easr_dr_final_error_easr_m``.

``/truth/events`` format parsed (the simulator's): a line containing ``magnetic disturbance start``
opens an interval, ``magnetic disturbance end`` closes the earliest open one of the same kind;
``kind=<name>`` anywhere in the text names the kind. An unclosed interval lasts to the end.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from estimators.attitude.filter import heading_tilt_gain
from estimators.frames import device_heading_deg, wrap_deg
from navscope.pipeline import Block

_EVENT = re.compile(r"magnetic disturbance (start|end)", re.IGNORECASE)
_KIND = re.compile(r"kind\s*=\s*([A-Za-z_]+)")


@dataclass
class AttitudeMetricsSettings:
    enabled: bool = field(default=True, metadata={"doc": "score the heading sources vs truth"})
    alignment_s: float = field(default=10.0, metadata={
        "doc": "scoring starts this long after the recording start (s)"})


def disturbance_intervals(events, end_ns: int) -> list[tuple[int, int, str]]:
    """``[(start_ns, end_ns, kind), ...]`` from ``/truth/events`` messages (module doc)."""
    open_by_kind: dict[str, list[int]] = {}
    out = []
    for e in sorted(events, key=lambda x: x.stamp_ns):
        m = _EVENT.search(e.text)
        if not m:
            continue
        k = _KIND.search(e.text)
        kind = k.group(1).lower() if k else "unknown"
        if m.group(1).lower() == "start":
            open_by_kind.setdefault(kind, []).append(int(e.stamp_ns))
        elif open_by_kind.get(kind):
            out.append((open_by_kind[kind].pop(0), int(e.stamp_ns), kind))
    for kind, starts in open_by_kind.items():
        out.extend((s, int(end_ns), kind) for s in starts)
    return sorted(out)


def truth_heading_on(t_truth_ns, heading_truth_deg, t_ns):
    """Truth heading interpolated (unwrapped) onto ``t_ns``; NaN outside the truth span."""
    ok = np.isfinite(heading_truth_deg)
    tt, hh = t_truth_ns[ok], np.degrees(np.unwrap(np.radians(heading_truth_deg[ok])))
    out = np.interp(t_ns, tt, hh, left=np.nan, right=np.nan)
    return wrap_deg(out)


def _stats(err) -> tuple[float, float, float, float]:
    e = err[np.isfinite(err)]
    if not e.size:
        return (float("nan"),) * 4
    a = np.abs(e)
    return (float(np.sqrt(np.mean(e * e))), float(np.mean(e)), float(np.percentile(a, 99)),
            float(a.max()))


def easr_dead_reckoning(t_ns, quat_wxyz, easr_heading_deg, vel_ned_mps, pos_ne_m):
    """(final error raw m, final error EASR m) of the Fig. 4.28 demonstration (module doc), from
    the first sample where both headings exist; NaN when there is no walking."""
    from estimators.frames import quat_to_euler_zyx

    ok = np.isfinite(quat_wxyz).all(axis=1) & np.isfinite(easr_heading_deg)
    if ok.sum() < 10:
        return float("nan"), float("nan")
    k0 = int(np.flatnonzero(ok)[0])
    sl = slice(k0, None)
    raw = np.degrees(quat_to_euler_zyx(np.where(np.isfinite(quat_wxyz[sl]), quat_wxyz[sl],
                                                 np.array([1.0, 0.0, 0.0, 0.0])))[2])
    vel = vel_ned_mps[sl]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    t_s = (t_ns[sl] - t_ns[k0]) / 1e9
    ds = speed * np.diff(t_s, prepend=0.0)
    walk_dir = np.arctan2(vel[:, 1], vel[:, 0])
    walking = (speed > 0.3) & np.isfinite(easr_heading_deg[sl])
    if not walking.any():
        return float("nan"), float("nan")
    true_ne = pos_ne_m[sl] - pos_ne_m[k0]
    finals = []
    for h in (raw, easr_heading_deg[sl]):
        psi = np.radians(np.nan_to_num(h))
        off = np.angle(np.mean(np.exp(1j * (walk_dir[walking] - psi[walking]))))
        north = np.cumsum(ds * np.cos(psi + off))
        east = np.cumsum(ds * np.sin(psi + off))
        finals.append(float(np.hypot(north[-1] - true_ne[-1, 0], east[-1] - true_ne[-1, 1])))
    return finals[0], finals[1]


def score(att: dict, truth_cols: dict, truth_events, start_ns: int, alignment_s: float) -> dict:
    """All heading metrics as ``{name: value}`` (names without the ``/metrics/heading/``)."""
    t_ns = att["t_ns"]
    q = truth_cols["quat_wxyz_frd2ned"]
    has_q = np.isfinite(q).all(axis=1)
    out: dict[str, float] = {}
    if not has_q.any():
        return out
    t_truth = truth_cols["stamp_ns"][has_q]
    h_truth = device_heading_deg(q[has_q], att["easr_threshold_deg"])
    truth = truth_heading_on(t_truth, h_truth, t_ns)
    scored = (t_ns >= start_ns + int(alignment_s * 1e9)) & np.isfinite(truth)
    errors = {}
    for name, h in att["sources"].items():
        err = wrap_deg(h - truth)
        err[~scored] = np.nan
        errors[name] = err
        rmse, mean, p99, mx = _stats(err)
        out[f"{name}_rmse_deg"] = rmse
        out[f"{name}_mean_deg"] = mean
        out[f"{name}_p99_deg"] = p99
        out[f"{name}_max_deg"] = mx
    late = np.flatnonzero(t_truth >= start_ns + int(alignment_s * 1e9))[::10]
    if late.size:
        gain = heading_tilt_gain(q[has_q][late], att["easr_threshold_deg"])
        out["truth_tilt_gain_p95"] = float(np.percentile(gain, 95))
        out["truth_tilt_gain_above_5_fraction"] = float(np.mean(gain > 5.0))
    if "gyro" in errors:
        e = errors["gyro"]
        ok = np.isfinite(e)
        if ok.sum() > 10:
            tm = (t_ns[ok] - t_ns[ok][0]) / 60e9
            unwrapped = np.degrees(np.unwrap(np.radians(e[ok])))
            slope = np.polyfit(tm, unwrapped, 1)[0]
            out["gyro_drift_deg_per_min"] = float(abs(slope))
    if ("vel_ned_mps" in truth_cols and "pos_enu_m" in truth_cols
            and att.get("quat_wxyz_frd2ned") is not None and "filter" in att["sources"]):
        t_all = truth_cols["stamp_ns"]
        vel = np.column_stack([np.interp(t_ns, t_all, truth_cols["vel_ned_mps"][:, i])
                               for i in range(3)])
        pos = truth_cols["pos_enu_m"]
        pos_ne = np.column_stack([np.interp(t_ns, t_all, pos[:, 1]),
                                  np.interp(t_ns, t_all, pos[:, 0])])
        raw_m, easr_m = easr_dead_reckoning(t_ns, np.asarray(att["quat_wxyz_frd2ned"], float),
                                            att["sources"]["filter"], vel, pos_ne)
        if np.isfinite(raw_m) and np.isfinite(easr_m):
            out["easr_dr_final_error_raw_m"] = raw_m
            out["easr_dr_final_error_easr_m"] = easr_m
            out["easr_dr_error_ratio"] = raw_m / max(easr_m, 1e-9)
    sigma = att["heading_sigma_deg"]
    ok = scored & np.isfinite(errors["filter"]) & (sigma > 0)
    if ok.any():
        out["filter_normalised_error_rms"] = float(np.sqrt(np.mean(
            (errors["filter"][ok] / sigma[ok]) ** 2)))
    intervals = disturbance_intervals(truth_events or [], int(t_ns[-1]))
    detectable = np.zeros(len(t_ns), bool)
    rotation = np.zeros(len(t_ns), bool)
    for a, b, kind in intervals:
        sel = (t_ns >= a) & (t_ns <= b)
        if kind == "rotation":
            rotation |= sel
        else:  # magnitude, dashboard, unnamed: change the field magnitude or dip
            detectable |= sel
    flags = np.asarray(att["interference"], bool)
    clean = scored & ~detectable & ~rotation
    if intervals and clean.any():
        out["interference_false_alarm_rate"] = float(flags[clean].mean())
    for label, mask in (("disturbed", detectable & scored), ("rotation", rotation & scored)):
        if not mask.any():
            continue
        if label == "disturbed":
            out["interference_recall"] = float(flags[mask].mean())
        else:
            out["interference_rotation_detected_fraction"] = float(flags[mask].mean())
        for name in ("mag", "filter"):
            if name in errors:
                rmse, _, _, mx = _stats(errors[name][mask])
                out[f"{name}_rmse_{label}_deg"] = rmse
                if name == "filter":
                    out[f"filter_max_{label}_deg"] = mx
    return out


class AttitudeMetricsStage:
    """Heading metrics against truth under ``/metrics/heading/`` (one static value each)."""

    name = "attitude_metrics"
    after = ("attitude",)  # stages whose products it reads
    Settings = AttitudeMetricsSettings

    def __init__(self, settings: AttitudeMetricsSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return block.has("/truth/state") and "attitude" in block.products

    def process(self, block: Block, sink) -> None:
        metrics = score(block.products["attitude"], block.columns["/truth/state"],
                        block.messages.get("/truth/events"), block.start_ns,
                        self.settings.alignment_s)
        block.products["attitude_metrics"] = metrics
        for name, value in sorted(metrics.items()):
            if np.isfinite(value):
                sink.metric(f"/metrics/heading/{name}", value)

    def finish(self, sink) -> None:
        pass
