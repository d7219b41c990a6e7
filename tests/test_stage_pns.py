"""PNS stage and its metrics in replay: simulated pocket and hand-held walks with GPS only at the
start (``--drop '/gps/**@60:'``), read back from the .rrd; user-profile persistence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimators.pedestrian import placement as pl
from estimators.pedestrian.speed_model import LinearSpeedModel, SpeedClassTable
from navscope import datasets, profiles
from navscope.checks import RrdData
from navscope.cli import main
from navscope.errors import UserError
from navscope.stages import pns as pns_stage

FAST = ["--set", "spp.enabled=false", "--set", "receiver.enabled=false",
        "--set", "attitude.peers=false", "--set", "attitude.single_gyro=false"]


def _simulate(tmp_path_factory, scenario: str, seconds: int) -> str:
    path = tmp_path_factory.mktemp(scenario) / f"{scenario}.mcap"
    assert main(["simulate", scenario, "-o", str(path), "--duration", str(seconds),
                 "--seed", "1"]) == 0
    return str(path)


def _replay(mcap: str, rrd, *extra) -> RrdData:
    code = main(["replay", mcap, "--save", str(rrd), "--drop", "/gps/**@60:",
                 "--drop", "/gnss/**@60:", *FAST, *extra])
    assert code == 0
    return RrdData(rrd)


def _texts(data: RrdData, entity: str) -> list[str]:
    import pyarrow.compute as pc

    tbl = data.store.reader(index="time", contents=entity).to_arrow_table()
    return [str(x) for x in pc.list_flatten(tbl.column(f"{entity}:TextLog:text")).to_pylist()]


def _metric(data: RrdData, name: str) -> float:
    return float(data.series(f"/metrics/pns/{name}").values[-1])


@pytest.fixture(scope="module")
def pocket_mcap(tmp_path_factory):
    return _simulate(tmp_path_factory, "pocket-walk", 120)


@pytest.fixture(scope="module")
def pocket(pocket_mcap, tmp_path_factory):
    return _replay(pocket_mcap, tmp_path_factory.mktemp("rrd") / "pocket.rrd")


@pytest.fixture(scope="module")
def handheld_mcap(tmp_path_factory):
    return _simulate(tmp_path_factory, "handheld-walk", 120)


@pytest.fixture(scope="module")
def handheld(handheld_mcap, tmp_path_factory):
    return _replay(handheld_mcap, tmp_path_factory.mktemp("rrd") / "handheld.rrd")


def test_pocket_walk_steps_distance_and_tracks(pocket):
    assert abs(_metric(pocket, "step_count_error_pct")) <= 1.0
    assert _metric(pocket, "steps_true") > 150
    assert _metric(pocket, "steps_detected") == pytest.approx(
        _metric(pocket, "steps_true") + _metric(pocket, "step_count_error"))
    # only 29 s of GPS (first fix at 31 s) whose Doppler speed aliases with the ≈ 2 Hz gait
    # (instantaneous device velocity sampled at 1 Hz), at one pace: the update of the stored
    # prior coefficients (measured +4.3 %; plain least squares +7.3 %)
    assert abs(_metric(pocket, "distance_error_pct")) <= 8.0
    assert _metric(pocket, "gps_end_s") == pytest.approx(59.0, abs=1.0)
    walked = _metric(pocket, "distance_walked_m")
    assert 100.0 < walked < 250.0
    assert _metric(pocket, "max_2d_error_m") < 0.5 * walked
    for name in ("final_2d_error_m", "p95_2d_error_m", "walking_direction_error_mean_deg",
                 "coef_mean_s", "coef_freq_m", "coef_std_s", "heading_offset_deg"):
        assert np.isfinite(_metric(pocket, name)), name
    # walking direction: the stride-averaged device heading + offset
    assert _metric(pocket, "walking_direction_error_mean_deg") < 20.0
    # one point per time on /world/pns, the map track and the per-time error series
    world = pocket.series("/world/pns")
    assert world.values.shape[1] == 3
    assert np.all(np.diff(world.t_ns) > 0)
    assert len(pocket.series("/map/pns").t_ns) == len(world.t_ns)
    err = pocket.series("/errors/pns_2d_m")
    assert np.nanmax(err.values[err.t_ns >= err.t_ns[0] + 60e9]) == pytest.approx(
        _metric(pocket, "max_2d_error_m"), rel=0.05)
    # the pocket device never moves: constrained mode, no constrained-only duplicate
    assert "/world/pns_constrained" not in pocket.entities
    steps = pocket.series("/pns/steps")
    assert steps.values[-1] == _metric(pocket, "steps_detected")
    assert np.all(np.diff(steps.values) == 1)
    for entity in ("/pns/speed_mps", "/pns/features/mean_mps2", "/pns/features/freq_hz",
                   "/pns/features/std_mps2", "/walking/heading", "/pns/coefficients",
                   "/pns/step_events"):
        assert entity in pocket.entities, entity
    freq = pocket.series("/pns/features/freq_hz").values
    walking = pocket.series("/pns/walking").values > 0.5
    assert 1.5 < np.nanmedian(freq[walking]) < 2.5


def test_handheld_walk_unconstrained_detects_moves(handheld):
    assert abs(_metric(handheld, "step_count_error_pct")) <= 1.0
    levels = handheld.text_levels("/events")
    assert levels  # events were logged
    assert "/world/pns_constrained" in handheld.entities
    assert "/errors/pns_constrained_2d_m" in handheld.entities
    assert "/pns/device_offset_deg" in handheld.entities
    for name in ("max_2d_error_m", "constrained_max_2d_error_m",
                 "walking_direction_error_mean_deg"):
        assert np.isfinite(_metric(handheld, name)), name
    world = handheld.series("/world/pns_constrained")
    assert np.all(np.diff(world.t_ns) > 0)
    # hand ↔ pocket ↔ ear: both placement classes recognised, each with its own speed model
    assert "/pns/placement" in handheld.entities
    leg = _metric(handheld, "placement_leg_share")
    trunk = _metric(handheld, "placement_trunk_share")
    assert leg + trunk == pytest.approx(1.0)
    assert 0.1 < leg < 0.5  # pocket: about a quarter of the walk
    assert _metric(handheld, "trunk_coef_freq_m") != _metric(handheld, "leg_coef_freq_m")


def test_handheld_without_gps_placement_aware_speed(tmp_path, handheld_mcap):
    """No GPS at all, no profile: the stored default coefficients. Pocket coefficients applied
    in the hand / at the ear overestimate the distance (+18…+22 % on the full 240 s walks); the
    per-placement priors remove that placement bias (what is left is the walker-A vs population
    difference). Measured on this 120 s walk: +9.4 % placement-aware, +20.2 % pocket
    coefficients everywhere."""
    err = {}
    for aware in ("true", "false"):
        code = main(["replay", handheld_mcap, "--save", str(tmp_path / f"{aware}.rrd"),
                     "--drop", "/gps/**", *FAST, "--set", "attitude.enabled=false",
                     "--set", f"pns.profile_dir={tmp_path / 'none'!s}",
                     "--set", f"pns.placement_aware={aware}"])
        assert code == 0
        err[aware] = _metric(RrdData(tmp_path / f"{aware}.rrd"), "distance_error_pct")
    assert err["false"] > 14.0, err
    assert abs(err["true"]) < 12.0 and abs(err["true"]) < err["false"] - 7.0, err


def test_stored_profile_round_trip_and_replay(tmp_path, pocket_mcap):
    mcap = pocket_mcap
    pdir = tmp_path / "profiles"
    # GPS calibration stores the class table ...
    _replay(mcap, tmp_path / "a.rrd", "--set", f"pns.profile_dir={pdir!s}",
            "--set", "pns.save_profile=true", "--set", "pns.profile=walker")
    stored = json.loads((pdir / "walker.json").read_text())
    assert stored["format"] == profiles.FORMAT
    assert sum(stored["samples"]) >= 10
    # ... which a run without any GPS then uses (the no-GPS fallback)
    code = main(["replay", mcap, "--save", str(tmp_path / "b.rrd"), "--drop", "/gps/**",
                 *FAST, "--set", f"pns.profile_dir={pdir!s}", "--set", "pns.profile=walker",
                 "--set", "pns.calibration=stored"])
    assert code == 0
    data = RrdData(tmp_path / "b.rrd")
    assert "/world/pns" in data.entities
    assert abs(_metric(data, "distance_error_pct")) < 40.0
    assert "/pns/coefficients" not in data.entities  # a class table, not one (A, B, C)


def test_no_calibration_gives_no_track(tmp_path, pocket_mcap):
    code = main(["replay", pocket_mcap, "--save", str(tmp_path / "c.rrd"), "--drop", "/gps/**",
                 *FAST, "--set", f"pns.profile_dir={tmp_path / 'none'!s}",
                 "--set", "pns.prior=none"])
    assert code == 0
    data = RrdData(tmp_path / "c.rrd")
    assert "/world/pns" not in data.entities
    assert "/pns/steps" in data.entities
    assert "WARN" in data.text_levels("/events")


def test_no_gps_no_profile_uses_the_stored_default_coefficients(tmp_path, pocket_mcap):
    code = main(["replay", pocket_mcap, "--save", str(tmp_path / "d.rrd"), "--drop", "/gps/**",
                 *FAST, "--set", "attitude.enabled=false",
                 "--set", f"pns.profile_dir={tmp_path / 'none'!s}"])
    assert code == 0
    data = RrdData(tmp_path / "d.rrd")
    prior = pns_stage.load_prior("default")
    assert _metric(data, "coef_freq_m") == pytest.approx(prior.mean[1])
    # the pooled walkers A/B mean: 5–8 % on the full seeded walks (walker A: ≈ +5..+8 %)
    assert abs(_metric(data, "distance_error_pct")) <= 12.0


def test_placement_profiles_round_trip(tmp_path, handheld_mcap):
    """A GPS-calibrated hand-held walk stores one class table per placement (``<p>.json`` for
    the leg, ``<p>.trunk.json`` for the trunk); a run without GPS uses each placement's own."""
    pdir = tmp_path / "profiles"
    code = main(["replay", handheld_mcap, "--save", str(tmp_path / "a.rrd"), *FAST,
                 "--set", "attitude.enabled=false", "--set", f"pns.profile_dir={pdir!s}",
                 "--set", "pns.save_profile=true", "--set", "pns.profile=u"])
    assert code == 0
    leg, _ = profiles.load_profile(pdir, "u")
    trunk, _ = profiles.load_profile(pdir, "u.trunk")
    assert any(m is not None for m in leg.models) and any(m is not None for m in trunk.models)
    assert not np.allclose(leg.model_for(1.8).coefficients, trunk.model_for(1.8).coefficients)
    code = main(["replay", handheld_mcap, "--save", str(tmp_path / "b.rrd"), "--drop",
                 "/gps/**", *FAST, "--set", "attitude.enabled=false",
                 "--set", f"pns.profile_dir={pdir!s}", "--set", "pns.profile=u"])
    assert code == 0
    data = RrdData(tmp_path / "b.rrd")
    texts = _texts(data, "/events")
    assert any("stored class coefficients" in x and "leg: profile 'u'" in x
               and "trunk: profile 'u.trunk'" in x for x in texts), texts
    # the walker's own tables, learnt on this walk: close to the truth distance
    assert abs(_metric(data, "distance_error_pct")) < 5.0


