"""Assemble a scenario: run the truth and sensor models of ``estimators.sim`` (and the raw GNSS
and IF models of ``estimators.gnss``) and write a recording with the topics of a real one plus
``/truth/*``. Same seed ⇒ byte-identical file.

Settings sections (``--set section.key=value``): ``scenario`` (:class:`ScenarioSettings`),
``walk``, ``placement``, ``drive``, ``imu``, ``mag``, ``baro``, ``gps``, ``gps2``, ``raw``,
``clock`` — each the settings dataclass of its model (docs/scenarios.md lists them).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, replace

import numpy as np

from estimators import earth
from estimators.frames import device_heading_deg, flu_to_frd, wrap_deg
from estimators.gnss import geodesy
from estimators.gnss.if_signal import SatelliteSignal, encode_if, synthesize_if
from estimators.gnss.orbit import select_ephemeris
from estimators.gnss.raw_sim import RawSimConfig, simulate_raw
from estimators.gnss.time import C_MPS, utc_ns_to_gps
from estimators.sim.baro_model import BaroSettings, simulate_baro
from estimators.sim.clock_model import ClockSettings, simulate_clock
from estimators.sim.gps_fix_model import GpsFixSettings, HsgpsFixSettings, simulate_gps_fixes
from estimators.sim.imu_model import ImuSettings, simulate_imu
from estimators.sim.mag_model import MagSettings, random_disturbances, simulate_mag
from estimators.sim.pedestrian import WalkSettings, simulate_walk
from estimators.sim.placement import PlacementSettings, simulate_placement, static_device
from estimators.sim.vehicle import DriveSettings, simulate_drive
from navscope import config, datasets
from navscope.errors import UserError
from navscope.geomag import wmm_field
from navscope.scenarios.plans import (
    IF_CN0_DBHZ,
    IF_CROSS_WEAK_DBHZ,
    PLANS,
    URBAN_DRIVE_VISIBILITY,
    Plan,
)
from recorders import messages as m
from recorders.mcap_io import RecordingWriter
from recorders.nmea import encode_epoch
from recorders.rinex import read_ephemeris_json

CA_CHIPS_PER_S = 1.023e6


@dataclass
class ScenarioSettings:
    """Scenario-wide settings (section ``scenario``)."""

    start_utc: str = "2021-04-28T17:59:42"
    """Start time, UTC (ISO 8601): 18:00:00 GPST, inside the embedded ephemeris's validity."""
    latitude_deg: float = 43.5605
    """Scenario origin latitude (deg, WGS-84): Toulouse, as the thesis."""
    longitude_deg: float = 1.4685
    """Scenario origin longitude (deg)."""
    height_m: float = 150.0
    """Scenario origin ellipsoidal height (m)."""
    temperature_rate_hz: float = 1.0
    """Rate of ``/imu/temperature`` (Hz)."""
    nmea: bool = True
    """Also write the receiver's NMEA sentences on ``/gps/nmea``."""
    if_start_s: float = 30.0
    """Start of the IF capture (s from the scenario start; ``acquisition``)."""
    if_duration_s: float = 2.0
    """Duration of the IF capture (s)."""
    if_sample_rate_hz: float = 4e6
    """IF sample rate (Hz); complex baseband at L1."""
    if_format: str = "ci8"
    """IF sample format: ``ci8`` (interleaved int8 I/Q) or ``cf32``."""
    if_block_ms: float = 10.0
    """Samples per ``/gnss/if`` message (ms)."""
    if_satellites: int = 8
    """Number of satellites in the IF (the highest ones first)."""


SECTIONS = {
    "scenario": ScenarioSettings, "walk": WalkSettings, "placement": PlacementSettings,
    "drive": DriveSettings, "imu": ImuSettings, "mag": MagSettings, "baro": BaroSettings,
    "gps": GpsFixSettings, "gps2": HsgpsFixSettings, "raw": RawSimConfig, "clock": ClockSettings,
}
STREAMS = ("walk", "placement", "drive", "imu", "mag", "disturbances", "baro", "gps", "gps2",
           "raw", "visibility", "clock_imu", "clock_baro", "clock_gps", "if")


