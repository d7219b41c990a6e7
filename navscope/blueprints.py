"""The blueprints stored in every ``.rrd`` (DESIGN.md): overview, attitude, pedestrian,
acquisition, vehicle. Any blueprint can be chosen for any recording; views without data stay
empty. Each has a ``TimePanel`` on the ``time`` timeline."""

from __future__ import annotations

import rerun.blueprint as rrb

NAMES = ("overview", "attitude", "pedestrian", "acquisition", "vehicle")

HEADING_RANGE = rrb.ScalarAxis(range=(-180.0, 180.0))


def _tracks(name="tracks"):
    return rrb.Spatial3DView(name=f"{name} (local ENU, m)", origin="/world")


def _map():
    return rrb.MapView(name="map", origin="/map", zoom=16)


def _events():
    return rrb.TextLogView(name="events", origin="/events")


def _metrics():
    return rrb.DataframeView(name="metrics", origin="/metrics")


def overview() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(_map(), _tracks()),
            rrb.Vertical(
                rrb.TimeSeriesView(name="heading (deg)", origin="/heading", axis_y=HEADING_RANGE),
                rrb.TimeSeriesView(name="sensors", origin="/sensors"),
                _events(),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="time"),
        collapse_panels=False,
    )


def attitude() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(name="heading sources (deg)", origin="/heading",
                               axis_y=HEADING_RANGE),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Euler raw (deg)", origin="/attitude/euler_raw"),
                rrb.TimeSeriesView(name="Euler EASR (deg)", origin="/attitude/euler_easr"),
                rrb.TimeSeriesView(name="attitude internals", origin="/attitude/filter"),
            ),
            rrb.Horizontal(_events(), _metrics()),
            row_shares=[3, 2, 1],
        ),
        rrb.TimePanel(timeline="time"),
    )


def pedestrian() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(_map(), _tracks("PNS vs GPS vs truth")),
            rrb.Vertical(
                rrb.TimeSeriesView(name="speed model features", origin="/pns/features"),
                rrb.TimeSeriesView(name="walking heading (deg)", origin="/walking",
                                   axis_y=HEADING_RANGE),
                rrb.TimeSeriesView(name="2-D error (m)", origin="/errors"),
                _events(),
            ),
        ),
        rrb.TimePanel(timeline="time"),
    )


def acquisition() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Grid(rrb.TensorView(name="search matrices", origin="/acquisition", view_fit="fill",
                                    scalar_mapping=rrb.TensorScalarMapping(colormap="turbo"))),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="profiles", origin="/acquisition"),
                rrb.BarChartView(name="C/N0 (dB-Hz)", origin="/acquisition/cn0_dbhz"),
                _metrics(),
            ),
            row_shares=[3, 1],
        ),
        rrb.TimePanel(timeline="time"),
    )


def vehicle() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(_map(), _tracks("vehicle tracks")),
            rrb.Vertical(
                rrb.TimeSeriesView(name="along-track speed (m/s)", origin="/vehicle"),
                rrb.TimeSeriesView(name="heading (deg)", origin="/heading", axis_y=HEADING_RANGE),
                _events(),
            ),
        ),
        rrb.TimePanel(timeline="time"),
    )


def get(name: str) -> rrb.Blueprint:
    from navscope.errors import UserError

    if name not in NAMES:
        raise UserError(f"unknown blueprint {name!r} (choose from {', '.join(NAMES)})")
    return globals()[name]()
