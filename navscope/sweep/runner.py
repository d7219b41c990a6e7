"""One sweep point, and the driver that runs every point of a spec on a backend.

A point is a pure function of its spec row (:class:`navscope.sweep.spec.Point`): simulate (a
scenario, seeded) into the point's directory ``points/<point_id>/`` → replay headless to
``run.rrd`` → checks → every ``/metrics/**`` static value read back from the ``.rrd`` → one result
row, written atomically to ``results/<point_id>.json``. A function point calls its
``module:callable`` and logs the returned metrics to the same kind of ``.rrd`` so the checks read
them the same way.

Crash safety: before an attempt the worker writes ``points/<id>/attempt-<k>``; an exception is
retried in the same worker up to ``retries`` more times, then reported as a failed row with its
error. A worker that dies leaves a marker and no result: the driver runs the point again in its
next round (Dask reschedules it by itself), and the marker count caps the attempts — so a point is
never lost (it ends as a row, ``ok`` or ``failed``) and never duplicated (one result file per
point id). A re-run skips points with an ``ok`` result and retries the failed ones.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navscope.sweep.spec import Point, overrides_of, resolve_function
from navscope.sweep.storage import Store, fetch

RESULTS = "results"
POINTS = "points"


def result_rel(point: Point) -> str:
    return f"{RESULTS}/{point.point_id}.json"


def point_rel(point: Point) -> str:
    return f"{POINTS}/{point.point_id}"


def attempts_of(store: Store, point: Point) -> int:
    return sum(1 for n in store.listdir(point_rel(point)) if n.startswith("attempt-"))


def _last_error(store: Store, point: Point) -> str:
    errors = sorted((n for n in store.listdir(point_rel(point)) if n.startswith("error-")),
                    key=lambda n: int(n.split("-")[1].split(".")[0]))
    if not errors:
        return ""
    return store.read_bytes(f"{point_rel(point)}/{errors[-1]}").decode(errors="replace")


def _base_row(point: Point) -> dict:
    row = {"point": point.index, "point_id": point.point_id, "case": point.case,
           "kind": point.kind, "target": point.target, "seed": point.seed,
           "duration_s": point.duration_s}
    row.update(point.parameters())
    return row


def _write(store: Store, point: Point, row: dict) -> dict:
    store.write_atomic(result_rel(point), json.dumps(row, sort_keys=True, default=str).encode())
    return row


def failed_row(point: Point, attempts: int, error: str) -> dict:
    row = _base_row(point)
    row.update({"status": "failed", "error": error or "worker died during the point",
                "attempts": attempts, "run": None, "checks_passed": 0, "checks_failed": 0,
                "elapsed_s": None})
    return row


def run_point(point: Point, location: str) -> dict:
    """Run one point (idempotent): return its result row, computing it unless already stored."""
    store = Store(location)
    if store.exists(result_rel(point)):
        row = json.loads(store.read_bytes(result_rel(point)))
        if row.get("status") == "ok":
            if row.get("checks_hash") != point.checks_hash():
                row = _rejudge(store, point, row)
            return row
    max_attempts = 1 + point.retries
    attempts = attempts_of(store, point)
    while attempts < max_attempts:
        attempts += 1
        store.write_atomic(f"{point_rel(point)}/attempt-{attempts}", b"")
        t0 = time.monotonic()
        try:
            row = execute(point, store)
        except Exception as exc:  # noqa: BLE001 - any failure of a point is reported, not raised
            message = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
            store.write_atomic(f"{point_rel(point)}/error-{attempts}.txt",
                               (message + "\n" + traceback.format_exc()).encode())
            continue
        row["attempts"] = attempts
        row["elapsed_s"] = time.monotonic() - t0
        return _write(store, point, row)
    return _write(store, point, failed_row(point, attempts,
                                           _last_error(store, point).splitlines()[0]
                                           if _last_error(store, point) else ""))


def execute(point: Point, store: Store) -> dict:
    """The work of one attempt: the run, its checks and metrics, as a row (status ``ok``)."""
    from navscope.checks import RrdData, run_checks

    rel = point_rel(point)
    work, tmp = store.work_dir(rel)
    try:
        rrd_local = os.path.join(work, "run.tmp.rrd")
        if point.kind == "function":
            _run_function(point, rrd_local)
        else:
            _run_replay(point, work, store, rrd_local)
        data = RrdData(rrd_local)
        results = run_checks(data, point.checks) if point.checks else []
        metrics = read_metrics(data)
        del data
        final = os.path.join(work, "run.rrd")
        os.replace(rrd_local, final)
        if not store.local:
            store.put_file(final, f"{rel}/run.rrd")
    finally:
        if tmp is not None:
            tmp.cleanup()
    row = _base_row(point)
    row.update({"status": "ok", "error": None, "run": f"{rel}/run.rrd"})
    row.update(metrics)
    return _with_checks(row, point, results)


def _with_checks(row: dict, point: Point, results) -> dict:
    """``row`` with the check columns of ``results`` (replacing any earlier ones)."""
    row = {k: v for k, v in row.items() if not k.startswith("check:")}
    row.update({"checks_passed": sum(r.passed for r in results),
                "checks_failed": sum(not r.passed for r in results),
                "check_details": {r.name: r.detail for r in results},
                "checks_hash": point.checks_hash()})
    for r in results:
        row[f"check:{r.name}"] = bool(r.passed)
    return row


def _rejudge(store: Store, point: Point, row: dict) -> dict:
    """Evaluate the point's current checks on its stored run (the checks changed since)."""
    from navscope.checks import RrdData, run_checks

    work, tmp = store.work_dir(point_rel(point))
    try:
        local = os.path.join(work, "run.rrd")
        if not store.local:
            store.get_file(row["run"], local)
        data = RrdData(local)
        results = run_checks(data, point.checks) if point.checks else []
        del data
    finally:
        if tmp is not None:
            tmp.cleanup()
    return _write(store, point, _with_checks(row, point, results))


