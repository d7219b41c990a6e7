"""Hybrid stage in replay on a simulated 300 s ``indoor-walk`` (AGPS ``/gps``), read back from the
.rrd: error bounds over the whole walk including both outages, filter consistency (NEES) with the
Gauss–Markov fix-error states, rejection scoring, side-by-side GPS-only / PNS-only figures, mode
events, and the acceptance checks file evaluating against the metric names the stage emits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from navscope.checks import Evaluator, RrdData, load_checks
from navscope.cli import main
from navscope.stages.hybrid import _path_distance_tail

FAST = ["--set", "spp.enabled=false", "--set", "receiver.enabled=false",
        "--set", "attitude.peers=false", "--set", "attitude.single_gyro=false",
        "--set", "baro.enabled=false", "--set", "aiding.enabled=false"]
CHECKS = Path(__file__).resolve().parents[1] / "datasets/sweeps/checks/hybrid_indoor_walk.toml"


@pytest.fixture(scope="module")
def mcap(tmp_path_factory):
    d = tmp_path_factory.mktemp("hybrid")
    path = d / "indoor.mcap"
    assert main(["simulate", "indoor-walk", "-o", str(path), "--duration", "300",
                 "--seed", "1"]) == 0
    return path


@pytest.fixture(scope="module")
def indoor(mcap):
    rrd = mcap.with_name("h.rrd")
    assert main(["replay", str(mcap), "--save", str(rrd), *FAST]) == 0
    return RrdData(rrd)


def _m(data, name):
    return float(data.series(f"/metrics/hybrid/{name}").values[-1])


def test_hybrid_error_bounds_consistency_and_rejections(indoor):
    assert _m(indoor, "covered_fraction") == 1.0
    assert _m(indoor, "p95_2d_m") <= 8.0
    assert _m(indoor, "max_2d_m") <= 12.0
    assert _m(indoor, "path_max_m") <= _m(indoor, "max_2d_m") + 1e-9  # path ≤ synchronous
    assert _m(indoor, "nees_in_bounds_fraction") >= 0.9
    assert _m(indoor, "gps_max_2d_m") > 15.0  # the stream has outliers to reject
    assert _m(indoor, "outliers") >= 5
    assert _m(indoor, "outlier_rejection_recall") >= 0.9
    assert _m(indoor, "good_fix_rejection_rate") <= 0.2
    # the hybrid beats the raw fixes and the PNS alone on the same run
    assert _m(indoor, "p95_2d_m") < _m(indoor, "gps_p95_2d_m")
    # the two-filter smoother beats the forward (real-time) filter overall (not at every
    # instant: where both runs lean the same way it cannot), its σ still consistent
    assert _m(indoor, "p95_2d_m") < _m(indoor, "forward_p95_2d_m")
    assert _m(indoor, "forward_p95_2d_m") <= 8.0 and _m(indoor, "forward_max_2d_m") <= 12.0
    assert _m(indoor, "smoothed_nees_in_bounds_fraction") >= 0.9
    assert len(indoor.series("/world/hybrid_forward").t_ns) > 2500
    assert _m(indoor, "max_2d_m") < _m(indoor, "pns_max_2d_m") + 2.0


def test_hybrid_series_and_events(indoor):
    mode = indoor.series("/hybrid/mode").values.ravel()
    assert set(mode.tolist()) >= {1.0, 2.0}
    acc = indoor.series("/hybrid/fix_accepted").values.ravel()
    assert 0 < acc.mean() < 1
    assert len(indoor.series("/map/gps_rejected").t_ns) == int((acc == 0).sum())
    assert len(indoor.series("/world/hybrid").t_ns) > 2500  # 10 Hz over the whole walk
    levels = indoor.text_levels("/events")
    assert "WARN" in levels


def test_acceptance_checks_name_emitted_metrics(indoor):
    """Every check of the hybrid checks file evaluates (a missing metric raises CheckError) and
    agrees with the metric value read directly."""
    ev = Evaluator(indoor)
    checks = load_checks(CHECKS)
    assert len(checks) == 5
    for c in checks:
        name = c["expr"].split('"')[1].removeprefix("/metrics/hybrid/")
        op, limit = c["expr"].split('"')[2].split()
        value = _m(indoor, name)
        assert bool(ev.eval(c["expr"])) == (value <= float(limit) if op == "<=" else
                                            value >= float(limit)), c["name"]


def test_unknown_error_model_is_one_line_error(mcap, capsys):
    rc = main(["replay", str(mcap), "--headless", *FAST, "--set",
               "hybrid.gps_error_model=coloured"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "gps_error_model" in err and "Traceback" not in err


@pytest.mark.parametrize("spread_m", [2.0, 0.05])
def test_path_distance_tail_keeps_the_exact_percentile_and_maximum(spread_m):
    """The pruned nearest-reference distances have the exact p95 and maximum of a full k-d tree
    query, on a route walked three times (the nearest point is often on another lap); with a
    small spread the first level is too high and is lowered (a second round of queries)."""
    rng = np.random.default_rng(4)
    t_ns = np.arange(30000) * 10_000_000  # 100 Hz, 300 s
    s = np.arange(30000) * 0.014
    lap = np.mod(s, 140.0)
    ref = np.column_stack([20 * np.cos(lap / 20), 20 * np.sin(lap / 20) + 0.5 * (s // 140)])
    xy = ref + spread_m * rng.standard_normal(ref.shape) * (1 + 3 * (rng.random(30000) < 0.02))[
        :, None]
    d = _path_distance_tail(ref, t_ns, xy, t_ns, 95.0)
    exact = cKDTree(ref).query(xy)[0]
    assert np.percentile(d, 95) == np.percentile(exact, 95)
    assert d.max() == exact.max()
    assert np.all((d == 0) | (d == exact))
