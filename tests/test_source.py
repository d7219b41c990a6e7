"""navscope.source: message topics decoded lazily, drops applied before decoding."""

from __future__ import annotations

import numpy as np

from navscope import datasets
from navscope.source import Drop, LazyMessages, load, open_recording
from recorders import cdr


def test_message_topics_decode_on_first_read_with_drops_applied(monkeypatch):
    calls = []
    real = cdr.decode

    def counting(schema, payload, text=None):
        calls.append(schema)
        return real(schema, payload, text)

    monkeypatch.setattr(cdr, "decode", counting)
    rec = open_recording(datasets.default_recording())
    block = load(rec, [Drop.parse("/gnss/raw@30:60")])
    assert isinstance(block.messages, LazyMessages) and not calls
    assert "/gps/nmea" in block.messages and block.has("/gps/nmea") and not calls
    assert "/gps/nmea" in block.topics() and not calls
    raw = block.messages["/gnss/raw"]
    assert calls and set(calls) == {"navscope_msgs/msg/GnssRaw"}  # only that topic decoded
    t = (np.array([r.stamp_ns for r in raw]) - block.start_ns) / 1e9
    assert not ((t >= 30) & (t < 60)).any() and (t < 30).any() and (t >= 60).any()
    assert np.all(np.diff(t) >= 0)
    # the same messages as decoding everything up front, minus the dropped window
    full = load(open_recording(datasets.default_recording())).messages["/gnss/raw"]
    kept = [r for r in full if not 30 <= (r.stamp_ns - block.start_ns) / 1e9 < 60]
    assert [r.stamp_ns for r in kept] == [r.stamp_ns for r in raw]
    assert np.array_equal(raw[5].prn, kept[5].prn)
    assert np.array_equal(raw[5].doppler_hz, kept[5].doppler_hz)


def test_a_corrupt_fixed_layout_record_is_reported_and_the_rest_replayed(tmp_path):
    """A record of the right size with a corrupt frame_id length (the bulk decoder refuses the
    blob): the topic is decoded record by record, the bad one is left out and reported."""
    from recorders import messages as m
    from recorders.mcap_io import RecordingWriter

    path = tmp_path / "bad.mcap"
    stamps = 1_700_000_000_000_000_000 + np.arange(50, dtype=np.int64) * 10_000_000
    with RecordingWriter(path) as w:
        for k, t in enumerate(stamps):
            w.write("/imu", m.Imu(int(t), (0.0, 0.0, -9.8 + k), (0.0, 0.0, 0.0)))
            if k == 20:
                cid, _, fid = w._channel("/imu", m.Imu, None)
                good = cdr.encode(m.Imu(int(t) + 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), fid)
                bad = good[:12] + (10_000).to_bytes(4, "little") + good[16:]
                w._add(cid, int(t) + 1, int(t) + 1, bad)
    rec = open_recording(path)
    block = load(rec)
    imu = block.columns["/imu"]
    assert np.array_equal(imu["stamp_ns"], stamps)
    np.testing.assert_array_equal(imu["accel_mps2"][:, 2], -9.8 + np.arange(50))
    assert [d.reason for d in rec.damage] == ["1 undecodable messages on /imu"]


def test_undecodable_message_records_are_counted_per_topic(tmp_path):
    """Variable-size records that do not decode are left out and counted once per topic; the
    others of the topic are decoded (the direct decoders) exactly as written."""
    from recorders import messages as m
    from recorders.mcap_io import RecordingWriter

    path = tmp_path / "bad_events.mcap"
    t0 = 1_700_000_000_000_000_000
    with RecordingWriter(path) as w:
        for k in range(10):
            w.write("/truth/events", m.TextEvent(t0 + k, "INFO", f"event {k}"))
            w.write("/imu", m.Imu(t0 + k, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0)))
            if k in (3, 7):
                cid, _, fid = w._channel("/truth/events", m.TextEvent, None)
                good = cdr.encode(m.TextEvent(t0 + k, "INFO", "lost"), fid)
                w._add(cid, t0 + k, t0 + k, good[:-5] + b"\xff" + good[-4:])  # not UTF-8
    rec = open_recording(path)
    block = load(rec)
    assert block.messages.nonempty("/truth/events") and not rec.damage
    events = block.messages["/truth/events"]
    assert [e.text for e in events] == [f"event {k}" for k in range(10)]
    assert [d.reason for d in rec.damage] == ["2 undecodable messages on /truth/events"]
