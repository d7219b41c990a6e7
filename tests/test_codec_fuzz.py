"""Property tests for every parser: arbitrary bytes never raise or hang, valid frames embedded in
garbage are recovered, encoders round-trip."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from recorders import baro_line, nmea, ubx, xsens

FAST = settings(max_examples=60, deadline=None)
garbage = st.binary(max_size=300)
chunks = st.lists(st.integers(1, 64), min_size=1, max_size=8)


def _feed_in_chunks(parser, data, sizes):
    out, i, k = [], 0, 0
    while i < len(data):
        n = sizes[k % len(sizes)]
        out += parser.feed(data[i : i + n])
        i, k = i + n, k + 1
    return out


@FAST
@given(garbage)
def test_parsers_never_raise(data):
    xp = xsens.XbusParser()
    frames = xp.feed(data) + xp.finish()
    assert xp.stats.bytes_in == len(data)
    for f in frames:
        xsens.decode_mtdata2(f.payload)
    xsens.decode_mtdata2(data)
    xsens.decode_mtdata(data, 0x0807, 0x0001)
    nmea.NmeaLineParser().feed(data)
    mp = ubx.MixedStreamParser()
    dec = ubx.UbxDecoder(nmea_fixes=True)
    for item in mp.feed(data) + mp.finish():
        dec.feed(item)
    dec.flush()
    baro_line.BaroLineParser().feed(data)


mtdata2_packets = st.builds(
    xsens.MtData2Packet,
    packet_counter=st.integers(0, 65535),
    sample_time_fine=st.integers(0, 2**32 - 1),
    acceleration_mps2=st.tuples(*[st.floats(-100, 100)] * 3),
    rate_of_turn_radps=st.tuples(*[st.floats(-30, 30)] * 3),
    baro_pressure_Pa=st.one_of(st.none(), st.integers(0, 2**32 - 1)),
)


@FAST
@given(mtdata2_packets, garbage, garbage, chunks,
       st.sampled_from([0, 1, 2, 3]), st.sampled_from([0, 4, 8]))
def test_xsens_frame_recovered_from_garbage(pkt, pre, post, sizes, prec, coord):
    frame = xsens.build_mtdata2(pkt, precision=prec, coord=coord)
    p = xsens.XbusParser()
    got = _feed_in_chunks(p, pre + frame + post, sizes) + p.finish()
    payloads = [f.payload for f in got if f.mid == xsens.MID_MTDATA2]
    assert frame[4:-1] in payloads
    dec = xsens.decode_mtdata2(frame[4:-1])
    assert dec.packet_counter == pkt.packet_counter and dec.bad_items == 0
    tol = 1e-3 if prec == 1 else 1e-4
    assert all(abs(a - b) <= tol * max(1.0, abs(b))
               for a, b in zip(dec.acceleration_mps2, pkt.acceleration_mps2, strict=False))


sentences = st.builds(
    lambda t, lat, lon, n: nmea.encode_sentence(
        f"GPGGA,{t:06d}.00,{lat:09.4f},N,{lon:010.4f},E,1,{n:02d},1.0,10.0,M,0.0,M,,"),
    st.integers(0, 235959), st.floats(0, 8959), st.floats(0, 17959), st.integers(0, 12))


@FAST
@given(sentences, garbage, chunks)
def test_nmea_sentence_recovered_from_garbage(sentence, pre, sizes):
    data = pre + b"\r\n" + sentence.encode() + b"\r\n" + pre
    assert sentence in _feed_in_chunks(nmea.NmeaLineParser(), data, sizes)
    mp = ubx.MixedStreamParser()
    assert sentence in _feed_in_chunks(mp, data, sizes) + mp.finish()


@FAST
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=200), garbage, garbage,
       chunks)
def test_ubx_frame_recovered_from_garbage(cls, mid, payload, pre, post, sizes):
    frame = ubx.build_ubx(cls, mid, payload)
    mp = ubx.MixedStreamParser()
    items = _feed_in_chunks(mp, pre + frame + post, sizes) + mp.finish()
    assert ubx.UbxFrame(cls, mid, payload) in items


@FAST
@given(st.floats(1000, 120000), st.one_of(st.none(), st.floats(-40, 85)), garbage)
def test_baro_round_trip(p, t, pre):
    parser = baro_line.BaroLineParser()
    out = parser.feed(pre.replace(b"\n", b"").replace(b"\r", b"") + b"\n"
                      + baro_line.encode_line(p, t), 5)
    press = [m for m in out if type(m).__name__ == "FluidPressure"]
    assert abs(press[-1].pressure_Pa - round(p, 2)) < 1e-6
