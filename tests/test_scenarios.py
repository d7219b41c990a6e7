"""`navscope simulate`: every scenario writes a replayable recording with truth; determinism;
IF consistent with the geometry; the urban-drive visibility of the thesis."""

import numpy as np
import pytest

from estimators.acquisition.search import AcquisitionConfig, acquire
from navscope.checks import RrdData
from navscope.cli import main
from navscope.scenarios import NAMES, Scenario
from recorders.iffile import decode_if
from recorders.mcap_io import Recording


@pytest.mark.parametrize("name", NAMES)
def test_every_scenario_replays_with_truth(name, tmp_path):
    out, rrd = tmp_path / f"{name}.mcap", tmp_path / f"{name}.rrd"
    extra = ["--set", "scenario.if_duration_s=0.02", "--set", "scenario.if_start_s=20"] \
        if name == "acquisition" else []
    assert main(["simulate", name, "-o", str(out), "--duration", "40", *extra]) == 0
    topics = set(Recording(out).topics())
    assert {"/imu", "/imu/mag", "/baro", "/gps/fix", "/gnss/raw", "/gnss/ephemeris", "/gnss/iono",
            "/truth/state", "/truth/events", "/truth/gnss"} <= topics
    assert main(["replay", str(out), "--save", str(rrd)]) == 0
    data = RrdData(rrd)
    assert {"/map/truth", "/world/truth", "/heading/truth"} <= set(data.entities)
    truth = data.series("/heading/truth")
    assert len(truth.values) >= 0.99 * 40 * 100  # every IMU sample (plus wrap markers)


def test_same_seed_same_bytes(tmp_path):
    paths = [tmp_path / f"{i}.mcap" for i in range(3)]
    for path, seed in zip(paths, (7, 7, 8), strict=True):
        assert main(["simulate", "pocket-walk", "-o", str(path), "--duration", "30",
                     "--seed", str(seed)]) == 0
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert paths[0].read_bytes() != paths[2].read_bytes()


def test_if_matches_the_simulated_geometry(tmp_path):
    out = tmp_path / "acq.mcap"
    assert main(["simulate", "acquisition", "-o", str(out), "--duration", "40", "--set",
                 "scenario.if_duration_s=0.02", "--set", "scenario.if_start_s=20"]) == 0
    rows = Recording(out).read_messages(["/gnss/if", "/truth/if"])
    blocks = [x for t, _, x in rows if t == "/gnss/if"]
    truth = next(x for t, _, x in rows if t == "/truth/if")
    samples = np.concatenate([decode_if(b.samples, b.format) for b in blocks])
    strong = truth.prn[truth.cn0_dbhz >= 35]
    results = acquire(samples, blocks[0].sample_rate_hz, [int(p) for p in strong], 0.0,
                      AcquisitionConfig(coherent_ms=1, noncoherent=20))
    doppler_true = dict(zip(truth.prn.tolist(), truth.doppler_sat_hz + truth.doppler_user_hz
                            + truth.doppler_rx_clock_hz, strict=True))
    phase_true = dict(zip(truth.prn.tolist(), truth.code_phase_chips, strict=True))
    assert len(results) >= 2
    for r in results:
        d = r.as_dict()
        assert d["detected"], d
        err = (d["code_phase_chips"] - phase_true[d["prn"]] + 511.5) % 1023 - 511.5
        assert abs(err) <= 0.5
        assert abs(d["doppler_hz"] - doppler_true[d["prn"]]) <= 250  # half a 500 Hz bin


def test_urban_drive_visibility_follows_the_thesis():
    sc = Scenario("urban-drive", seed=2, duration_s=900)
    counts = sc.sat_counts
    frac = [np.mean(counts <= 1), np.mean(counts == 2), np.mean(counts == 3),
            np.mean(counts >= 4)]
    # thesis: 7 %, 12 %, 14 %, 66.5 % of the time; segments are random, so allow spread
    assert 0.5 <= frac[3] <= 0.8 and frac[1] > 0.04 and frac[2] > 0.04 and frac[0] > 0.01
    assert not sc.fixes.valid[counts < 4].any()  # no fix with fewer than four satellites
    # the car's dashboard disturbances (mag model, ≈ 1 per minute) happen and are in the truth
    # events (they were silently absent while the scenario passed an empty plan list)
    dash = [d for d in sc.mag.disturbances if d.kind == "dashboard"]
    assert 5 <= len(dash) <= 30
    assert sum("kind=dashboard" in e.text for e in sc.events) == 2 * len(dash)


@pytest.mark.parametrize("argv,needle", [
    (["simulate", "moon-walk", "-o", "x.mcap"], "unknown scenario"),
    (["simulate", "static", "-o", "x.mcap", "--set", "imu.nokey=1"], "unknown setting imu.nokey"),
    (["simulate", "static", "-o", "x.mcap", "--set", "nosuch.k=1"], "unknown settings section"),
    (["simulate", "static", "-o", "/no/dir/x.mcap"], "does not exist"),
])
def test_simulate_errors(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_simulate_never_overwrites(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep")
    assert main(["simulate", "static", "-o", str(out)]) == 2
    assert out.read_bytes() == b"keep"
