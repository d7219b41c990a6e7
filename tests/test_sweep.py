"""navscope sweep: spec validation, process pool vs Dask, crash safety, report contents."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from navscope import stages
from navscope.errors import UserError
from navscope.sweep import load_spec, sweep
from navscope.sweep.backends import ProcessPoolBackend
from navscope.sweep.spec import targets_from_checks

CHECKS = """
[[check]]
name = "filter heading"
expr = '"/metrics/heading/filter_rmse_deg" <= 30'
[[check]]
name = "gyro drift band"
expr = '0 <= "/metrics/heading/gyro_drift_deg_per_min" <= 100'
[[check]]
name = "missing metric"
expr = '"/metrics/nobody/writes_this" < 1'
"""


# -- point functions (imported by the workers as tests.test_sweep:...) ---------------------------
def crash_once(marker_dir: str, seed: int, crash_seed: int = 1) -> dict:
    """Kills its worker process the first time it runs ``crash_seed`` (a marker file)."""
    marker = Path(marker_dir) / f"crashed-{seed}"
    if seed == crash_seed and not marker.exists():
        marker.write_text("x")
        os._exit(7)
    return {"test/value": float(seed) * 1.5, "test/square": float(seed * seed)}


def always_fails(seed: int) -> dict:
    raise RuntimeError(f"deliberate failure for seed {seed}")


def _write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    (tmp_path / "checks.toml").write_text(CHECKS)
    p = tmp_path / name
    p.write_text(text)
    return p


# The backends are compared on the attitude chain; the other stages (several compile with numba
# at first use in every fresh worker) are switched off to keep the test within its budget.
KEEP = {"sensors", "gps", "truth", "attitude", "attitude_metrics"}
OFF = ", ".join(f'"{c.name}.enabled" = false' for c in stages.ALL if c.name not in KEEP)
SMALL = f"""
name = "small"
seeds = [3, 4]
checks = "checks.toml"

[[case]]
scenario = "static"
duration_s = 20
set = {{ {OFF} }}

[[case]]
scenario = "pocket-walk"
duration_s = 20
set = {{ {OFF} }}
"""


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_process_pool_and_dask_give_identical_tables(tmp_path, dask_client):
    from navscope.sweep.backends import DaskBackend

    spec = load_spec(_write(tmp_path, SMALL))
    assert len(spec.points) == 4
    pool_out, dask_out = str(tmp_path / "pool"), str(tmp_path / "dask")
    pool = sweep(spec, pool_out, ProcessPoolBackend(2))
    dask = sweep(spec, dask_out, DaskBackend(dask_client))
    a = pq.read_table(f"{pool_out}/results.parquet")
    b = pq.read_table(f"{dask_out}/results.parquet")
    assert a.num_rows == 4 and a.equals(b)
    assert (tmp_path / "pool" / "results.csv").read_text() == (
        tmp_path / "dask" / "results.csv").read_text()
    rows = a.to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 4, [r["error"] for r in rows]
    assert [(r["case"], r["seed"]) for r in rows] == [("static", 3), ("static", 4),
                                                      ("pocket-walk", 3), ("pocket-walk", 4)]
    metric = "/metrics/heading/filter_rmse_deg"
    assert metric in a.column_names and all(np.isfinite(r[metric]) for r in rows)
    # every /metrics entity of a run is a column, with the value logged in its .rrd
    from navscope.checks import RrdData

    data = RrdData(tmp_path / "pool" / rows[2]["run"])
    logged = [e for e in data.entities if e.startswith("/metrics/")]
    assert logged and all(e in a.column_names for e in logged)
    assert float(data.series(metric).values[-1]) == rows[2][metric]
    # the missing metric fails its check with a reason; targets are judged and reported
    assert all(r["check:missing metric"] is False for r in rows)
    report = (tmp_path / "pool" / "report.md").read_text()
    assert "entity /metrics/nobody/writes_this not found" in report
    assert "`/metrics/heading/filter_rmse_deg` | 2 |" in report
    assert "MISSING" in report
    stats = {(s.configuration, s.metric, s.target.op if s.target else None): s
             for s in pool["stats"]}
    static = next(s.configuration for s in pool["stats"] if s.configuration.startswith("static"))
    s = stats[(static, metric, "<=")]
    v = [r[metric] for r in rows if r["case"] == "static"]
    assert s.mean == pytest.approx(np.mean(v)) and s.worst == max(v)
    assert s.worst_seed == rows[int(np.argmax(v))]["seed"]
    assert (static, "/metrics/heading/gyro_drift_deg_per_min", ">=") in stats  # two-sided
    # summary .rrd: distributions over the point index, worst cases linked to their run
    import rerun as rr

    store = rr.chunk.RrdReader(str(tmp_path / "pool" / "summary.rrd")).stream().collect()
    entities = {str(c.entity_path) for c in store.schema().component_columns()}
    assert {"/sweep/metrics/heading/filter_rmse_deg", "/sweep/worst/heading/filter_rmse_deg",
            "/sweep/points"} <= entities
    # a re-run computes nothing and leaves the same table
    again = sweep(spec, pool_out, ProcessPoolBackend(2))
    assert again["run"].computed == 0
    assert pq.read_table(f"{pool_out}/results.parquet").equals(a)
    # editing the checks re-judges the stored runs without recomputing them
    (tmp_path / "checks.toml").write_text(CHECKS.replace("/metrics/nobody/writes_this",
                                                         "/metrics/heading/filter_rmse_deg")
                                          .replace("< 1", "< 1e9"))
    rejudged = sweep(load_spec(tmp_path / "spec.toml"), pool_out, ProcessPoolBackend(2))
    assert rejudged["run"].computed == 0
    rows2 = pq.read_table(f"{pool_out}/results.parquet").to_pylist()
    assert all(r["check:missing metric"] is True for r in rows2)
    assert [r[metric] for r in rows2] == [r[metric] for r in rows]
    assert dask["run"].computed == 4


def _crash_spec(tmp_path, extra=""):
    markers = tmp_path / "markers"
    markers.mkdir(exist_ok=True)
    return load_spec(_write(tmp_path, f"""
