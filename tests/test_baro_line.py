"""Stand-alone barometer line protocol."""

from __future__ import annotations

import pytest

from recorders import baro_line


def test_default_pattern_split_across_reads():
    p = baro_line.BaroLineParser()
    out = p.feed(b"P=101325.12,T=21.5\r\nP=1013", 7) + p.feed(b"00.5\n", 8)
    assert [(type(m).__name__, m.stamp_ns) for m in out] == [
        ("FluidPressure", 7), ("Temperature", 7), ("FluidPressure", 8)]
    assert out[0].pressure_Pa == 101325.12 and out[1].temperature_degC == 21.5
    assert out[2].pressure_Pa == 101300.5


def test_custom_pattern_hpa_garbage_and_checksum():
    p = baro_line.BaroLineParser(pattern=r"press:(?P<p>[\d.]+)hPa temp:(?P<t>[-\d.]+)",
                                 pressure_scale_to_Pa=100.0)
    out = p.feed(b"press:1013.25hPa temp:-3.5\nhello\npress:5hPa temp:1\n")
    assert out[0].pressure_Pa == pytest.approx(101325.0) and out[1].temperature_degC == -3.5
    assert p.stats.unparsed == 1 and p.stats.out_of_range == 1 and p.stats.samples == 1
    q = baro_line.BaroLineParser()
    assert q.feed(b"$P=100000.00*00\n") == [] and q.stats.bad_checksum == 1
    assert q.feed(b"$P=100000.00*42\n")[0].pressure_Pa == 100000.0
    with pytest.raises(ValueError):
        baro_line.BaroLineParser(pattern=r"(?P<x>\d+)")


def test_encode_round_trip():
    p = baro_line.BaroLineParser()
    out = p.feed(baro_line.encode_line(99876.54, 12.25), 3)
    assert out[0].pressure_Pa == 99876.54 and out[1].temperature_degC == 12.25
