"""Where pipeline outputs go: a Rerun recording (file, spawned viewer or web server).

Every call is columnar (``send_columns``): a stage emits whole arrays per entity, never rows.
Entities and archetypes follow DESIGN.md's Rerun contract (docs/rerun-entities.md).
"""

from __future__ import annotations

import uuid

import numpy as np
import rerun as rr

from navscope import APP_ID


def _time(t_ns) -> list:
    return [rr.TimeColumn("time", timestamp=np.asarray(t_ns, np.int64).astype("datetime64[ns]"))]


class RerunSink:
    """A Rerun recording stream with the navscope conventions: application id ``navscope``,
    timeline ``time`` (UTC timestamps), automatic ``log_time`` disabled (reproducible files)."""

    def __init__(self, recording_id: str | None = None):
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id or str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)
        self.entities: set[str] = set()

    # -- sinks ---------------------------------------------------------------------------------
    def save(self, path, blueprint=None) -> None:
        """Write to an ``.rrd`` file with ``blueprint`` as its default, or — without one — send
        it at the end with :meth:`send_blueprint` (never both in one file)."""
        if blueprint is None:
            self.rec.save(str(path))
        else:
            self.rec.save(str(path), default_blueprint=blueprint)

    def spawn(self) -> None:
        self.rec.spawn()

    def send_blueprint(self, blueprint) -> None:
        """Store ``blueprint`` as the recording's default (built once the entities are known)."""
        self.rec.send_blueprint(blueprint, make_active=True, make_default=True)

    def serve(self, web_port: int = 9090) -> str:
        url = self.rec.serve_grpc()
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=url)
        return f"http://localhost:{web_port}/?url={url}"

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    # -- logging -------------------------------------------------------------------------------
    def scalars(self, entity: str, t_ns, values, names: list[str] | None = None) -> None:
        """Scalar series (N,) or (N, k) on the ``time`` timeline."""
        values = np.asarray(values, np.float64)
        if len(values) == 0:
            return
        if names:
            self.rec.log(entity, rr.SeriesLines(names=names), static=True)
        self.rec.send_columns(entity, indexes=_time(t_ns),
                              columns=rr.Scalars.columns(scalars=values))
        self.entities.add(entity)

    def points3d(self, entity: str, t_ns, xyz_m, radius: float = 0.3, color=None) -> None:
        """Exactly one point per time (a track in local ENU metres)."""
        xyz_m = np.asarray(xyz_m, np.float32)
        if len(xyz_m) == 0:
            return
        if color is not None:
            self.rec.log(entity, rr.Points3D.from_fields(radii=radius, colors=[color]),
                         static=True)
        self.rec.send_columns(entity, indexes=_time(t_ns),
                              columns=rr.Points3D.columns(positions=xyz_m))
        self.entities.add(entity)

    def trail(self, entity: str, xyz_m, color=None) -> None:
        """A static polyline of a whole track (child entity ``.../trail``)."""
        xyz_m = np.asarray(xyz_m, np.float32)
        xyz_m = xyz_m[np.isfinite(xyz_m).all(axis=1)]
        if len(xyz_m) > 1:
            self.rec.log(entity, rr.LineStrips3D([xyz_m], colors=[color] if color else None,
                                                 radii=0.1), static=True)
            self.entities.add(entity)

    def geopoints(self, entity: str, t_ns, lat_lon_deg, color=None) -> None:
        lat_lon_deg = np.asarray(lat_lon_deg, np.float64)
        if len(lat_lon_deg) == 0:
            return
        if color is not None:
            self.rec.log(entity, rr.GeoPoints.from_fields(
                colors=[color], radii=rr.Radius.ui_points(4)), static=True)
        self.rec.send_columns(entity, indexes=_time(t_ns),
                              columns=rr.GeoPoints.columns(positions=lat_lon_deg))
        self.entities.add(entity)

    def geotrail(self, entity: str, lat_lon_deg, color=None) -> None:
        """A static line of a whole track on the map (child entity ``.../trail``)."""
        lat_lon_deg = np.asarray(lat_lon_deg, np.float64)
        lat_lon_deg = lat_lon_deg[np.isfinite(lat_lon_deg).all(axis=1)]
        if len(lat_lon_deg) > 1:
            self.rec.log(entity, rr.GeoLineStrings(lat_lon=[lat_lon_deg],
                                                   colors=[color] if color else None,
                                                   radii=rr.Radius.ui_points(2)), static=True)
            self.entities.add(entity)

    def text(self, entity: str, t_ns, texts: list[str], levels: list[str]) -> None:
        """TextLog lines; lines sharing a timestamp are spread by 1 ns so that none is merged
        when the ``.rrd`` is read back as a table indexed by time."""
        if not texts:
            return
        order = np.argsort(np.asarray(t_ns, np.int64), kind="stable")
        t_ns = np.asarray(t_ns, np.int64)[order]
        texts, levels = [texts[i] for i in order], [levels[i] for i in order]
        for i in range(1, len(t_ns)):
            if t_ns[i] <= t_ns[i - 1]:
                t_ns[i] = t_ns[i - 1] + 1
        self.rec.send_columns(entity, indexes=_time(t_ns),
                              columns=rr.TextLog.columns(text=texts, level=levels))
        self.entities.add(entity)

    def metric(self, path: str, value: float) -> None:
        """A static summary figure ``/metrics/<group>/<name>`` (one overall value)."""
        self.rec.log(path, rr.Scalars(float(value)), static=True)
        self.entities.add(path)

    def tensor(self, entity: str, t_ns: int, grid, dim_names: list[str]) -> None:
        self.rec.set_time("time", timestamp=np.datetime64(int(t_ns), "ns"))
        self.rec.log(entity, rr.Tensor(np.asarray(grid), dim_names=dim_names))
        self.rec.reset_time()
        self.entities.add(entity)

    def static(self, entity: str, archetype) -> None:
        self.rec.log(entity, archetype, static=True)
        self.entities.add(entity)