name = "crash"
seeds = {{start = 0, count = 4}}
[[case]]
function = "tests.test_sweep:crash_once"
args = {{marker_dir = "{markers}"}}
{extra}
""", "crash.toml"))


def _assert_complete(out: Path, spec):
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == len(spec.points) == len({r["point_id"] for r in rows})
    assert sorted(os.listdir(out / "results")) == sorted(f"{p.point_id}.json"
                                                         for p in spec.points)
    return rows


def test_killed_worker_loses_and_duplicates_nothing(tmp_path):
    spec = _crash_spec(tmp_path)
    out = tmp_path / "out"
    result = sweep(spec, str(out), ProcessPoolBackend(2))
    assert (tmp_path / "markers" / "crashed-1").exists()  # the worker really died
    rows = _assert_complete(out, spec)
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert [r["/metrics/test/value"] for r in rows] == [0.0, 1.5, 3.0, 4.5]
    assert rows[1]["attempts"] == 2
    assert result["run"].computed == 4


def test_temporaries_of_a_killed_writer_are_removed(tmp_path):
    """A worker killed between writing a result's temporary and renaming it (a broken pool
    terminates every worker) leaves ``.tmp-`` files; the finished sweep holds none."""
    spec = _crash_spec(tmp_path)
    out = tmp_path / "out"
    point = spec.points[2]
    for rel in ("results", f"points/{point.point_id}"):
        (out / rel).mkdir(parents=True, exist_ok=True)
        (out / rel / f".tmp-0123abcd-{point.point_id}.json").write_text('{"half": ')
    sweep(spec, str(out), ProcessPoolBackend(2))
    rows = _assert_complete(out, spec)
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert not [n for n in os.listdir(out / "points" / point.point_id) if ".tmp-" in n]


def test_killed_dask_worker_loses_and_duplicates_nothing(tmp_path, dask_client):
    from navscope.sweep.backends import DaskBackend

    spec = _crash_spec(tmp_path)
    out = tmp_path / "out"
    sweep(spec, str(out), DaskBackend(dask_client))
    rows = _assert_complete(out, spec)
    assert [r["status"] for r in rows] == ["ok"] * 4
    assert [r["/metrics/test/square"] for r in rows] == [0.0, 1.0, 4.0, 9.0]
    assert rows[1]["attempts"] == 2


def test_failed_points_are_retried_once_then_reported(tmp_path):
    spec = _crash_spec(tmp_path, """