def _settings(plan: Plan, overrides: dict, duration_s: float | None) -> dict:
    config.check_sections(overrides, set(SECTIONS))
    out = {}
    for name, cls in SECTIONS.items():
        values = {**plan.overrides.get(name, {}), **overrides.get(name, {})}
        out[name] = config.build(cls, name, values)
    dur = duration_s if duration_s is not None else overrides.get("walk", {}).get(
        "duration_s", overrides.get("drive", {}).get("duration_s", plan.duration_s))
    if dur <= 0:
        raise UserError(f"--duration must be positive, got {dur}")
    out["duration_s"] = float(dur)
    if "kind" not in overrides.get("placement", {}):
        out["placement"] = replace(out["placement"], kind=plan.placement)
    if plan.kind == "drive" and "vehicle" not in overrides.get("mag", {}):
        out["mag"] = replace(out["mag"], vehicle=True)
    return out


def _start_ns(text: str) -> int:
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise UserError(f"scenario.start_utc is not an ISO time: {text!r}") from None
    t = t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t.astimezone(dt.UTC)
    return int(round(t.timestamp() * 1e9))


def _ns(start_ns: int, t_s) -> np.ndarray:
    return start_ns + np.round(np.asarray(t_s, float) * 1e9).astype(np.int64)


def _interp(t_new, t, values):
    values = np.asarray(values, float)
    if values.ndim == 1:
        return np.interp(t_new, t, values)
    return np.column_stack([np.interp(t_new, t, values[:, k]) for k in range(values.shape[1])])


def _epoch_average(t_s, values, window_s: float) -> np.ndarray:
    """Trailing boxcar average of ``values`` over ``window_s`` (the receiver's epoch)."""
    t_s = np.asarray(t_s, float)
    n = max(1, int(round(window_s / np.median(np.diff(t_s))))) if len(t_s) > 1 else 1
    c = np.cumsum(np.vstack([np.zeros((1, values.shape[1])), values]), axis=0)
    idx = np.arange(len(t_s))
    lo = np.maximum(0, idx + 1 - n)
    return (c[idx + 1] - c[lo]) / (idx + 1 - lo)[:, None]


