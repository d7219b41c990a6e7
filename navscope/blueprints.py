"""The blueprints stored in every ``.rrd`` (DESIGN.md): overview, attitude, pedestrian,
acquisition, vehicle.

Any blueprint can be chosen for any recording (``--blueprint NAME``); views without data stay
empty. Each has a ``TimePanel`` on the ``time`` timeline; the blueprint and selection panels start
collapsed so the views get the screen. A blueprint is built after the replay when the logged
entities are known (``entities``), so the acquisition grid shows one search matrix per PRN that
was searched; without ``entities`` (live mode) it uses the generic layout.
"""

from __future__ import annotations

import re

import rerun.blueprint as rrb

NAMES = ("overview", "attitude", "pedestrian", "acquisition", "vehicle")

HEADING_AXIS = rrb.ScalarAxis(range=(-180.0, 180.0))
# whole recording on every time axis (not the range around the playback cursor)
WHOLE = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                              end=rrb.TimeRangeBoundary.infinite()))
TOP_DOWN = rrb.EyeControls3D(kind="Orbital", position=(0.0, -1.0, 400.0),
                             look_target=(0.0, 0.0, 0.0), eye_up=(0.0, 1.0, 0.0))


def _panels(*parts) -> rrb.Blueprint:
    return rrb.Blueprint(
        *parts,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="time", state="collapsed", play_state="following"),
    )


def _map(name="map (tiles need a network)"):
    return rrb.MapView(name=name, origin="/map", zoom=17)


def _tracks(name="tracks, local ENU (m), seen from above"):
    return rrb.Spatial3DView(name=name, origin="/world", eye_controls=TOP_DOWN)


def _events():
    return rrb.TextLogView(name="events", origin="/events")


def _series(name, *contents, axis=None):
    kw = {"axis_y": axis} if axis is not None else {}
    return rrb.TimeSeriesView(name=name, origin="/", contents=list(contents), axis_x=WHOLE, **kw)


def _metrics():
    return rrb.DataframeView(name="metrics (one value each)", origin="/metrics")


def overview(entities=None) -> rrb.Blueprint:
    return _panels(rrb.Horizontal(
        rrb.Vertical(_map(), _tracks(), row_shares=[1, 1]),
        rrb.Vertical(
            _series("heading sources (deg)", "/heading/**", axis=HEADING_AXIS),
            rrb.Tabs(
                _series("specific force (m/s²)", "/sensors/imu/accel_mps2"),
                _series("angular rate (rad/s)", "/sensors/imu/gyro_radps"),
                _series("magnetic field (µT)", "/sensors/mag/**"),
                _series("pressure (Pa)", "/sensors/baro/pressure_Pa"),
                _series("GPS quality", "/sensors/gps/**", "/sensors/gps2/**"),
            ),
            _events(),
            row_shares=[2, 2, 1],
        ),
        column_shares=[3, 2],
    ))


def attitude(entities=None) -> rrb.Blueprint:
    return _panels(rrb.Vertical(
        _series("device heading, every source (deg)", "/heading/**", axis=HEADING_AXIS),
        rrb.Horizontal(
            _series("Euler raw: roll, pitch, yaw (deg)", "/attitude/euler_raw"),
            _series("Euler after EASR (deg)", "/attitude/euler_easr"),
            _series("filter internals", "/attitude/filter/**"),
        ),
        rrb.Horizontal(
            _series("magnetic field (µT)", "/sensors/mag/**", "/attitude/mag/**"),
            rrb.Spatial3DView(name="device frame", origin="/world",
                              contents=["/world/device/**"]),
            rrb.Vertical(_events(), _metrics()),
        ),
        row_shares=[3, 2, 2],
    ))


def pedestrian(entities=None) -> rrb.Blueprint:
    return _panels(rrb.Horizontal(
        rrb.Vertical(_map(), _tracks("PNS vs GPS vs truth, local ENU (m)")),
        rrb.Vertical(
            rrb.Tabs(
                _series("speed (m/s)", "/pns/speed_mps", "/sensors/gps/speed_mps",
                        "/hybrid/speed_mps"),
                _series("speed-model features", "/pns/features/**"),
                _series("steps", "/pns/steps/**"),
            ),
            _series("walking direction (deg)", "/walking/**", axis=HEADING_AXIS),
            _series("2-D error (m)", "/errors/**"),
            rrb.Horizontal(_events(), _metrics()),
        ),
        column_shares=[1, 1],
    ))


def _prns(entities, suffix="search"):
    pattern = re.compile(rf"^/acquisition/prn(\d\d)/{suffix}$")
    return sorted({m.group(1) for e in entities or () if (m := pattern.match(e))})


def _tensor(origin, name):
    return rrb.TensorView(name=name, origin=origin, view_fit="fill",
                          scalar_mapping=rrb.TensorScalarMapping(colormap="turbo"))


def acquisition(entities=None) -> rrb.Blueprint:
    prns = _prns(entities)
    aided = set(_prns(entities, "search_aided"))
    if prns:
        cells = []
        for prn in prns:
            unaided = _tensor(f"/acquisition/prn{prn}/search", f"PRN {int(prn)}")
            cells.append(rrb.Horizontal(unaided, _tensor(f"/acquisition/prn{prn}/search_aided",
                                                         f"PRN {int(prn)} aided"))
                         if prn in aided else unaided)
        grid = rrb.Grid(*cells, grid_columns=min(4, len(cells)))
    else:
        grid = rrb.Grid(_tensor("/acquisition", "search matrices (doppler × code phase)"))
    return _panels(rrb.Vertical(
        grid,
        rrb.Horizontal(
            _series("Doppler and code profiles through the peak", "/acquisition/**"),
            rrb.BarChartView(name="C/N0 (dB-Hz)", origin="/acquisition/cn0_dbhz"),
            rrb.Vertical(_events(), _metrics()),
        ),
        row_shares=[3, 1],
    ))


def vehicle(entities=None) -> rrb.Blueprint:
    return _panels(rrb.Horizontal(
        rrb.Vertical(_map(), _tracks("vehicle tracks, local ENU (m)")),
        rrb.Vertical(
            _series("along-track speed (m/s)", "/vehicle/along_track_speed_mps/**",
                    "/vehicle/speed/**"),
            rrb.Tabs(
                _series("satellites used / geometry criterion", "/vehicle/satellites_used",
                        "/vehicle/geometry_ok"),
                _series("vertical profile (m)", "/vehicle/height/**", "/baro/height_m/**"),
                _series("heading (deg)", "/heading/**", axis=HEADING_AXIS),
            ),
            _series("horizontal error (m)", "/errors/**"),
            rrb.Horizontal(_events(), _metrics()),
        ),
    ))


def get(name: str, entities: set[str] | None = None) -> rrb.Blueprint:
    from navscope.errors import UserError

    if name not in NAMES:
        raise UserError(f"unknown blueprint {name!r} (choose from {', '.join(NAMES)})")
    return globals()[name](entities)
