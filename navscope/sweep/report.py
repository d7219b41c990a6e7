"""Gather sweep rows into ``results.parquet`` / ``results.csv``, a summary ``summary.rrd`` and
``report.md`` (docs/sweeps.md).

The table has one row per point, in point order, with deterministic columns only (no timings):
identity (``point``, ``point_id``, ``case``, ``kind``, ``target``, ``seed``, ``duration_s``), the
grid coordinates (``sim.*``, ``set.*``, ``arg.*``), ``status``/``error``/``attempts``, ``run``
(the point's ``.rrd`` relative to the output directory), ``checks_passed``/``checks_failed``, one
``check:<name>`` column per check and one column per ``/metrics/**`` entity.

Statistics are per *configuration* (case and grid coordinates; the seeds are the samples): mean,
95th percentile and the worst seed. A target ``metric <= value`` is judged on the 95th
percentile over seeds, ``metric >= value`` on the 5th; the worst seed is the largest value (the
smallest for a lower bound, the largest when there is no target).
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from navscope.sweep.spec import Spec, Target
from navscope.sweep.storage import Store

ID_COLUMNS = ("point", "point_id", "case", "kind", "target", "seed", "duration_s")
STATUS_COLUMNS = ("status", "error", "attempts", "run", "checks_passed", "checks_failed")
NOT_IN_TABLE = ("elapsed_s", "check_details")


def columns_of(rows: list[dict]) -> list[str]:
    keys = {k for r in rows for k in r if k not in NOT_IN_TABLE}
    params = sorted(k for k in keys if k.startswith(("sim.", "set.", "arg.")))
    checks = sorted(k for k in keys if k.startswith("check:"))
    metrics = sorted(k for k in keys if k.startswith("/metrics/"))
    rest = sorted(keys - set(ID_COLUMNS) - set(STATUS_COLUMNS) - set(params) - set(checks)
                  - set(metrics))
    return [*ID_COLUMNS, *params, *STATUS_COLUMNS, *rest, *checks, *metrics]


def _column(values: list):
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present) and present:
        return pa.array(values, pa.bool_())
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and present:
        return pa.array(values, pa.int64())
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present) and present:
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    if all(isinstance(v, str) for v in present):
        return pa.array(values, pa.string())
    return pa.array([None if v is None else json.dumps(v, sort_keys=True) for v in values],
                    pa.string())


def table_of(rows: list[dict]):
    """The results as a ``pyarrow.Table`` (one row per point, deterministic columns)."""
    import pyarrow as pa

    cols = columns_of(rows)
    return pa.table({c: _column([r.get(c) for r in rows]) for c in cols})


@dataclass
class Stat:
    configuration: str
    metric: str
    n: int
    mean: float
    p95: float  # the percentile in the bad direction (p5 for a lower-bound target)
    worst: float
    worst_seed: object
    worst_run: str | None
    target: Target | None = None

    @property
    def verdict(self) -> str:
        if self.target is None:
            return ""
        if self.n == 0:
            return "MISSING"
        return "PASS" if self.target.met(self.p95) else "FAIL"


def _label(row: dict) -> str:
    params = ", ".join(f"{k}={row[k]}" for k in sorted(row)
                       if k.startswith(("sim.", "set.", "arg.")))
    return row["case"] + (f" [{params}]" if params else "")


def statistics(rows: list[dict], targets: list[Target]) -> list[Stat]:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(_label(r), []).append(r)
    out = []
    for label, members in groups.items():
        case = members[0]["case"]
        metrics = sorted({k for r in members for k in r if k.startswith("/metrics/")})
        judged: dict[str, list[Target]] = {}
        for t in targets:
            if t.case in (None, case) and all((t.op, t.value) != (u.op, u.value)
                                              for u in judged.get(t.metric, [])):
                judged.setdefault(t.metric, []).append(t)
        for metric in sorted(set(metrics) | set(judged)):
            for target in judged.get(metric, [None]):
                out.append(_stat(label, metric, members, target))
    return out


def _stat(label: str, metric: str, members: list[dict], target: Target | None) -> Stat:
    upper = target is None or target.upper
    samples = [(r[metric], r) for r in members
               if isinstance(r.get(metric), int | float) and math.isfinite(r[metric])]
    if not samples:
        return Stat(label, metric, 0, math.nan, math.nan, math.nan, None, None, target)
    v = np.array([s[0] for s in samples], float)
    k = int(np.argmax(v)) if upper else int(np.argmin(v))
    return Stat(label, metric, len(v), float(v.mean()), float(np.percentile(v, 95 if upper else 5)),
                float(v[k]), samples[k][1]["seed"], samples[k][1].get("run"), target)


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def markdown(spec: Spec, rows: list[dict], stats: list[Stat], location: str,
             run_info: dict) -> str:
    ok = sum(r["status"] == "ok" for r in rows)
    failed = [r for r in rows if r["status"] != "ok"]
    lines = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [f"- spec: `{spec.path}`", f"- output: `{location}`",
              f"- points: {len(rows)} ({ok} ok, {len(failed)} failed); computed in this run: "
              f"{run_info.get('computed', '?')}, wall time {run_info.get('elapsed_s', 0):.1f} s "
              f"on {run_info.get('backend', '?')}", ""]
    targeted = [s for s in stats if s.target is not None]
    if targeted:
        lines += ["## Targets", "",
                  "Judged on the 95th percentile over seeds (the 5th for a lower bound).", "",
                  "| configuration | metric | n | mean | p95 | worst | worst seed | target | "
                  "verdict |", "|---|---|---|---|---|---|---|---|---|"]
        for s in targeted:
            lines.append(f"| {s.configuration} | `{s.metric}` | {s.n} | {_fmt(s.mean)} | "
                         f"{_fmt(s.p95)} | {_fmt(s.worst)} | {_fmt(s.worst_seed)} | "
                         f"{s.target.op} {s.target.value:g} ({s.target.source}) | "
                         f"{s.verdict} |")
        n_pass = sum(s.verdict == "PASS" for s in targeted)
        n_miss = sum(s.verdict == "MISSING" for s in targeted)
        lines += ["", f"{n_pass} of {len(targeted)} targets met, "
                      f"{len(targeted) - n_pass - n_miss} failed, {n_miss} metrics missing.", ""]
    if failed:
        lines += ["## Failed points", "", "| point | case | seed | attempts | error |",
                  "|---|---|---|---|---|"]
        for r in failed:
            lines.append(f"| {r['point']} | {_label(r)} | {_fmt(r['seed'])} | {r['attempts']} | "
                         f"{(r.get('error') or '').replace('|', '/')} |")
        lines.append("")
    check_names = sorted({k for r in rows for k in r if k.startswith("check:")})
    if check_names:
        lines += ["## Checks", "", "Pass rate over the points of each configuration; the first "
                  "reason of a failure is quoted.", "",
                  "| configuration | check | passed | first failure |", "|---|---|---|---|"]
        groups: dict[str, list[dict]] = {}
        for r in rows:
            if r["status"] == "ok":
                groups.setdefault(_label(r), []).append(r)
        for label, members in groups.items():
            for c in check_names:
                have = [r for r in members if c in r]
                if not have:
                    continue
                bad = [r for r in have if not r[c]]
                reason = ""
                if bad:
                    detail = (bad[0].get("check_details") or {}).get(c[len("check:"):], "")
                    reason = f"seed {_fmt(bad[0]['seed'])}: {detail}".replace("|", "/")
                lines.append(f"| {label} | {c[len('check:'):]} | "
                             f"{len(have) - len(bad)}/{len(have)} | {reason} |")
        lines.append("")
    lines += ["## Metrics", "", "| configuration | metric | n | mean | p95 | worst | worst seed |",
              "|---|---|---|---|---|---|---|"]
    for s in stats:
        if s.target is None:
            lines.append(f"| {s.configuration} | `{s.metric}` | {s.n} | {_fmt(s.mean)} | "
                         f"{_fmt(s.p95)} | {_fmt(s.worst)} | {_fmt(s.worst_seed)} |")
    return "\n".join(lines) + "\n"


def summary_rrd(rows: list[dict], stats: list[Stat], path: str, name: str, location: str) -> None:
    """Metric distributions as Scalars over the ``point`` sequence timeline
    (``/sweep/metrics/<group>/<name>``), one TextLog line per point (``/sweep/points``) and the
    worst case of every configuration and metric as ``/sweep/worst/<group>/<name>``, linking to
    its run."""
    import rerun as rr

    from navscope import APP_ID

    rec = rr.RecordingStream(APP_ID, recording_id=f"navscope-sweep-{name}")
    rec.set_log_time_enabled(False)
    rec.save(path)
    index = np.arange(len(rows))
    metrics = sorted({k for r in rows for k in r if k.startswith("/metrics/")})
    for m in metrics:
        v = np.array([r[m] if isinstance(r.get(m), int | float) else np.nan for r in rows], float)
        keep = np.isfinite(v)
        if keep.any():
            rec.send_columns(f"/sweep/metrics/{m[len('/metrics/'):]}",
                             indexes=[rr.TimeColumn("point", sequence=index[keep])],
                             columns=rr.Scalars.columns(scalars=v[keep]))
    texts = [f"point {r['point']} {_label(r)} seed {_fmt(r['seed'])}: {r['status']}"
             + (f" ({r['error']})" if r.get("error") else "")
             + (f" run {location}/{r['run']}" if r.get("run") else "") for r in rows]
    rec.send_columns("/sweep/points", indexes=[rr.TimeColumn("point", sequence=index)],
                     columns=rr.TextLog.columns(
                         text=texts, level=["INFO" if r["status"] == "ok" else "ERROR"
                                            for r in rows]))
    by_run = {r.get("run"): r["point"] for r in rows}
    worst: dict[str, list[tuple[int, str, str]]] = {}
    for s in stats:
        if s.n == 0:
            continue
        level = "WARN" if s.verdict == "FAIL" else "INFO"
        text = (f"worst {s.metric} = {s.worst:.6g} in {s.configuration}, seed "
                f"{_fmt(s.worst_seed)}" + (f" (target {s.target.op} {s.target.value:g}: "
                                           f"p95 {s.p95:.4g} {s.verdict})" if s.target else "")
                + f" run {location}/{s.worst_run}")
        worst.setdefault(s.metric, []).append((by_run.get(s.worst_run, 0), text, level))
    for metric, items in sorted(worst.items()):
        items.sort(key=lambda x: x[0])
        rec.send_columns(f"/sweep/worst/{metric[len('/metrics/'):]}",
                         indexes=[rr.TimeColumn("point", sequence=[i[0] for i in items])],
                         columns=rr.TextLog.columns(text=[i[1] for i in items],
                                                    level=[i[2] for i in items]))
    rec.flush()
    rec.disconnect()


def write_outputs(spec: Spec, rows: list[dict], location: str, run_info: dict) -> dict:
    """Write the table (Parquet, CSV), ``summary.rrd`` and ``report.md`` into the store;
    returns ``{"stats": [...], "paths": {...}}``."""
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    store = Store(location)
    table = table_of(rows)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    store.write_atomic("results.parquet", buf.getvalue())
    buf = io.BytesIO()
    pcsv.write_csv(table, buf)
    store.write_atomic("results.csv", buf.getvalue())
    stats = statistics(rows, spec.targets)
    with tempfile.TemporaryDirectory(prefix="navscope-sweep-") as tmp:
        local = os.path.join(tmp, "summary.rrd")
        summary_rrd(rows, stats, local, spec.name, location)
        store.put_file(local, "summary.rrd")
    report = markdown(spec, rows, stats, location, run_info)
    store.write_atomic("report.md", report.encode())
    return {"stats": stats, "report": report,
            "paths": {k: f"{location}/{k}" for k in
                      ("results.parquet", "results.csv", "summary.rrd", "report.md")}}
