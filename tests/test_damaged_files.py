"""Damaged recordings (issue 12): cut at every chunk boundary and inside every chunk, zeroed
blocks (the first chunk included), missing summary, wrong magic, random corruption. `info` and
`replay` recover everything readable, report the loss and exit 0 when anything was readable;
the reader never raises or hangs on arbitrary bytes."""

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navscope.cli import main
from recorders import messages as m
from recorders.mcap_io import OP_CHUNK, NotMcapError, Recording, RecordingWriter

N = 3000


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("dmg") / "good.mcap"
    stamps = 1_700_000_000_000_000_000 + np.arange(N, dtype=np.int64) * 10_000_000
    cols = {"stamp_ns": stamps, "accel_mps2": np.random.default_rng(0).normal(size=(N, 3)),
            "gyro_radps": np.zeros((N, 3))}
    with RecordingWriter(path, chunk_bytes=32 * 1024, flush_interval_s=None) as w:
        w.write_columns("/imu", m.Imu, cols)
        for i in range(0, N, 100):
            w.write("/gps/fix", m.NavSatFix(int(stamps[i]), 43.5, 1.4, 150.0))
    return path, cols


def _chunk_offsets(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every chunk record, walking the data section."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == OP_CHUNK:
            out.append((pos, pos + 9 + length))
        if op in (0x0F, 0x02):
            break
        pos += 9 + length
    return out


def _check_prefix(rec, cols):
    got = rec.read_columns("/imu") if "/imu" in rec.topics() else {"stamp_ns": []}
    n = len(got["stamp_ns"])
    if n:
        idx = np.searchsorted(cols["stamp_ns"], got["stamp_ns"])
        np.testing.assert_array_equal(got["accel_mps2"], cols["accel_mps2"][idx])
    return n


def test_cut_at_every_chunk_boundary_and_inside(good, tmp_path):
    path, cols = good
    data = path.read_bytes()
    chunks = _chunk_offsets(data)
    assert len(chunks) >= 5
    previous = -1
    for k, (start, end) in enumerate(chunks):
        for cut in (start, (start + end) // 2, end):
            bad = tmp_path / f"cut{k}_{cut}.mcap"
            bad.write_bytes(data[:cut])
            rec = Recording(bad)
            n = _check_prefix(rec, cols)
            assert n >= previous  # more file, never fewer messages
            assert not rec.finished  # reported as not finalised by `info`
            if start < cut < end:
                assert rec.damage  # a record cut short is reported as damage
            previous = n if cut == end else previous
    assert previous >= N * (len(chunks) - 1) / len(chunks) - 100


@pytest.mark.parametrize("which", ["first", "middle", "last"])
def test_zeroed_block_in_a_chunk(good, tmp_path, which):
    path, cols = good
    data = bytearray(path.read_bytes())
    chunks = _chunk_offsets(bytes(data))
    start, end = {"first": chunks[0], "middle": chunks[len(chunks) // 2],
                  "last": chunks[-1]}[which]
    data[start + 80: start + 600] = bytes(520)
    bad = tmp_path / f"z_{which}.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    n = _check_prefix(rec, cols)
    assert 0 < n < N and rec.damage
    assert main(["info", str(bad)]) == 0
    assert main(["replay", str(bad), "--headless"]) == 0


def test_missing_summary_reads_everything(good, tmp_path):
    path, cols = good
    data = path.read_bytes()
    end = _chunk_offsets(data)[-1][1]
    bad = tmp_path / "nosummary.mcap"
    bad.write_bytes(data[:end])  # data section only: no message indexes, summary, footer
    rec = Recording(bad)
    assert _check_prefix(rec, cols) == N


def test_wrong_magic_and_empty_and_garbage(tmp_path, capsys):
    for name, payload in (("empty", b""), ("magic", b"\x89MCAQ0\r\n" + bytes(100)),
                          ("text", b"hello world")):
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(payload)
        with pytest.raises(NotMcapError):
            Recording(p)
        assert main(["info", str(p)]) == 2
    only_magic = tmp_path / "magic_only.mcap"
    only_magic.write_bytes(b"\x89MCAP0\r\n")
    assert main(["info", str(only_magic)]) == 1  # readable header, nothing in it
    assert main(["replay", str(only_magic), "--headless"]) == 1
    assert "Traceback" not in capsys.readouterr().err


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_corruption_never_raises(good, tmp_path, data):
    path, cols = good
    raw = bytearray(path.read_bytes())
    for _ in range(data.draw(st.integers(1, 5))):
        pos = data.draw(st.integers(8, len(raw) - 1))
        length = data.draw(st.integers(1, 400))
        raw[pos:pos + length] = data.draw(st.binary(min_size=length, max_size=length))
    bad = tmp_path / "fuzz.mcap"
    bad.write_bytes(bytes(raw))
    rec = Recording(bad)
    rec.read_raw()
    if "/imu" in rec.topics():
        got = rec.read_columns("/imu")
        assert len(got["stamp_ns"]) <= N


@settings(max_examples=60, deadline=None)
@given(blob=st.binary(max_size=2000))
def test_arbitrary_bytes_after_magic(tmp_path_factory, blob):
    p = tmp_path_factory.mktemp("fz") / "x.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + blob)
    rec = Recording(p)
    rec.read_raw()
    rec.stats()
