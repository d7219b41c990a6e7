"""Reference geomagnetic field from the World Magnetic Model (pygeomag's WMM coefficients)."""

from __future__ import annotations

import datetime as dt
from functools import cache

import numpy as np

_EPOCHS = (2010, 2015, 2020, 2025)


@cache
def _model(epoch: int):
    from pygeomag import GeoMag

    return GeoMag(coefficients_file=f"wmm/WMM_{epoch}.COF")


def wmm_field(lat_deg: float, lon_deg: float, height_m: float, utc: dt.datetime) -> dict:
    """Field at a place and time: ``field_ned_T`` (3,), ``declination_deg``, ``dip_deg``,
    ``total_T``. The WMM epoch is chosen from the date (2010–2029 supported)."""
    year = utc.year + (utc.timetuple().tm_yday - 1) / 365.25
    epoch = max(e for e in _EPOCHS if e <= max(year, _EPOCHS[0]))
    year = min(max(year, epoch), epoch + 4.999)
    r = _model(epoch).calculate(glat=lat_deg, glon=lon_deg, alt=height_m / 1000.0, time=year)
    return {"field_ned_T": np.array([r.x, r.y, r.z]) * 1e-9, "declination_deg": float(r.d),
            "dip_deg": float(r.i), "total_T": float(r.f) * 1e-9}