def test_shipped_prior_provenance():
    """The shipped prior is what its training list says, from seeds disjoint from the
    evaluation seeds (1–10 in the tests and the report)."""
    doc = json.loads(datasets.path(pns_stage.PRIOR_FILE).read_text(encoding="utf-8"))
    assert doc["format"] == pns_stage.PRIOR_FORMAT
    train = doc["training"]
    assert {t["walker"] for t in train} == {"A", "B"}
    assert all(t["seed"] > 10 for t in train)
    coefs = np.array([t["coefficients"] for t in train])
    prior = pns_stage.load_prior("default")
    np.testing.assert_allclose(prior.mean, coefs.mean(axis=0))
    assert np.all(np.linalg.eigvalsh(prior.cov) > 0)
    with pytest.raises(UserError, match="pns.prior"):
        pns_stage.load_prior("/nonexistent/prior.json")
    # the trunk (hand / ear) prior: the same storyline, walkers and seeds, device in the hand or
    # at the ear for the whole walk
    trunk_train = doc["placement_training"]["trunk"]
    assert {t["walker"] for t in trunk_train} == {"A", "B"}
    assert all(t["seed"] > 10 for t in trunk_train)
    assert all("placement.kind=handheld" in t["settings"] and "placement.handheld_moves=0"
               in t["settings"] for t in trunk_train)
    priors = pns_stage.load_placement_priors("default")
    np.testing.assert_allclose(priors[pl.TRUNK].mean,
                               np.mean([t["coefficients"] for t in trunk_train], axis=0))
    np.testing.assert_allclose(priors[pl.LEG].mean, prior.mean)
    assert np.all(np.linalg.eigvalsh(priors[pl.TRUNK].cov) > 0)


