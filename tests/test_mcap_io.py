"""MCAP writer and recovering reader: round trips, bulk decode, damaged files."""

import mcap.reader
import numpy as np
import pytest

from recorders import cdr
from recorders import messages as m
from recorders.mcap_io import Damage, NotMcapError, Recording, RecordingWriter, topic_matches
from tests.recordings import sample_messages, write_circle_recording


def test_every_topic_round_trips(tmp_path):
    path = tmp_path / "all.mcap"
    msgs = sample_messages()
    with RecordingWriter(path) as w:
        for topic, msg in msgs:
            w.write(topic, msg)
    rec = Recording(path)
    assert rec.finished and not rec.damage
    got = rec.read_messages()
    assert sorted(t for t, _, _ in got) == sorted(t for t, _ in msgs)
    by_topic = {}
    for topic, _, msg in got:
        by_topic.setdefault(topic, []).append(msg)
    for topic, msg in msgs:
        decoded = by_topic[topic].pop(0)
        for name in msg.__dataclass_fields__:
            a, b = getattr(msg, name), getattr(decoded, name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b, (topic, name)
    # the standard reader agrees (the file is valid MCAP)
    with open(path, "rb") as f:
        assert sum(1 for _ in mcap.reader.make_reader(f).iter_messages()) == len(msgs)


def test_bulk_columns_and_device_time_order(tmp_path):
    path = tmp_path / "c.mcap"
    written = write_circle_recording(path, duration_s=20.0)
    cols = Recording(path).read_columns("/imu")
    np.testing.assert_array_equal(cols["stamp_ns"], written["imu"]["stamp_ns"])
    np.testing.assert_array_equal(cols["accel_mps2"], written["imu"]["accel_mps2"])
    truth = Recording(path).read_columns("/truth/state")
    np.testing.assert_array_equal(truth["quat_wxyz_frd2ned"],
                                  written["truth"]["quat_wxyz_frd2ned"])
    # messages written out of device-time order come back sorted
    path2 = tmp_path / "o.mcap"
    with RecordingWriter(path2) as w:
        for stamp in (3, 1, 2):
            w.write("/baro", m.FluidPressure(stamp, float(stamp)), log_time_ns=10)
    assert list(Recording(path2).read_columns("/baro")["stamp_ns"]) == [1, 2, 3]


def _imu_file(tmp_path, n=20000, finish=True):
    path = tmp_path / "imu.mcap"
    stamps = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    cols = {"stamp_ns": stamps, "accel_mps2": np.random.default_rng(1).normal(size=(n, 3)),
            "gyro_radps": np.zeros((n, 3))}
    w = RecordingWriter(path, flush_interval_s=None)
    w.write_columns("/imu", m.Imu, cols)
    if finish:
        w.close()
    else:
        w.flush()  # a killed recorder: flushed chunks on disk, no summary, no footer
    return path, cols


def test_truncated_mid_chunk_recovers_everything_before(tmp_path):
    path, cols = _imu_file(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = Recording(cut)
    got = rec.read_columns("/imu")
    n = len(got["stamp_ns"])
    assert 0.4 * 20000 < n < 0.6 * 20000
    np.testing.assert_array_equal(got["accel_mps2"], cols["accel_mps2"][:n])  # a clean prefix
    assert rec.damage and not rec.finished


def test_zeroed_first_chunk_keeps_the_rest(tmp_path):
    path, cols = _imu_file(tmp_path)
    data = bytearray(path.read_bytes())
    data[100:3000] = bytes(2900)  # inside the first chunk, which also held the definitions
    bad = tmp_path / "zero.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    assert "/imu" in rec.topics()  # definitions recovered from a later chunk
    got = rec.read_columns("/imu")
    assert 0 < len(got["stamp_ns"]) < 20000
    idx = np.searchsorted(cols["stamp_ns"], got["stamp_ns"])
    np.testing.assert_array_equal(got["accel_mps2"], cols["accel_mps2"][idx])  # no wrong values
    assert any("chunk" in d.reason for d in rec.damage)


def test_zeroed_chunk_header_resynchronises(tmp_path):
    path, cols = _imu_file(tmp_path)
    data = bytearray(path.read_bytes())
    data[8:60] = bytes(52)  # the first chunk's record header itself
    bad = tmp_path / "hdr.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    got = rec.read_columns("/imu")
    assert 15000 < len(got["stamp_ns"]) < 20000
    assert rec.damage


def test_no_footer_reads_all_flushed(tmp_path):
    path, cols = _imu_file(tmp_path, finish=False)
    with pytest.raises(Exception):  # noqa: B017 - the standard reader cannot open it
        with open(path, "rb") as f:
            list(mcap.reader.make_reader(f).iter_messages())
    rec = Recording(path)
    got = rec.read_columns("/imu")
    assert len(got["stamp_ns"]) == 20000 and not rec.finished


def test_wrong_magic(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(NotMcapError):
        Recording(bad)


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / "a.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        RecordingWriter(path)
    assert path.read_bytes() == b"precious"


@pytest.mark.parametrize("pattern,topic,expected", [
    ("/gps/**", "/gps/fix", True), ("/gps/**", "/gps", True), ("/gps/**", "/gps2/fix", False),
    ("/gnss/*", "/gnss/raw", True), ("/gnss/*", "/gnss/raw/x", False), ("/imu", "/imu", True),
    ("/imu", "/imu/mag", False), ("/**", "/a/b/c", True), ("/gps?/fix", "/gps2/fix", True),
])
def test_topic_globs(pattern, topic, expected):
    assert topic_matches(topic, pattern) is expected


def _reference_read_raw(rec):
    """The record walk of the previous pure-Python reader (MCAP spec: opcode u8, length u64,
    body), kept as the reference for the compiled one: {topic: (payloads, log times)} and the
    damage it reports."""
    from recorders.mcap_io import _KNOWN_OPS

    out, orphans = {}, {}
    rec.damage[:] = [d for d in rec.damage if not d.reason.startswith("damaged chunk")]
    for chunk in rec._chunks:  # chunk damage found again, in chunk order, after the top level
        data = rec._decompress(chunk)
        pos, end = 0, len(data)
        while pos + 9 <= end:
            op, length = data[pos], int.from_bytes(data[pos + 1: pos + 9], "little")
            if op not in _KNOWN_OPS or pos + 9 + length > end:
                rec._note_chunk_damage(chunk, pos)
                break
            off = pos + 9
            if op == 0x05:
                cid = int.from_bytes(data[off: off + 2], "little")
                info = rec.channels.get(cid)
                if info is None:
                    orphans[cid] = orphans.get(cid, 0) + 1
                else:
                    p, t = out.setdefault(info.topic, ([], []))
                    t.append(int.from_bytes(data[off + 6: off + 14], "little"))
                    p.append(data[off + 22: off + length])
            pos += 9 + length
    damage = [str(d) for d in rec.damage]
    damage += [str(Damage(0, 0, f"{n} messages of channel {c} whose definition was lost"))
               for c, n in orphans.items()]
    return out, damage


def _check_against_reference(path):
    want, want_damage = _reference_read_raw(Recording(path))
    rec = Recording(path)
    got = rec.read_raw()
    assert [str(d) for d in rec.damage] == want_damage
    assert list(got) == list(want)  # same topics, in the order of their first message
    for topic, (payloads, logs) in want.items():
        assert got[topic].payloads == payloads
        assert got[topic].log_ns.tolist() == [t - (1 << 64) if t >> 63 else t for t in logs]
        assert got[topic].stamps_ns().tolist() == [cdr.stamp_ns_of(p) for p in payloads]
    return rec


def test_compiled_record_walk_equals_the_python_reference(tmp_path):
    """read_raw (numba record walk, exact-size gather) returns the payloads, log times and
    damage the plain Python walk finds, on a clean file, cut files, zeroed blocks, garbage,
    and messages whose channel definition is lost."""
    path = tmp_path / "c.mcap"
    write_circle_recording(path, duration_s=30.0, chunk_bytes=16 * 1024)
    with RecordingWriter(path2 := tmp_path / "all.mcap") as w:
        for topic, msg in sample_messages():
            w.write(topic, msg)
    _check_against_reference(path2)
    data = path.read_bytes()
    _check_against_reference(path)
    rng = np.random.default_rng(3)
    for k in range(12):
        bad = bytearray(data)
        if k < 4:
            bad = bad[: int(rng.integers(100, len(data)))]
        else:
            for _ in range(k - 2):
                at = int(rng.integers(8, len(bad) - 600))
                bad[at: at + 500] = rng.integers(0, 256, 500, np.uint8).tobytes() if k % 2 \
                    else bytes(500)
        p = tmp_path / f"bad{k}.mcap"
        p.write_bytes(bytes(bad))
        _check_against_reference(p)
    # a channel whose definition is lost: messages counted as damage, the rest read
    ref, rec = Recording(path), Recording(path)
    for r in (ref, rec):
        del r.channels[next(c.id for c in r.channels.values() if c.topic == "/baro")]
    want, want_damage = _reference_read_raw(ref)
    got = rec.read_raw()
    assert "/baro" not in got and list(got) == list(want)
    assert [str(d) for d in rec.damage] == want_damage
    assert want_damage[-1].endswith("whose definition was lost")


def test_payload_views_and_detach(tmp_path):
    path = tmp_path / "c.mcap"
    write_circle_recording(path, duration_s=5.0)
    raw = Recording(path).read_raw()
    td = raw["/gps/quality"]
    assert td.blob.base is not None and len(td) == len(td.payloads)
    payloads = list(td.payloads)
    td.detach()
    assert td.blob.flags.owndata and td.payloads_at(np.arange(len(td))) == payloads