[[case]]
function = "tests.test_sweep:always_fails"
seeds = [5]
""")
    out = tmp_path / "out"
    result = sweep(spec, str(out), ProcessPoolBackend(2))
    rows = _assert_complete(out, spec)
    bad = [r for r in rows if r["status"] != "ok"]
    assert len(bad) == 1 and bad[0]["attempts"] == 2 and bad[0]["seed"] == 5
    assert "deliberate failure for seed 5" in bad[0]["error"]
    assert "## Failed points" in result["report"]
    assert "deliberate failure for seed 5" in result["report"]
    # a re-run keeps the finished points and tries the failed one again
    assert sweep(spec, str(out), ProcessPoolBackend(1))["run"].computed == 1


@pytest.mark.parametrize("body, message", [
    ("seeds = [1]\n", "expected one or more [[case]] tables"),
    ("[[case]]\nscenario = \"nowhere\"\n", "unknown scenario 'nowhere'"),
    ("[[case]]\nscenario = \"static\"\nrecording = \"x.mcap\"\n",
     "exactly one of scenario, recording, function"),
    ("[[case]]\nscenario = \"static\"\nset = { \"attitude.bogus\" = 1 }\n",
     "unknown setting attitude.bogus"),
    ("[[case]]\nscenario = \"static\"\nsim = { \"walk.speed_mean_mps\" = \"fast\" }\n",
     "walk.speed_mean_mps must be float"),
    ("[[case]]\nscenario = \"static\"\nset = { \"nosection.x\" = 1 }\n",
     "unknown settings section 'nosection'"),
    ("[[case]]\nrecording = \"missing.mcap\"\n", "recording not found"),
    ("[[case]]\nfunction = \"navscope.sweep.experiments:nothing\"\n", "no callable 'nothing'"),
    ("[[case]]\nfunction = \"navscope.sweep.experiments:baro_lsq\"\nargs = { wrong = 1 }\n",
     "has no parameter 'wrong'"),
    ("seeds = []\n[[case]]\nscenario = \"static\"\n", "seeds must be"),
    ("[[case]]\nscenario = \"static\"\nchecks = \"nope.toml\"\n", "checks file not found"),
    ("[[case]]\nscenario = \"static\"\nduration_s = -3\n", "duration_s must be a positive"),
    ("[[case]]\nscenario = \"static\"\ndrop = \"gps\"\n", "--drop pattern must be"),
    ("colour = 1\n[[case]]\nscenario = \"static\"\n", "unknown key 'colour'"),
    ("[[case]\n", "malformed sweep spec"),
])
def test_spec_errors_are_one_line(tmp_path, body, message):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(UserError) as err:
        load_spec(path)
    text = str(err.value)
    assert message in text and "\n" not in text and str(path) in text


def test_grid_is_cartesian_and_point_ids_are_stable(tmp_path):
    text = """