def test_first_minute_calibration_with_prior_across_seeds(tmp_path):
    """GPS only for the first minute (≈ 35 s of walking at one pace) of 240 s pocket walks:
    the Bayesian update of the stored coefficients keeps the distance error small where plain
    least squares extrapolates the calibration pace (measured: prior −2.8…+0.1 %, plain
    −13…+9 % over these four walks)."""
    errors = {}
    for seed, walker in ((1, "A"), (2, "A"), (3, "A"), (1, "B")):
        path = tmp_path / f"walk_{seed}_{walker}.mcap"
        assert main(["simulate", "pocket-walk", "-o", str(path), "--duration", "240",
                     "--seed", str(seed), "--set", f"walk.walker={walker}"]) == 0
        err = {}
        for prior in ("default", "none"):
            data = _replay(str(path), tmp_path / f"{seed}{walker}{prior}.rrd",
                           "--set", "attitude.enabled=false", "--set", f"pns.prior={prior}")
            err[prior] = _metric(data, "distance_error_pct")
        assert abs(err["default"]) <= 4.0, (seed, walker, err)
        errors[(seed, walker)] = err
    worst = {p: max(abs(e[p]) for e in errors.values()) for p in ("default", "none")}
    assert worst["none"] >= 3.0 * worst["default"], errors


