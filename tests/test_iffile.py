"""IF file readers: formats, windows, 2-bit packing, errors; the real PocketSDR capture."""

import numpy as np
import pytest

from recorders.iffile import decode_if, file_samples, pack_i2, read_if_file, unpack_i2


def test_i2_bit_order_documented():
    # 0b00_01_10_11 → codes 0,1,2,3 → −3,−1,+1,+3 (first sample in the MSBs)
    assert list(unpack_i2(bytes([0b00011011]))) == [-3, -1, 1, 3]
    assert list(unpack_i2(bytes([0b00011011]), bit_order="lsb")) == [3, 1, -1, -3]
    rng = np.random.default_rng(1)
    v = rng.choice([-3, -1, 1, 3], size=40).astype(np.int8)
    for order in ("msb", "lsb"):
        assert np.array_equal(unpack_i2(pack_i2(v, order), order), v)
    with pytest.raises(ValueError):
        pack_i2(np.array([0, 1]))


@pytest.mark.parametrize("fmt", ["cf32", "ci8", "i8", "i2"])
def test_roundtrip_window(tmp_path, fmt):
    fs = 8000.0  # 8 samples per ms
    rng = np.random.default_rng(2)
    n = 80
    if fmt == "cf32":
        x = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
        data = x.tobytes()
    elif fmt == "ci8":
        iq = rng.integers(-128, 128, size=2 * n).astype(np.int8)
        x = (iq[0::2] + 1j * iq[1::2]).astype(np.complex64)
        data = iq.tobytes()
    elif fmt == "i8":
        x = rng.choice([-3, -1, 1, 3], size=n).astype(np.int8)
        data = x.tobytes()
    else:
        x = rng.choice([-3, -1, 1, 3], size=n).astype(np.int8)
        data = pack_i2(x)
    path = tmp_path / f"x.{fmt}"
    path.write_bytes(data)
    assert file_samples(path, fmt) == n
    blk = read_if_file(path, fmt, fs, offset_ms=1.25, duration_ms=5)  # 10 samples in, 40 long
    assert blk.first_sample == 10 and blk.samples.shape == (40,)
    assert np.array_equal(blk.samples, np.asarray(x[10:50]).astype(blk.samples.dtype))
    assert blk.samples.dtype == (np.complex64 if fmt in ("cf32", "ci8") else np.float32)
    assert np.array_equal(decode_if(data, fmt), np.asarray(x).astype(blk.samples.dtype))
    with pytest.raises(ValueError, match="needed"):
        read_if_file(path, fmt, fs, offset_ms=9.5, duration_ms=1)
    with pytest.raises(ValueError):
        read_if_file(path, fmt, fs, offset_ms=11)


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_if_file(tmp_path / "missing.bin", "cf32", 4e6)
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(ValueError):
        read_if_file(empty, "i8", 4e6)
    with pytest.raises(ValueError, match="unknown IF format"):
        read_if_file(empty, "sc16", 4e6)
    with pytest.raises(ValueError):
        decode_if(b"\x00" * 7, "cf32")


def test_pocketsdr_capture(shared):
    path = shared("pocketsdr/L1_20211125_004000_12MHz_I.bin")
    blk = read_if_file(path, "i8", 12e6, offset_ms=50, duration_ms=10)
    assert blk.total_samples == 1_200_000  # 100 ms at 12 MHz
    assert set(np.unique(blk.samples)) == {-3.0, -1.0, 1.0, 3.0}
    assert abs(blk.samples.mean()) < 0.05