def _run_replay(point: Point, work: str, store: Store, rrd_path: str) -> None:
    from navscope import blueprints
    from navscope.commands.replay import replay
    from navscope.sink import RerunSink
    from navscope.source import Drop

    if point.kind == "scenario":
        from navscope.scenarios import Scenario

        source = os.path.join(work, "sim.mcap")
        Scenario(point.target, point.seed, point.duration_s, overrides_of(point.sim)).write(
            source, overwrite=True)
    else:
        source = fetch(point.target, work)
    sink = RerunSink(recording_id=f"navscope-sweep-{point.point_id}")
    sink.save(rrd_path, blueprints.get("overview"))
    try:
        replay(source, sink, [Drop.parse(d) for d in point.drop], overrides_of(point.settings))
    finally:
        sink.close()
    if point.kind == "scenario":
        if point.keep_recording and not store.local:
            store.put_file(source, f"{point_rel(point)}/sim.mcap")
        elif not point.keep_recording:
            os.remove(source)


def _run_function(point: Point, rrd_path: str) -> None:
    from navscope import blueprints
    from navscope.sink import RerunSink

    fn = resolve_function(point.target)
    kwargs = dict(point.args)
    if point.seed is not None:
        kwargs["seed"] = point.seed
    out = fn(**kwargs)
    if not isinstance(out, dict):
        raise TypeError(f"{point.target} returned {type(out).__name__}, expected a dict of "
                        "metrics")
    sink = RerunSink(recording_id=f"navscope-sweep-{point.point_id}")
    sink.save(rrd_path, blueprints.get("overview"))
    try:  # one line on the time timeline (the epoch) says what ran; checks need that timeline
        sink.text("/sweep/function", [0], [f"{point.target}({json.dumps(kwargs, sort_keys=True)})"],
                  ["INFO"])
        for name, value in sorted(out.items()):
            path = name if name.startswith("/metrics/") else f"/metrics/{name.lstrip('/')}"
            sink.metric(path, float(value))
    finally:
        sink.close()


def read_metrics(data) -> dict[str, float]:
    """Every static ``/metrics/**`` value of an ``.rrd`` (``RrdData``), by entity path."""
    from navscope.checks import CheckError

    out = {}
    for entity in data.entities:
        if not entity.startswith("/metrics/"):
            continue
        try:
            series = data.series(entity)
        except CheckError:
            continue
        values = np.asarray(series.values, float).ravel()
        if values.size:
            value = float(values[-1])
            out[entity] = value if np.isfinite(value) else None
    return out


def _seed_major(points: list[Point]) -> list[Point]:
    """Run order: the first seed of every configuration, then the second... so that an
    interrupted sweep has as many seeds done for every configuration (``--seeds K`` then reports
    on them without recomputing: point ids do not depend on the number of seeds)."""
    rank: dict[str, int] = {}
    keyed = []
    for p in points:
        label = p.label()
        keyed.append((rank.get(label, 0), p.index, p))
        rank[label] = rank.get(label, 0) + 1
    return [p for _, _, p in sorted(keyed, key=lambda k: (k[0], k[1]))]


@dataclass
class SweepRun:
    rows: list[dict]  # one per point, in point order
    computed: int  # points computed in this run (the others were already finished)
    elapsed_s: float


def run_sweep(points: list[Point], location: str, backend, on_row: Callable | None = None
              ) -> SweepRun:
    """Run every unfinished point on ``backend`` until each has a result row."""
    t0 = time.monotonic()
    store = Store(location)
    store.makedirs(RESULTS)
    todo = []
    for p in points:
        if store.exists(result_rel(p)):
            row = json.loads(store.read_bytes(result_rel(p)))
            if row.get("status") == "ok":
                if row.get("checks_hash") != p.checks_hash():
                    _rejudge(store, p, row)
                continue
            for name in store.listdir(point_rel(p)):  # a re-run retries failed points afresh
                if name.startswith(("attempt-", "error-")):
                    store.remove(f"{point_rel(p)}/{name}")
            store.remove(result_rel(p))
        todo.append(p)
    computed = len(todo)
    todo = _seed_major(todo)
    stalled = 0
    while todo:
        before = sum(attempts_of(store, p) for p in todo)
        backend.map(run_point, todo, location, on_row or (lambda row: None))
        remaining = [p for p in todo if not store.exists(result_rel(p))]
        after = sum(attempts_of(store, p) for p in todo)
        progressed = len(remaining) < len(todo) or after > before
        todo = remaining
        stalled = 0 if progressed else stalled + 1
        if todo and stalled >= 2:  # the backend cannot run them at all: report, never drop
            for p in todo:
                _write(store, p, failed_row(p, attempts_of(store, p),
                                            "the backend could not run the point"))
            todo = []
    # a worker killed by a broken pool may leave a half-written temporary; none runs now
    store.remove_temporaries(RESULTS)
    for p in points:
        store.remove_temporaries(point_rel(p))
    rows = [json.loads(store.read_bytes(result_rel(p))) for p in points]
    return SweepRun(rows, computed, time.monotonic() - t0)
