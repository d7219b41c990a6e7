"""Stage ``aiding`` on a seeded 180 s ``pocket-walk``: simulate → replay → .rrd read back
(user-Doppler error against the mean-motion truth, availability, bins, two-satellite method)."""

from __future__ import annotations

import pytest

from navscope.checks import RrdData
from navscope.cli import main as cli

# stages not needed by aiding are switched off to keep the .rrd (and its reader) small
OFF = ["sensors", "gps", "truth", "baro", "spp", "receiver", "attitude_metrics", "pns_metrics",
       "hybrid", "vehicle", "acquisition"]


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    d = tmp_path_factory.mktemp("aiding")
    rec, out = d / "walk.mcap", d / "walk.rrd"
    cli(["simulate", "pocket-walk", "-o", str(rec), "--seed", "1", "--duration", "180"])
    args = ["replay", str(rec), "--save", str(out), "--headless"]
    from navscope.stages import ALL
    names = {s.name for s in ALL}
    for name in OFF:
        if name in names:
            args += ["--set", f"{name}.enabled=false"]
    cli(args)
    return RrdData(out)


def metric(d, name):
    return float(d.series(f"/metrics/aiding/{name}").values[-1])


def test_pocket_walk_user_doppler_prediction(rrd):
    assert metric(rrd, "user_doppler_err_p95_hz") <= 3.0  # measured 1.7 Hz (seed 1)
    assert metric(rrd, "user_doppler_err_inst_p95_hz") <= 4.0
    assert metric(rrd, "availability") == 1.0
    # Table 5.1: 20 user-Doppler bins at Tp = 20 ms unaided, 1 with the sensors (95 % fewer)
    assert metric(rrd, "bins_unaided") == 20
    assert metric(rrd, "bins_aided") == 1
    assert metric(rrd, "bins_motion") == 2  # ±14 Hz pedestrian span alone
    prns = [e for e in rrd.entities if e.startswith("/metrics/aiding/prn")
            and e.endswith("/user_doppler_err_p95_hz")]
    assert len(prns) >= 6
    assert all(float(rrd.series(e).values[-1]) <= 3.0 for e in prns)
    pred = [e for e in rrd.entities if e.endswith("/user_doppler_pred_hz")]
    err = rrd.series(pred[0].replace("pred", "err"))
    assert err.t_ns is not None and len(err.t_ns) > 100


def test_pocket_walk_two_satellite_method(rrd):
    assert metric(rrd, "two_sat_err_p95_hz") <= 11.0  # thesis ±11 Hz
    assert 0.5 <= metric(rrd, "two_sat_availability") <= 1.0
    assert metric(rrd, "two_sat_speed_err_p95_mps") <= 0.5
    assert metric(rrd, "two_sat_lo_err_p95_hz") <= 5.0
    assert "/aiding/two_sat/speed_mps" in rrd.entities


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A seeded 300 s urban-drive (IMU misaligned to the car, magnetic disturbances, thesis
    visibility) through attitude, SPP, PNS and aiding."""
    d = tmp_path_factory.mktemp("aiding_drive")
    rec, out = d / "drive.mcap", d / "drive.rrd"
    cli(["simulate", "urban-drive", "-o", str(rec), "--seed", "2", "--duration", "300"])
    args = ["replay", str(rec), "--save", str(out), "--headless"]
    from navscope.stages import ALL
    names = {s.name for s in ALL}
    for name in OFF:
        if name in names and name != "spp":
            args += ["--set", f"{name}.enabled=false"]
    cli(args)
    return RrdData(out)


def test_urban_drive_two_satellite_method(drive):
    # car direction = IMU axes corrected for the misalignment and by the course of the latest
    # fixes (before: the filter heading, 23.7 Hz p95 and 91 % on the 900 s drive; now 3.8 Hz and
    # 96.3 % there, benchmarks/report_aiding.py)
    assert metric(drive, "two_sat_err_p95_hz") <= 15.0
    assert metric(drive, "two_sat_availability") >= 0.95
    assert metric(drive, "two_sat_speed_err_p95_mps") <= 3.0
    # rejected pairs solved by the rest / LO / IMU holds (docs/aiding.md): the pair alone is
    # reported, the held epochs are the difference
    pair, held = metric(drive, "two_sat_pair_availability"), metric(drive, "two_sat_held_fraction")
    assert pair <= metric(drive, "two_sat_availability")
    assert metric(drive, "two_sat_availability") - pair == pytest.approx(held)
    assert "/aiding/two_sat/held" in drive.entities
    # a car is a vehicle (±250 Hz), not an idle pedestrian (±14 Hz), and has no sensor
    # prediction (no speed model): before, a zero prediction with a 52 Hz p95 error
    assert metric(drive, "bins_motion") == 20
    assert metric(drive, "availability") == 0.0
    assert "/aiding/two_sat/speed_mps" in drive.entities