def test_bad_settings_are_user_errors(tmp_path):
    with pytest.raises(UserError, match="pns.mode"):
        from navscope.stages.pns import PnsStage, PnsStageSettings

        PnsStage(PnsStageSettings(mode="sideways"))
    with pytest.raises(UserError, match="profile name"):
        profiles.profile_path(tmp_path, "../x")


def test_profile_merge_weights_by_samples(tmp_path):
    edges = [1.8]
    a = SpeedClassTable(edges, [LinearSpeedModel(0.1, 0.5, 0.2), None], "p")
    b = SpeedClassTable(edges, [LinearSpeedModel(0.3, 0.5, 0.2),
                                LinearSpeedModel(0.0, 0.7, 0.1)], "p")
    profiles.save_profile(tmp_path, a, [10, 0])
    merged, counts = profiles.merge(profiles.load_profile(tmp_path, "p"), b, [30, 5])
    assert counts == [40, 5]
    assert merged.models[0].coef_mean_s == pytest.approx(0.25)
    assert merged.models[1].coef_freq_m == pytest.approx(0.7)
    assert profiles.load_profile(tmp_path, "absent") is None
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(UserError, match="unreadable"):
        profiles.load_profile(tmp_path, "bad")


def test_gps_reference_keeps_fixes_whose_receiver_reports_no_hdop():
    """NAV-PVT logs without NAV-DOP (the real walk_0827) have NaN HDOP: unknown is not bad;
    a reported HDOP above the limit still rejects."""
    from navscope.pipeline import Block
    from recorders.messages import GpsQuality

    n = 10
    t = 1_000_000_000 * np.arange(1, n + 1)
    lat = 40.0 + 1e-5 * np.arange(n)
    fix = {"stamp_ns": t, "status": np.zeros(n, int), "lat_deg": lat,
           "lon_deg": np.full(n, -105.0), "height_m": np.full(n, 1600.0)}
    hdop = [float("nan")] * 5 + [50.0] * 5
    quality = [GpsQuality(int(ti), fix_type=3, hdop=h, vdop=float("nan"), pdop=float("nan"),
                          num_sats_used=8, satellites=[]) for ti, h in zip(t, hdop, strict=True)]
    block = Block(start_ns=int(t[0]), columns={"/gps/fix": fix},
                  messages={"/gps/quality": quality})
    ref = pns_stage.gps_reference(block, pns_stage.PnsStageSettings())
    assert ref.reliable[:5].all() and not ref.reliable[5:].any()
    assert ref.rejected["HDOP"] == 5