class Scenario:
    """A simulated recording: the models' outputs, ready to write."""

    def __init__(self, name: str, seed: int = 0, duration_s: float | None = None,
                 overrides: dict | None = None):
        if name not in PLANS:
            raise UserError(f"unknown scenario {name!r} (choose from {', '.join(PLANS)})")
        self.name, self.seed, self.plan = name, int(seed), PLANS[name]
        self.s = _settings(self.plan, overrides or {}, duration_s)
        seeds = np.random.SeedSequence([self.seed, sorted(PLANS).index(name)]).spawn(len(STREAMS))
        self._seeds = dict(zip(STREAMS, seeds, strict=True))
        sc: ScenarioSettings = self.s["scenario"]
        self.start_ns = _start_ns(sc.start_utc)
        self.lat0, self.lon0 = np.radians(sc.latitude_deg), np.radians(sc.longitude_deg)
        self.h0 = sc.height_m
        self.events: list[m.TextEvent] = []
        self._run()

    def rng(self, stream: str) -> np.random.Generator:
        return np.random.default_rng(self._seeds[stream])

    def _event(self, t_s: float, text: str, level: str = "INFO") -> None:
        self.events.append(m.TextEvent(int(_ns(self.start_ns, t_s)), level, text))

    # -- models ----------------------------------------------------------------------------------
    def _run(self) -> None:
        s, plan, dur = self.s, self.plan, self.s["duration_s"]
        self.walk = self.drive = None
        if plan.kind == "walk":
            ws = replace(s["walk"], duration_s=dur, stairs_floors=plan.stairs_floors
                         or s["walk"].stairs_floors)
            self.walk = simulate_walk(ws, self.rng("walk"))
            self.device = simulate_placement(self.walk, s["placement"], self.rng("placement"),
                                             self.lat0, self.h0)
        elif plan.kind == "drive":
            self.drive = simulate_drive(replace(s["drive"], duration_s=dur), self.rng("drive"),
                                        self.lat0, self.h0)
            self.device = self.drive.device
        else:
            self.device = static_device(dur, s["walk"].rate_hz, lat0_rad=self.lat0, h0_m=self.h0)
        dev = self.device
        self.imu = simulate_imu(dev, s["imu"], self.rng("imu"))
        utc = dt.datetime.fromtimestamp(self.start_ns / 1e9, dt.UTC)
        self.wmm = wmm_field(np.degrees(self.lat0), np.degrees(self.lon0), self.h0, utc)
        drng = self.rng("disturbances")
        disturbances = []
        for f0, f1, count, kinds in plan.disturbances:
            disturbances += random_disturbances(f0 * dur, f1 * dur, count, s["mag"], drng, kinds)
        # no planned disturbances: the model's own (a vehicle's dashboard disturbances)
        self.mag = simulate_mag(dev, self.wmm["field_ned_T"], s["mag"], self.rng("mag"),
                                disturbances or None)
        for d in self.mag.disturbances:
            self._event(d.start_s, f"magnetic disturbance start kind={d.kind} "
                                   f"strength={d.strength:.3g}")
            self._event(d.end_s, f"magnetic disturbance end kind={d.kind}")
        self.baro = simulate_baro(dev.time_s, self.h0 - dev.pos_ned_m[:, 2], s["baro"],
                                  self.rng("baro"))
        self.environment = tuple((f0 * dur, f1 * dur, env) for f0, f1, env in plan.environment)
        for t0, _, env in self.environment:
            self._event(t0, f"environment {env}")
        # receivers report loop-smoothed velocity (PLL/FLL Doppler over the epoch): the
        # antenna's leg-swing oscillation averages out (THESIS_NOTES §4); positions stay exact
        self.antenna_vel_ned_mps = _epoch_average(dev.time_s, dev.vel_ned_mps, 1.0)
        self.fixes = simulate_gps_fixes(dev.time_s, dev.pos_ned_m, self.antenna_vel_ned_mps,
                                        self.environment, s["gps"], self.rng("gps"))
        self.fixes2 = (simulate_gps_fixes(dev.time_s, dev.pos_ned_m, self.antenna_vel_ned_mps,
                                          self.environment, s["gps2"], self.rng("gps2"))
                       if plan.second_receiver else None)
        self._run_raw()
        for t0, t1 in self.fixes.outages:
            self._event(t0, f"GPS outage start (until {t1 - t0:.0f} s later)")
            self._event(t1, "GPS outage end")
        if self.walk is not None:
            for k in np.flatnonzero(np.diff(self.walk.floor)):
                self._event(self.walk.time_s[k + 1], f"floor change to {self.walk.floor[k + 1]}")
            for t_step in self.walk.step_times_s:
                self._event(t_step, "step")
        for move in getattr(dev, "moves", ()) or ():
            self._event(move[0], f"device move {move[2]} -> {move[3]}")
        self.events.sort(key=lambda e: e.stamp_ns)

    def _geodetic(self, pos_ned_m):
        return earth.ned_to_geodetic(pos_ned_m, self.lat0, self.lon0, self.h0)

    def _run_raw(self) -> None:
        fx, dev = self.fixes, self.device
        t = fx.time_s
        pos = _interp(t, dev.time_s, dev.pos_ned_m)
        vel = _interp(t, dev.time_s, self.antenna_vel_ned_mps)
        lat, lon, h = self._geodetic(pos)
        pos_ecef = geodesy.geodetic_to_ecef(lat, lon, h)
        r_e2n = geodesy.rot_ecef_to_ned(lat, lon)
        vel_ecef = np.einsum("nji,nj->ni", r_e2n, vel)
        nav = read_ephemeris_json(datasets.path("gps_ephemeris.json"))
        self.ephemerides = nav.ephemerides
        self.iono = (nav.iono_alpha, nav.iono_beta)  # broadcast with the ephemerides
        utc = _ns(self.start_ns, t)
        env = np.zeros(len(t), int)
        for t0, t1, name in self.environment:
            env[(t >= t0) & (t < t1)] = ("open", "urban", "indoor").index(name)
        cn0_offset = np.where(env[:, None] == 1, -6.0, 0.0) * np.ones((1, 32))
        mask = np.ones((len(t), 32), bool)
        mask[env == 2] = False
        cfg = self.s["raw"]
        iono = {"iono_alpha": nav.iono_alpha, "iono_beta": nav.iono_beta}
        if self.plan.visibility == "urban-drive":
            full = simulate_raw(self.ephemerides, utc, pos_ecef, vel_ecef, self.rng("raw"), cfg,
                                visibility_mask=mask, cn0_offset_db=cn0_offset, **iono)
            mask = self._urban_visibility(full, mask)
        self.raw = simulate_raw(self.ephemerides, utc, pos_ecef, vel_ecef, self.rng("raw"), cfg,
                                visibility_mask=mask, cn0_offset_db=cn0_offset, **iono)
        counts = np.array([len(e.prn) for e in self.raw])
        self.sat_counts = counts
        if self.plan.visibility == "urban-drive":  # a fix needs four satellites
            self.fixes.valid &= counts >= 4

    def _urban_visibility(self, full, mask):
        """Visibility of the thesis's drive: segments of 5–30 s with 0–1, 2, 3 or all visible
        satellites, drawn with the fractions of time of §6.2.3."""
        rng = self.rng("visibility")
        n = len(full)
        levels = np.array([c for c, _ in URBAN_DRIVE_VISIBILITY])
        probs = np.array([p for _, p in URBAN_DRIVE_VISIBILITY])
        probs = probs / probs.sum()
        out = mask.copy()
        k = 0
        while k < n:
            length = int(rng.integers(5, 31))
            level = int(rng.choice(levels, p=probs))
            if level == 1:
                level = int(rng.integers(0, 2))
            order = rng.permutation(32) + 1
            for j in range(k, min(n, k + length)):
                visible = [p for p in order if p in set(full[j].prn.tolist())]
                keep = set(visible if level >= 99 else visible[:level])
                out[j] = False
                for p in keep:
                    out[j, p - 1] = True
            k += length
        return out

    # -- writing ---------------------------------------------------------------------------------
    def write(self, path, overwrite: bool = False) -> dict:
        counts: dict[str, int] = {}
        with RecordingWriter(path, overwrite=overwrite, flush_interval_s=None) as w:
            self._write_imu(w, counts)
            self._write_gps(w, "/gps", self.fixes, self.s["clock"], counts, raw=True)
            if self.fixes2 is not None:
                self._write_gps(w, "/gps2", self.fixes2, self.s["clock"], counts, raw=False)
            self._write_truth(w, counts)
            if self.plan.with_if:
                self._write_if(w, counts)
        return counts

    def _write_imu(self, w, counts) -> None:
        dev, imu, s = self.device, self.imu, self.s
        clock = simulate_clock(dev.time_s, s["clock"], self.rng("clock_imu"))
        stamps, logs = _ns(self.start_ns, clock.stamp_s), _ns(self.start_ns, clock.receive_s)
        w.write_columns("/imu", m.Imu, {"stamp_ns": stamps,
                                        "accel_mps2": flu_to_frd(imu.accel_frd_mps2),
                                        "gyro_radps": flu_to_frd(imu.gyro_frd_radps)}, logs)
        w.write_columns("/imu/mag", m.MagneticField,
                        {"stamp_ns": stamps, "field_T": flu_to_frd(self.mag.mag_frd_T)}, logs)
        step = max(1, int(round(s["walk"].rate_hz / s["scenario"].temperature_rate_hz)))
        w.write_columns("/imu/temperature", m.Temperature,
                        {"stamp_ns": stamps[::step],
                         "temperature_degC": imu.temperature_degc[::step]}, logs[::step])
        bclock = simulate_clock(self.baro.time_s, s["clock"], self.rng("clock_baro"))
        w.write_columns("/baro", m.FluidPressure,
                        {"stamp_ns": _ns(self.start_ns, bclock.stamp_s),
                         "pressure_Pa": self.baro.pressure_pa},
                        _ns(self.start_ns, bclock.receive_s))
        counts.update({"/imu": len(stamps), "/imu/mag": len(stamps),
                       "/imu/temperature": len(stamps[::step]), "/baro": len(self.baro.time_s)})

    def _write_gps(self, w, prefix, fx, clock_settings, counts, raw: bool) -> None:
        clock = simulate_clock(fx.time_s, replace(clock_settings, offset_max_s=0.0,
                                                  drift_ppm_std=0.0, jitter_s=0.0),
                               self.rng("clock_gps"))
        stamps, logs = _ns(self.start_ns, fx.time_s), _ns(self.start_ns, clock.receive_s)
        lat, lon, h = self._geodetic(np.nan_to_num(fx.pos_ned_m))
        n_fix = 0
        for i in range(len(fx.time_s)):
            sats = []
            if raw and i < len(self.raw):
                ep = self.raw[i]
                sats = [m.SatelliteStatus("G", int(p), float(c), float(np.degrees(e)),
                                          float(np.degrees(a) % 360), True)
                        for p, c, e, a in zip(ep.prn, ep.cn0_dbhz, ep.el_rad, ep.az_rad,
                                              strict=True)]
            valid = bool(fx.valid[i])
            quality = m.GpsQuality(int(stamps[i]), int(fx.fix_type[i]) if valid else 0,
                                   float(fx.hdop[i]), float(fx.vdop[i]), float(fx.pdop[i]),
                                   len(sats) if sats else int(fx.num_sats[i]) * valid, sats)
            if valid:
                sig_h = float(fx.sigma_h_m[i])
                cov = (sig_h**2, 0, 0, 0, sig_h**2, 0, 0, 0, (1.5 * sig_h) ** 2)
                fix = m.NavSatFix(int(stamps[i]), float(np.degrees(lat[i])),
                                  float(np.degrees(lon[i])), float(h[i]), m.FIX_GPS, cov, 1)
                v = fx.vel_ned_mps[i]
                vel = m.GpsVelocity(int(stamps[i]), (float(v[1]), float(v[0]), float(-v[2])))
                w.write(f"{prefix}/velocity", vel, int(logs[i]))
                n_fix += 1
            else:
                fix = m.NavSatFix(int(stamps[i]), float("nan"), float("nan"), float("nan"),
                                  m.FIX_NONE)
                vel = None
            w.write(f"{prefix}/fix", fix, int(logs[i]))
            w.write(f"{prefix}/quality", quality, int(logs[i]))
            if self.s["scenario"].nmea and valid:
                for sentence in encode_epoch(fix, vel, quality, geoid_sep_m=49.0):
                    w.write(f"{prefix}/nmea", m.NmeaSentence(int(stamps[i]), sentence),
                            int(logs[i]))
        counts[f"{prefix}/fix"] = len(fx.time_s)
        counts[f"{prefix}/fixes_valid"] = n_fix
        if raw:
            self._write_raw(w, counts, logs)

    def _write_raw(self, w, counts, logs) -> None:
        first = {}
        for i, ep in enumerate(self.raw):
            for p in ep.prn.tolist():
                first.setdefault(p, ep.utc_ns)
            n = len(ep.prn)
            lock = np.array([(ep.utc_ns - first[p]) / 1e9 for p in ep.prn.tolist()])
            sigma = self.s["raw"].sigma_pseudorange_m * 10 ** (
                (self.s["raw"].cn0_ref_dbhz - ep.cn0_dbhz) / 20)
            w.write("/gnss/raw", m.GnssRaw(int(ep.utc_ns), float(ep.tow_s), int(ep.week),
                                           np.full(n, ord("G"), np.uint8), ep.prn.astype(np.uint8),
                                           ["1C"] * n, ep.pseudorange_m, np.full(n, np.nan),
                                           ep.doppler_hz, ep.cn0_dbhz, lock, sigma),
                    int(logs[i]))
            code_phase = np.mod(ep.pseudorange_m / C_MPS, 1e-3) * CA_CHIPS_PER_S
            w.write("/truth/gnss", m.TruthGnss(int(ep.utc_ns), ep.prn.astype(np.uint8),
                                               ep.range_true_m, ep.doppler_sat_true_hz,
                                               ep.doppler_user_true_hz, ep.doppler_rx_clock_hz,
                                               code_phase, ep.cn0_dbhz), int(logs[i]))
        week, tow = utc_ns_to_gps(self.start_ns)
        prns = sorted({p for ep in self.raw for p in ep.prn.tolist()})
        for p in prns:
            eph = select_ephemeris(self.ephemerides, p, int(week), float(tow))
            if eph is not None:
                w.write("/gnss/ephemeris", m.Ephemeris(self.start_ns, eph), self.start_ns)
        counts["/gnss/raw"] = len(self.raw)
        counts["/gnss/ephemeris"] = len(prns)
        if self.iono[0] and self.iono[1]:
            w.write("/gnss/iono", m.GpsIono(self.start_ns, self.iono[0], self.iono[1], "sim"),
                    self.start_ns)
            counts["/gnss/iono"] = 1

    def _write_truth(self, w, counts) -> None:
        dev = self.device
        lat, lon, h = self._geodetic(dev.pos_ned_m)
        n = len(dev.time_s)
        heading = device_heading_deg(dev.quat_nb_wxyz, 60.0)
        walk_deg = np.full(n, np.nan)
        floor = np.zeros(n, np.int32)
        if self.walk is not None:
            walk_deg = wrap_deg(np.degrees(self.walk.walking_heading_rad))
            walk_deg[~self.walk.is_walking] = np.nan
            floor = self.walk.floor.astype(np.int32)
        ned = dev.pos_ned_m
        w.write_columns("/truth/state", m.TruthState, {
            "stamp_ns": _ns(self.start_ns, dev.time_s), "lat_deg": np.degrees(lat),
            "lon_deg": np.degrees(lon), "height_m": h,
            "pos_enu_m": np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2]]),
            "vel_ned_mps": dev.vel_ned_mps, "quat_wxyz_frd2ned": dev.quat_nb_wxyz,
            "heading_deg": heading, "walking_heading_deg": walk_deg, "floor": floor})
        for e in self.events:
            w.write("/truth/events", e)
        counts["/truth/state"] = n
        counts["/truth/events"] = len(self.events)

    def _write_if(self, w, counts) -> None:
        sc: ScenarioSettings = self.s["scenario"]
        t_if = sc.if_start_s
        epochs = np.array([(ep.utc_ns - self.start_ns) / 1e9 for ep in self.raw])
        i = int(np.clip(np.searchsorted(epochs, t_if), 0, len(self.raw) - 2))
        ep, nxt = self.raw[i], self.raw[i + 1]
        if len(ep.prn) == 0:
            raise UserError("no satellite visible at scenario.if_start_s")
        order = np.argsort(-ep.el_rad)[: sc.if_satellites]
        prns = ep.prn[order]
        dt_s = t_if - epochs[i]
        rate = np.array([(nxt.doppler_hz[nxt.prn == p][0] - ep.doppler_hz[ep.prn == p][0]) / (
            (nxt.utc_ns - ep.utc_ns) / 1e9) if p in nxt.prn else 0.0 for p in prns])
        doppler = ep.doppler_hz[order] + rate * dt_s
        pr = ep.pseudorange_m[order] - doppler * C_MPS / 1575.42e6 * dt_s
        cn0 = np.array(IF_CN0_DBHZ[: len(prns)], float)
        if len(prns) >= 2:
            diff = np.abs(doppler[:, None] - doppler[None, :]) + np.eye(len(prns)) * 1e9
            a, b = np.unravel_index(np.argmin(diff), diff.shape)
            cn0[a], cn0[b] = IF_CN0_DBHZ[0], IF_CROSS_WEAK_DBHZ
            others = [k for k in range(len(prns)) if k not in (a, b)]
            cn0[others] = [c for c in IF_CN0_DBHZ[1:] if c != IF_CROSS_WEAK_DBHZ][:len(others)]
        fs = sc.if_sample_rate_hz
        delay_s = np.mod(pr / C_MPS, 1e-3)
        sats = [SatelliteSignal(int(p), float(c), float(d * fs), float(f), float(r))
                for p, c, d, f, r in zip(prns, cn0, delay_s, doppler, rate, strict=True)]
        n_total = int(round(sc.if_duration_s * fs))
        block = int(round(sc.if_block_ms * 1e-3 * fs))
        samples = synthesize_if(sats, fs, n_total, self.rng("if"))
        t0_ns = int(_ns(self.start_ns, t_if))
        for k in range(0, n_total, block):
            stamp = t0_ns + int(round(k / fs * 1e9))
            w.write("/gnss/if", m.GnssIf(stamp, fs, 0.0, sc.if_format,
                                         encode_if(samples[k:k + block], sc.if_format)))
        w.write("/truth/if", m.TruthGnss(t0_ns, prns.astype(np.uint8),
                                           pr, ep.doppler_sat_true_hz[order],
                                           ep.doppler_user_true_hz[order],
                                           ep.doppler_rx_clock_hz[order],
                                           delay_s * CA_CHIPS_PER_S, cn0))
        counts["/gnss/if"] = -(-n_total // block)
