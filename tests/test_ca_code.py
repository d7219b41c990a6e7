"""C/A Gold codes against IS-GPS-200 and the gnss-sdr sampling convention."""

import numpy as np
import pytest

from estimators.gnss.ca_code import (
    FIRST_10_CHIPS_OCTAL,
    G2_DELAY_CHIPS,
    ca_code,
    ca_code_bits,
    ca_code_sampled,
    chip_index,
    g2_sequence,
)

# IS-GPS-200 Table 3-Ia "first 10 chips octal", written out independently of the module table
EXPECTED_OCTAL = [
    "1440", "1620", "1710", "1744", "1133", "1455", "1131", "1454", "1626", "1504", "1642",
    "1750", "1764", "1772", "1775", "1776", "1156", "1467", "1633", "1715", "1746", "1763",
    "1063", "1706", "1743", "1761", "1770", "1774", "1127", "1453", "1625", "1712",
]


@pytest.mark.parametrize("prn", range(1, 33))
def test_first_ten_chips_octal(prn):
    bits = ca_code_bits(prn)[:10]
    assert format(int("".join(map(str, bits)), 2), "o") == EXPECTED_OCTAL[prn - 1]
    assert FIRST_10_CHIPS_OCTAL[prn] == int(EXPECTED_OCTAL[prn - 1], 8)


@pytest.mark.parametrize("prn", range(1, 33))
def test_g2_phase_selection_equals_delay(prn):
    from estimators.gnss.ca_code import G2_TAPS

    assert np.array_equal(g2_sequence(G2_TAPS[prn]), np.roll(g2_sequence(), G2_DELAY_CHIPS[prn]))


def test_balance_autocorrelation_and_cross_correlation():
    codes = np.array([ca_code(p) for p in range(1, 33)], dtype=np.int64)
    # balance: 512 ones (−1) and 511 zeros (+1)
    assert np.all(codes.sum(axis=1) == -1)
    spec = np.fft.fft(codes, axis=1)
    auto = np.rint(np.fft.ifft(spec * np.conj(spec), axis=1).real).astype(int)
    assert np.all(auto[:, 0] == 1023)
    assert set(np.unique(auto[:, 1:])) <= {-65, -1, 63}
    cross = np.rint(np.fft.ifft(spec[0] * np.conj(spec[1:]), axis=1).real).astype(int)
    assert set(np.unique(cross)) <= {-65, -1, 63}


def test_sampling_convention_gnss_sdr():
    # 4 Msps: n+1 = 4 → 1.023 chips → index ceil(1.023) − 1 = 1
    assert list(chip_index(8, 4e6)) == [0, 0, 0, 1, 1, 1, 1, 2]
    # exact-integer and float paths agree, and they differ from floor(n·fc/fs)
    n = 4000
    exact = chip_index(n, 4e6)
    flt = chip_index(n, 4e6 + 1e-7)
    assert np.array_equal(exact, flt)
    floor = np.floor(np.arange(n) * 1.023e6 / 4e6).astype(int) % 1023
    assert not np.array_equal(exact, floor)
    # at exactly 1.023 Msps, one sample per chip
    assert np.array_equal(ca_code_sampled(3, 1.023e6, 1023), ca_code(3).astype(np.float32))


def test_doppler_scaled_code_rate_and_errors():
    nominal = chip_index(4_000_000, 4e6)
    scaled = ca_code_sampled(1, 4e6, 10, doppler_hz=0.0)
    assert scaled.dtype == np.float32 and set(np.unique(scaled)) <= {-1.0, 1.0}
    # +5 kHz compresses the code by 5e3/L1: after 1 s the code is 3.247 chips ahead, so the
    # last sample (phase 1023003.247 vs exactly 1023000) is on chip 3 instead of chip 1022
    fast = chip_index(4_000_000, 4e6, code_rate_hz=1.023e6 * (1 + 5e3 / 1575.42e6))
    assert nominal[-1] == 1022 and fast[-1] == 3
    assert np.count_nonzero(fast != nominal) > 0.7 * fast.size
    with pytest.raises(ValueError):
        ca_code(33)
    with pytest.raises(ValueError):
        ca_code_sampled(0, 4e6, 10)
