"""Stages that log what the recording holds: raw sensors, receiver fixes, the reference."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pymap3d

from estimators.frames import device_heading_deg
from navscope.pipeline import Block
from navscope.series import break_wraps, course_deg

COLORS = {"gps": (230, 80, 60), "gps2": (240, 170, 40), "truth": (40, 200, 90),
          "spp": (90, 140, 250), "pns": (200, 90, 220), "pns_constrained": (150, 150, 150),
          "hybrid": (30, 200, 220), "ins": (250, 250, 120), "loose": (120, 200, 250),
          "tight": (250, 120, 200)}


def origin_of(block: Block) -> tuple[float, float, float] | None:
    """The local ENU origin shared by every ``/world/*`` entity: the first reference position,
    else the first valid GPS fix (DESIGN.md)."""
    if "origin_lla" in block.products:
        return block.products["origin_lla"]
    origin = None
    truth = block.columns.get("/truth/state")
    if truth is not None and len(truth["stamp_ns"]):
        ok = np.isfinite(truth["lat_deg"])
        if ok.any():
            i = np.flatnonzero(ok)[0]
            origin = (truth["lat_deg"][i], truth["lon_deg"][i], truth["height_m"][i])
    if origin is None:
        for topic in ("/gps/fix", "/gps2/fix"):
            fix = block.columns.get(topic)
            if fix is not None and len(fix["stamp_ns"]):
                ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
                if ok.any():
                    i = np.flatnonzero(ok)[0]
                    origin = (fix["lat_deg"][i], fix["lon_deg"][i], fix["height_m"][i])
                    break
    block.products["origin_lla"] = origin
    return origin


def to_enu(block: Block, lat_deg, lon_deg, height_m) -> np.ndarray:
    origin = origin_of(block)
    e, n, u = pymap3d.geodetic2enu(np.asarray(lat_deg), np.asarray(lon_deg),
                                   np.asarray(height_m), *origin)
    return np.column_stack([e, n, u])


def log_track(sink, block: Block, source: str, t_ns, lat_deg, lon_deg, height_m) -> np.ndarray:
    """``/map/<source>`` GeoPoints and ``/world/<source>`` Points3D (one point per time) plus a
    static trail; returns the ENU positions."""
    enu = to_enu(block, lat_deg, lon_deg, height_m)
    color = COLORS.get(source)
    lat_lon = np.column_stack([lat_deg, lon_deg])
    sink.geopoints(f"/map/{source}", t_ns, lat_lon, color)
    sink.geotrail(f"/map/{source}/trail", lat_lon, color)
    sink.points3d(f"/world/{source}", t_ns, enu, color=color)
    sink.trail(f"/world/{source}/trail", enu, color)
    return enu


@dataclass
class SensorsSettings:
    enabled: bool = field(default=True, metadata={"doc": "log raw sensor channels"})
    decimate: int = field(default=1, metadata={"doc": "log every n-th IMU sample (1 = all)"})


class SensorsStage:
    """Raw sensor channels under ``/sensors/...`` in SI units (device frame as recorded)."""

    name = "sensors"
    Settings = SensorsSettings

    def __init__(self, settings: SensorsSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return any(block.has(t) for t in ("/imu", "/imu/mag", "/baro", "/imu/temperature"))

    def process(self, block: Block, sink) -> None:
        step = max(1, int(self.settings.decimate))
        imu = block.columns.get("/imu")
        if imu is not None and len(imu["stamp_ns"]):
            t = imu["stamp_ns"][::step]
            sink.scalars("/sensors/imu/accel_mps2", t, imu["accel_mps2"][::step], ["x", "y", "z"])
            sink.scalars("/sensors/imu/gyro_radps", t, imu["gyro_radps"][::step], ["x", "y", "z"])
        mag = block.columns.get("/imu/mag")
        if mag is not None and len(mag["stamp_ns"]):
            sink.scalars("/sensors/mag/field_uT", mag["stamp_ns"][::step],
                         mag["field_T"][::step] * 1e6, ["x", "y", "z"])
        for topic, entity in (("/imu/temperature", "/sensors/imu/temperature_degC"),
                              ("/baro/temperature", "/sensors/baro/temperature_degC")):
            temp = block.columns.get(topic)
            if temp is not None and len(temp["stamp_ns"]):
                sink.scalars(entity, temp["stamp_ns"], temp["temperature_degC"])
        baro = block.columns.get("/baro")
        if baro is not None and len(baro["stamp_ns"]):
            sink.scalars("/sensors/baro/pressure_Pa", baro["stamp_ns"], baro["pressure_Pa"])

    def finish(self, sink) -> None:
        pass


@dataclass
class GpsSettings:
    enabled: bool = field(default=True, metadata={"doc": "log receiver fixes"})
    min_speed_for_course_mps: float = field(
        default=0.5, metadata={"doc": "GPS course over ground logged only above this speed"})


class GpsStage:
    """Receiver fixes on ``/map/gps``, ``/world/gps`` (and ``gps2``), course over ground on
    ``/heading/gps``, fix quality under ``/sensors/gps``."""

    name = "gps"
    Settings = GpsSettings

    def __init__(self, settings: GpsSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return block.has("/gps/fix") or block.has("/gps2/fix")

    def process(self, block: Block, sink) -> None:
        for source in ("gps", "gps2"):
            fix = block.columns.get(f"/{source}/fix")
            if fix is None or not len(fix["stamp_ns"]):
                continue
            ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"]) & np.isfinite(fix["lon_deg"])
            if not ok.any() or origin_of(block) is None:
                continue
            log_track(sink, block, source, fix["stamp_ns"][ok], fix["lat_deg"][ok],
                      fix["lon_deg"][ok], fix["height_m"][ok])
            vel = block.columns.get(f"/{source}/velocity")
            if vel is not None and len(vel["stamp_ns"]):
                v = vel["vel_enu_mps"]
                speed = np.hypot(v[:, 0], v[:, 1])
                sink.scalars(f"/sensors/{source}/speed_mps", vel["stamp_ns"], speed)
                moving = speed >= self.settings.min_speed_for_course_mps
                t, course = break_wraps(vel["stamp_ns"][moving],
                                        course_deg(v[moving, 0], v[moving, 1]))
                sink.scalars(f"/heading/{source}" if source == "gps" else "/heading/gps2",
                             t, course)
            quality = block.messages.get(f"/{source}/quality")
            if quality:
                t = [q.stamp_ns for q in quality]
                sink.scalars(f"/sensors/{source}/hdop", t, [q.hdop for q in quality])
                sink.scalars(f"/sensors/{source}/satellites_used", t,
                             [q.num_sats_used for q in quality])

    def finish(self, sink) -> None:
        pass


@dataclass
class TruthSettings:
    enabled: bool = field(default=True, metadata={"doc": "log the reference (/truth/*)"})
    easr_threshold_deg: float = field(
        default=60.0, metadata={"doc": "EASR pitch threshold used for every heading source"})
    decimate: int = field(default=1, metadata={"doc": "log every n-th truth sample on /world"})


class TruthStage:
    """The reference (simulation truth or an imported RTK solution) as the ``truth`` source:
    ``/map/truth``, ``/world/truth``, ``/heading/truth`` (device heading through the same EASR
    function as every estimate), ``/walking/heading_truth``, ``/truth/events``."""

    name = "truth"
    Settings = TruthSettings

    def __init__(self, settings: TruthSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return block.has("/truth/state")

    def process(self, block: Block, sink) -> None:
        truth = block.columns["/truth/state"]
        if origin_of(block) is None:
            return
        step = max(1, int(self.settings.decimate))
        ok = np.isfinite(truth["lat_deg"])
        t = truth["stamp_ns"]
        sel = np.flatnonzero(ok)[::step]
        log_track(sink, block, "truth", t[sel], truth["lat_deg"][sel], truth["lon_deg"][sel],
                  truth["height_m"][sel])
        q = truth["quat_wxyz_frd2ned"]
        has_q = np.isfinite(q).all(axis=1)
        if has_q.any():
            heading = device_heading_deg(q[has_q], self.settings.easr_threshold_deg)
            sink.scalars("/heading/truth", *break_wraps(t[has_q], heading))
        walk = truth["walking_heading_deg"]
        if np.isfinite(walk).any():
            sink.scalars("/walking/heading_truth", *break_wraps(t, walk))
        events = block.messages.get("/truth/events")
        if events:
            sink.text("/truth/events", [e.stamp_ns for e in events], [e.text for e in events],
                      [e.level for e in events])

    def finish(self, sink) -> None:
        pass
