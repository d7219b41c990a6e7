"""Stage ``spp`` on seeded simulated recordings: accuracy, consistency, fault exclusion, baro
modes, logged entities."""

from __future__ import annotations

import numpy as np
import pytest

from navscope.cli import main as cli
from navscope.datasets import path as dataset_path
from navscope.source import load, open_recording
from navscope.stages.basic import GpsStage, TruthStage
from navscope.stages.spp import SppSettings, SppStage, run_spp
from recorders.rinex import read_ephemeris_json
from tests.stage_sink import CaptureSink, run_stages

NAV = read_ephemeris_json(dataset_path("gps_ephemeris.json"))
IONO = {"iono_alpha": list(NAV.iono_alpha), "iono_beta": list(NAV.iono_beta)}


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("spp") / "pocket.mcap"
    cli(["simulate", "pocket-walk", "-o", str(out), "--duration", "90", "--seed", "3"])
    return out


def test_spp_accuracy_and_consistency(walk):
    sink = run_stages(walk, [GpsStage, TruthStage, SppStage], {"spp": IONO})
    m = {k.removeprefix("/metrics/spp/"): v for k, v in sink.metrics.items()
         if k.startswith("/metrics/spp/")}
    assert m["availability"] > 0.9
    assert 0.5 <= m["normalized_residual_rms"] <= 2.0
    assert 0.5 <= m["position_nees_rms"] <= 2.0
    assert m["horizontal_rms_m"] < 8.0 and m["vertical_rms_m"] < 12.0
    # pocket-walk: the raw Doppler matches the device velocity averaged over ~1 s better than
    # the instantaneous /truth/state velocity (0.12 vs 0.38 m/s RMS, see the stage report)
    assert m["velocity_rms_mps"] < 0.5
    for entity in ("/map/spp", "/world/spp", "/spp/dop", "/spp/satellites_used",
                   "/spp/velocity_enu_mps", "/spp/clock_bias_m"):
        assert entity in sink.series, entity
    t, v, _ = sink.series["/world/spp"]
    assert len(t) == len(np.unique(t)) and v.shape[1] == 3  # one point per time
    sky = [e for e in sink.series if e.startswith("/spp/sky/G")]
    res = [e for e in sink.series if e.startswith("/spp/residuals_m/G")]
    assert len(sky) >= 5 and len(res) >= 5
    el = np.concatenate([sink.series[e][1][:, 0] for e in sky])
    assert el.min() > -5.0 and el.max() <= 90.0
    assert any("first fix" in e for e in sink.events("spp"))


def test_broadcast_ionosphere_from_the_recording(walk):
    """No α/β in the settings: the simulated receiver's ``/gnss/iono`` is used (an event says
    so); switched off, the L1 height carries the ionospheric lift."""
    def metrics(overrides):
        sink = run_stages(walk, [GpsStage, TruthStage, SppStage], overrides)
        return sink, {k.removeprefix("/metrics/spp/"): v for k, v in sink.metrics.items()
                      if k.startswith("/metrics/spp/")}

    sink, on = metrics({})
    assert any("Klobuchar α/β from /gnss/iono (sim)" in e for e in sink.events("spp"))
    _, given = metrics({"spp": IONO})
    assert on["vertical_rms_m"] == given["vertical_rms_m"]  # the same coefficients
    sink, off = metrics({"spp": {"broadcast_iono": False}})
    assert not any("Klobuchar" in e for e in sink.events("spp"))
    assert off["vertical_rms_m"] > on["vertical_rms_m"] + 1.0  # measured 7.70 vs 6.12 m


def test_fault_exclusion_removes_injected_faults(walk):
    block = load(open_recording(walk))
    raw = block.messages["/gnss/raw"]
    ephs = [e.ephemeris for e in block.messages["/gnss/ephemeris"]]
    faulty = set(range(20, 80, 7))
    victims = {}
    for k in faulty:
        r = raw[k]
        gps = np.flatnonzero(r.system == ord("G"))
        j = gps[np.argsort(r.cn0_dbhz[gps])[len(gps) // 2]]  # a median-C/N0 satellite
        r.pseudorange_m = r.pseudorange_m.copy()
        r.pseudorange_m[j] += 50.0
        victims[r.stamp_ns] = f"G{int(r.prn[j]):02d}"
    settings = SppSettings(signals="L1", **{k: tuple(v) for k, v in IONO.items()})
    res = run_spp(raw, ephs, settings)
    excluded = {(t, name) for t, name, _, _ in res.exclusions}
    used = {(t, name) for name, (ts, _) in res.residuals.items() for t in ts}
    # the faulty measurement is excluded by the chi2 test and out of the final solution
    assert all((t, name) in excluded for t, name in victims.items())
    assert not any((t, name) in used for t, name in victims.items())
    assert len(excluded) <= len(victims) + 3  # few false alarms at Pfa 1e-3
    plain = run_spp(raw, ephs, SppSettings(signals="L1", fault_exclusion=False,
                                           **{k: tuple(v) for k, v in IONO.items()}))
    k = sorted(faulty)
    jump_with = np.linalg.norm(np.diff(res.pos_ecef_m, axis=0), axis=1)[np.array(k) - 1]
    jump_without = np.linalg.norm(np.diff(plain.pos_ecef_m, axis=0), axis=1)[np.array(k) - 1]
    assert np.median(jump_with) < 0.5 * np.median(jump_without)


@pytest.mark.parametrize("mode", ["pseudorange", "fixed_height"])
def test_baro_modes(walk, mode):
    block = load(open_recording(walk))
    sink = CaptureSink()
    block.products["events"] = None
    stage = SppStage(SppSettings(baro_mode=mode, **{k: tuple(v) for k, v in IONO.items()}))
    stage.process(block, sink)
    res = block.products["spp"]
    assert res.valid.mean() > 0.9
    d = res.dop[res.valid]
    if mode == "fixed_height":
        assert np.all(d[:, 3] == 0.0)  # height not estimated: VDOP 0
    base = run_spp(block.messages["/gnss/raw"], [e.ephemeris for e in
                                                 block.messages["/gnss/ephemeris"]],
                   SppSettings(**{k: tuple(v) for k, v in IONO.items()}))
    late = res.valid & base.valid
    assert np.median(res.dop[late, 3]) < np.median(base.dop[late, 3])


def test_spp_settings_are_checked():
    with pytest.raises(ValueError):
        run_spp([], [], SppSettings(signals="L2"))
