"""An in-memory sink with the :class:`navscope.sink.RerunSink` logging API, for fast stage
tests (records what a stage logs; no Rerun file)."""

from __future__ import annotations

import numpy as np

from navscope.pipeline import Pipeline
from navscope.source import load, open_recording


class CaptureSink:
    def __init__(self):
        self.series: dict[str, tuple] = {}
        self.metrics: dict[str, float] = {}
        self.texts: dict[str, list] = {}
        self.statics: dict[str, object] = {}

    def scalars(self, entity, t_ns, values, names=None):
        self.series[entity] = (np.asarray(t_ns, np.int64), np.asarray(values, float), names)

    def points3d(self, entity, t_ns, xyz_m, radius=0.3, color=None):
        self.series[entity] = (np.asarray(t_ns, np.int64), np.asarray(xyz_m, float), None)

    def geopoints(self, entity, t_ns, lat_lon_deg, color=None):
        self.series[entity] = (np.asarray(t_ns, np.int64), np.asarray(lat_lon_deg, float), None)

    def trail(self, entity, xyz_m, color=None):
        self.statics[entity] = xyz_m

    def text(self, entity, t_ns, texts, levels):
        self.texts.setdefault(entity, []).extend(zip(t_ns, texts, levels, strict=True))

    def metric(self, path, value):
        self.metrics[path] = float(value)

    def static(self, entity, archetype):
        self.statics[entity] = archetype

    def tensor(self, entity, t_ns, grid, dim_names):
        self.statics[entity] = grid

    def geotrail(self, entity, lat_lon_deg, color=None):
        self.statics[entity] = lat_lon_deg

    def __getattr__(self, name):
        """Any other logging method of the sink API (added later) is recorded as a static."""
        if name.startswith("_"):
            raise AttributeError(name)

        def record(entity, *args, **kwargs):
            self.statics[entity] = (name, args, kwargs)

        return record

    def events(self, contains: str = "") -> list[str]:
        return [t for _, t, _ in self.texts.get("/events", []) if contains in t]


def run_stages(path, stage_classes, overrides=None) -> CaptureSink:
    """Run ``stage_classes`` on the recording at ``path`` into a :class:`CaptureSink`."""
    block = load(open_recording(path))
    sink = CaptureSink()
    Pipeline(stage_classes, overrides or {}).run([block], sink)
    return sink