def test_stair_speed_model_on_the_barometer_floor_changes(tmp_path):
    """indoor-walk climbs one floor and comes back down: inside the barometer's floor changes
    the level-walking model reads the stair gait as a brisk walk (measured ≈ 1.2 m/s against
    0.55 m/s of true horizontal speed); one tread per step brings it within 15 %."""
    from navscope import config, stages
    from navscope.pipeline import Pipeline
    from navscope.source import load, open_recording

    path = tmp_path / "indoor.mcap"
    assert main(["simulate", "indoor-walk", "-o", str(path), "--duration", "300",
                 "--seed", "2"]) == 0
    sets = ["spp.enabled=false", "receiver.enabled=false", "attitude.peers=false",
            "attitude.single_gyro=false", "hybrid.enabled=false", "aiding.enabled=false",
            "live_hybrid.enabled=false", "acquisition.enabled=false"]
    out = {}
    for going in (0.28, 0.0):
        block = load(open_recording(path), [])
        Pipeline(stages.ALL, config.load_overrides(None, [*sets, f"pns.stairs_going_m={going}"])
                 ).run([block], _NullSink())
        out[going] = block.products["pns"]
    truth = block.columns["/truth/state"]
    pns = out[0.28]
    t = np.asarray(pns["t_ns"])
    v = np.asarray(truth["vel_ned_mps"])
    t_tr = np.asarray(truth["stamp_ns"])
    v_h = np.interp(t, t_tr, np.hypot(v[:, 0], v[:, 1]))
    climbing = np.interp(t, t_tr, np.abs(v[:, 2])) > 0.3  # on the flights (truth)
    assert climbing.sum() >= 500  # ≥ 5 s of stairs in this walk
    stairs = np.asarray(pns["stairs"])
    assert stairs[climbing].mean() >= 0.9  # the floor changes cover the flights
    assert stairs.mean() <= 0.15  # and little else
    true_m = v_h[climbing].sum()
    with_model = np.asarray(pns["speed_mps"])[climbing].sum()
    level_only = np.asarray(out[0.0]["speed_mps"])[climbing].sum()
    assert abs(with_model / true_m - 1.0) <= 0.15, (with_model, true_m)
    assert level_only / true_m >= 1.6, (level_only, true_m)
    assert not np.asarray(out[0.0]["stairs"]).any()
    scale = np.asarray(pns["feature_scale"])
    assert np.all(scale[~stairs] == 1.0) and np.median(scale[stairs]) < 0.7


class _NullSink:
    """Discards everything a stage logs (the products are what this test reads)."""

    def __getattr__(self, name):
        return lambda *a, **k: None