seeds = {start = 10, count = 2}
[[case]]
scenario = "static"
sim = { "walk.walker" = "B" }
set = { "attitude.enabled" = [true, false], "attitude_metrics.alignment_s" = [5.0, 10.0] }
"""
    for name in ("a.toml", "b.toml"):
        (tmp_path / name).write_text(text)
    a, b = load_spec(tmp_path / "a.toml"), load_spec(tmp_path / "b.toml")
    assert len(a.points) == 8 and [p.point_id for p in a.points] == [p.point_id
                                                                     for p in b.points]
    assert len({p.point_id for p in a.points}) == 8
    assert [p.seed for p in a.points[:2]] == [10, 11]


def test_targets_come_from_metric_comparisons():
    checks = [{"expr": '"/metrics/a/x" <= 1.5'}, {"expr": '3 <= "/metrics/a/y" <= 8'},
              {"expr": '-2 < "/metrics/a/z"'}, {"expr": 'rms("/heading/x") < 1'}]
    got = {(t.metric, t.op, t.value) for t in targets_from_checks(checks, None, "c")}
    assert got == {("/metrics/a/x", "<=", 1.5), ("/metrics/a/y", ">=", 3.0),
                   ("/metrics/a/y", "<=", 8.0), ("/metrics/a/z", ">", -2.0)}


def test_ready_made_specs_load():
    from navscope import datasets

    for name in ("fig_2_21_acquisition.toml", "fig_4_7_baro_lsq.toml", "acceptance.toml",
                 "hybrid_indoor_walk.toml", "pedestrian.toml"):
        spec = load_spec(datasets.path(f"sweeps/{name}"))
        assert spec.points
    acceptance = load_spec(datasets.path("sweeps/acceptance.toml"))
    from navscope.scenarios import NAMES

    assert {p.target for p in acceptance.points} == set(NAMES)
    assert {p.seed for p in acceptance.points} == set(range(50))
    assert acceptance.targets
    walking = load_spec(datasets.path("sweeps/pedestrian.toml"))  # a subset of the acceptance
    assert {p.case for p in walking.points} < {p.case for p in acceptance.points}
    assert {p.seed for p in walking.points} == set(range(20))


def test_experiments_reproduce_the_thesis_trends():
    from navscope.sweep import experiments

    weak = experiments.acquisition_duration(20, 1, seed=1, trials=300)
    strong = experiments.acquisition_duration(30, 1, seed=1, trials=300)
    assert strong["acquisition/duration_mean_s"] < weak["acquisition/duration_mean_s"]
    assert json.dumps(experiments.acquisition_duration(20, 1, seed=1, trials=300)) == \
        json.dumps(weak)
    exact = experiments.baro_lsq(0.0, seed=2, trials=40)
    biased = experiments.baro_lsq(40.0, seed=2, trials=40)
    # Fig. 4.7: an exact altitude beats GPS only; a 40 m baro error is worse than GPS only
    assert exact["baro_lsq/pseudorange_rms_3d_m"] < exact["baro_lsq/gps_only_rms_3d_m"]
    assert biased["baro_lsq/pseudorange_rms_3d_m"] > biased["baro_lsq/gps_only_rms_3d_m"]
    assert exact["baro_lsq/fixed_height_rms_vertical_m"] == pytest.approx(0.0, abs=1e-3)
    assert exact["baro_lsq/pseudorange_pdop"] < exact["baro_lsq/gps_only_pdop"]


def test_cli_reports_spec_errors_in_one_line(tmp_path, capsys):
    from navscope.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[[case]]\nscenario = "nowhere"\n')
    assert main(["sweep", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("navscope: error:") and "unknown scenario" in err and "\n" not in err
    assert main(["sweep", str(bad), "--workers", "0"]) == 2


def test_cli_runs_a_function_sweep(tmp_path, capsys):
    from navscope.cli import main

    spec = _write(tmp_path, """
name = "cli"
seeds = [1, 2]
[[case]]
function = "navscope.sweep.experiments:acquisition_duration"
args = { cn0_dbhz = 30, coherent_ms = 10, trials = 200 }
[[target]]
metric = "/metrics/acquisition/duration_mean_s"
op = "<="
value = 1.0
""")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "2 points (2 computed, 0 failed)" in text and "targets: 1/1 met" in text
    report = (out / "report.md").read_text()
    assert "| acquisition_duration [arg.cn0_dbhz=30, arg.coherent_ms=10, arg.trials=200] | " \
           "`/metrics/acquisition/duration_mean_s` | 2 |" in report and "PASS" in report


def test_fsspec_store_holds_results_and_runs(tmp_path):
    """A non-local output (an fsspec URL): the point works in a temporary directory and uploads
    its run; the result row and the run are read back through the store."""
    pytest.importorskip("fsspec")
    from navscope.sweep.runner import result_rel, run_point
    from navscope.sweep.storage import Store

    spec = _crash_spec(tmp_path)
    url = f"memory://navscope-test-{os.getpid()}/out"
    row = run_point(spec.points[0], url)  # seed 0 does not crash
    store = Store(url)
    assert json.loads(store.read_bytes(result_rel(spec.points[0]))) == row
    assert row["status"] == "ok" and store.exists(row["run"])
    assert store.read_bytes(row["run"])[:4] == b"RRF2"
    assert run_point(spec.points[0], url) == row  # finished: not recomputed
