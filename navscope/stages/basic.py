"""Stages that log what the recording holds: raw sensors, receiver fixes, the reference."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pymap3d

from estimators.frames import device_heading_deg
from navscope.pipeline import Block
from navscope.series import break_wraps, break_wraps_continued, course_deg

COLORS = {"gps": (230, 80, 60), "gps2": (240, 170, 40), "truth": (40, 200, 90),
          "spp": (90, 140, 250), "pns": (200, 90, 220), "pns_constrained": (150, 150, 150),
          "hybrid": (30, 200, 220),
          "hybrid_forward": (20, 120, 140), "ins": (250, 250, 120), "loose": (120, 200, 250),
          "tight": (250, 120, 200), "hybrid_live": (255, 200, 0)}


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


def log_track(sink, block: Block, source: str, t_ns, lat_deg, lon_deg, height_m,
              trail_lla=None) -> np.ndarray:
    """``/map/<source>`` GeoPoints and ``/world/<source>`` Points3D (one point per time) plus a
    static trail; returns the ENU positions.

    ``trail_lla``: (lat, lon, height) of the trail when it is not these points (live windows log
    the whole track so far), or ``()`` for no trail this time."""
    enu = to_enu(block, lat_deg, lon_deg, height_m)
    color = COLORS.get(source)
    lat_lon = np.column_stack([lat_deg, lon_deg])
    sink.geopoints(f"/map/{source}", t_ns, lat_lon, color)
    if trail_lla is None:
        sink.geotrail(f"/map/{source}/trail", lat_lon, color)
    elif len(trail_lla):
        sink.geotrail(f"/map/{source}/trail", np.column_stack(trail_lla[:2]), color)
    sink.points3d(f"/world/{source}", t_ns, enu, color=color)
    if trail_lla is None:
        sink.trail(f"/world/{source}/trail", enu, color)
    elif len(trail_lla):
        sink.trail(f"/world/{source}/trail", to_enu(block, *trail_lla), color)
    return enu


@dataclass
class SensorsSettings:
    enabled: bool = field(default=True, metadata={"doc": "log raw sensor channels"})
    decimate: int = field(default=1, metadata={"doc": "log every n-th IMU sample (1 = all)"})


class SensorsStage:
    """Raw sensor channels under ``/sensors/...`` in SI units (device frame as recorded).

    Works on one block (replay) or on consecutive short windows (``navscope record`` live view):
    the decimation phase carries over from one block to the next."""

    name = "sensors"
    Settings = SensorsSettings

    def __init__(self, settings: SensorsSettings):
        self.settings = settings
        self._seen: dict[str, int] = {}  # samples of each decimated topic in earlier blocks

    def wants(self, block: Block) -> bool:
        return any(block.has(t) for t in ("/imu", "/imu/mag", "/baro", "/imu/temperature"))

    def _every(self, topic: str, n: int) -> slice:
        """Every n-th sample counted from the first sample of the first block."""
        step = max(1, int(self.settings.decimate))
        seen = self._seen.get(topic, 0)
        self._seen[topic] = seen + n
        return slice((-seen) % step, None, step)

    def process(self, block: Block, sink) -> None:
        imu = block.columns.get("/imu")
        if imu is not None and len(imu["stamp_ns"]):
            sel = self._every("/imu", len(imu["stamp_ns"]))
            t = imu["stamp_ns"][sel]
            sink.scalars("/sensors/imu/accel_mps2", t, imu["accel_mps2"][sel], ["x", "y", "z"])
            sink.scalars("/sensors/imu/gyro_radps", t, imu["gyro_radps"][sel], ["x", "y", "z"])
        mag = block.columns.get("/imu/mag")
        if mag is not None and len(mag["stamp_ns"]):
            sel = self._every("/imu/mag", len(mag["stamp_ns"]))
            sink.scalars("/sensors/mag/field_uT", mag["stamp_ns"][sel],
                         mag["field_T"][sel] * 1e6, ["x", "y", "z"])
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
    ``/heading/gps``, fix quality under ``/sensors/gps``.

    Works on one block (replay) or on consecutive short windows (live view): the static trails
    hold the whole track so far, a course wrap between two windows is broken as within one, and
    speed and quality that come before a receiver's first valid fix are held until it comes.
    With ``live`` set (live view) a window with only speed or quality is processed too, and a
    trail is re-sent only when its track grew by 5 % or after ``TRAIL_EVERY_S`` of device time
    (bounded cost on long recordings), and completely at ``finish``."""

    name = "gps"
    Settings = GpsSettings
    TRAIL_EVERY_S = 10.0
    MAX_HELD = 3000  # live windows of speed/quality held before a first fix (oldest dropped)

    def __init__(self, settings: GpsSettings):
        self.settings = settings
        self.live = False
        self._track: dict[str, list[tuple]] = {}  # source -> [(lat, lon, height) per block]
        self._trail_sent: dict[str, tuple[int, int]] = {}  # source -> (points, last stamp_ns)
        self._last_course: dict[str, tuple[int, float]] = {}
        self._held: dict[str, list[tuple]] = {}  # velocity, quality before the first valid fix
        self._origin = None

    def wants(self, block: Block) -> bool:
        more = ("/gps/velocity", "/gps/quality", "/gps2/velocity", "/gps2/quality")
        return block.has("/gps/fix") or block.has("/gps2/fix") or (
            self.live and any(block.has(t) for t in more))

    def process(self, block: Block, sink) -> None:
        for source in ("gps", "gps2"):
            fix = block.columns.get(f"/{source}/fix")
            if fix is not None and len(fix["stamp_ns"]):
                ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"]) & \
                    np.isfinite(fix["lon_deg"])
                if ok.any() and origin_of(block) is not None:
                    self._log_fixes(sink, block, source, fix["stamp_ns"][ok],
                                    fix["lat_deg"][ok], fix["lon_deg"][ok], fix["height_m"][ok])
            vel = block.columns.get(f"/{source}/velocity")
            quality = block.messages.get(f"/{source}/quality")
            if source not in self._track:  # no valid fix yet: held until one comes (live)
                if (vel is not None and len(vel["stamp_ns"])) or quality:
                    held = self._held.setdefault(source, [])
                    held.append((vel, quality))
                    del held[:-self.MAX_HELD]
                continue
            for held_vel, held_quality in [*self._held.pop(source, []), (vel, quality)]:
                self._log_motion(sink, source, held_vel, held_quality)

    def _log_motion(self, sink, source: str, vel, quality) -> None:
        """Speed, course and fix quality, logged only for a receiver with valid fixes."""
        if vel is not None and len(vel["stamp_ns"]):
            v = vel["vel_enu_mps"]
            speed = np.hypot(v[:, 0], v[:, 1])
            sink.scalars(f"/sensors/{source}/speed_mps", vel["stamp_ns"], speed)
            moving = speed >= self.settings.min_speed_for_course_mps
            t, course = self._course(source, vel["stamp_ns"][moving],
                                     course_deg(v[moving, 0], v[moving, 1]))
            sink.scalars(f"/heading/{source}" if source == "gps" else "/heading/gps2", t, course)
        if quality:
            t = [q.stamp_ns for q in quality]
            sink.scalars(f"/sensors/{source}/hdop", t, [q.hdop for q in quality])
            sink.scalars(f"/sensors/{source}/satellites_used", t,
                         [q.num_sats_used for q in quality])

    def _log_fixes(self, sink, block, source, t_ns, lat_deg, lon_deg, height_m) -> None:
        self._origin = origin_of(block)
        track = self._track.setdefault(source, [])
        track.append((lat_deg, lon_deg, height_m))
        trail = None
        if len(track) > 1 or self.live:
            trail = self._trail_lla(source) if self._trail_due(source, int(t_ns[-1])) else ()
        log_track(sink, block, source, t_ns, lat_deg, lon_deg, height_m, trail_lla=trail)

    def _trail_lla(self, source: str) -> tuple:
        return tuple(np.concatenate([part[k] for part in self._track[source]]) for k in range(3))

    def _trail_due(self, source: str, last_ns: int) -> bool:
        n = sum(len(part[0]) for part in self._track[source])
        sent_n, sent_ns = self._trail_sent.get(source, (0, None))
        due = (not self.live or sent_ns is None or n >= 1.05 * sent_n
               or last_ns - sent_ns >= self.TRAIL_EVERY_S * 1e9)
        if due:
            self._trail_sent[source] = (n, last_ns)
        return due

    def _course(self, source: str, t_ns, course):
        """``break_wraps`` continued across blocks (the previous block's last course first)."""
        t, c, self._last_course[source] = break_wraps_continued(
            self._last_course.get(source), t_ns, course)
        return t, c

    def finish(self, sink) -> None:
        """Live view: the complete trail of every receiver whose last one was withheld."""
        for source, track in self._track.items():
            n = sum(len(part[0]) for part in track)
            if self._trail_sent.get(source, (n,))[0] != n:
                lat, lon, h = self._trail_lla(source)
                block = Block(start_ns=0, products={"origin_lla": self._origin})
                color = COLORS.get(source)
                sink.geotrail(f"/map/{source}/trail", np.column_stack([lat, lon]), color)
                sink.trail(f"/world/{source}/trail", to_enu(block, lat, lon, h), color)
                self._trail_sent[source] = (n, None)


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
