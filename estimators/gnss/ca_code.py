"""GPS L1 C/A Gold codes (PRN 1–32), one implementation for the simulator and the receiver.

The code of PRN *i* is ``G1 xor G2i`` (IS-GPS-200, §3.3.2.3): G1 = 1 + x³ + x¹⁰,
G2 = 1 + x² + x³ + x⁶ + x⁸ + x⁹ + x¹⁰, both 10-stage registers initialised to all ones; the
PRN-specific G2i is the modulo-2 sum of the two G2 stages of :data:`G2_TAPS` (the "code phase
selection" column of IS-GPS-200 Table 3-Ia), equivalently G2 delayed by :data:`G2_DELAY_CHIPS`.

Chip values: logic 0 → +1, logic 1 → −1 (``1 − 2·bit``, as gnss-sdr). The first chip of every
code is a logic 1 (−1), see :data:`FIRST_10_CHIPS_OCTAL`.

Sampling convention (gnss-sdr and SoftGNSS): sample *n* (0-based) of a replica sampled at
``fs`` with chip rate ``fc`` takes chip index ``ceil((n + 1)·fc/fs) − 1`` (mod 1023), i.e. the
chip in force just *before* the instant ``(n + 1)/fs``. A received code delayed by *d* samples
therefore correlates best with this replica at lag *d* (the gnss-sdr "code phase" of
``GPS_L1_CA_ID_1_Fs_4Msps_2ms.dat`` is 524 samples; plain ``floor(n·fc/fs)`` sampling gives 523).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

CA_CHIP_RATE_HZ = 1.023e6
"""Nominal C/A chip rate, chips/s."""
CA_CODE_LENGTH_CHIPS = 1023
"""Chips per C/A code period (1 ms)."""
CA_CODE_PERIOD_S = CA_CODE_LENGTH_CHIPS / CA_CHIP_RATE_HZ
L1_FREQ_HZ = 1575.42e6
"""GPS L1 carrier frequency, Hz."""

#: G2 stages (1-based) summed to form G2i, IS-GPS-200 Table 3-Ia, PRN 1..32.
G2_TAPS: dict[int, tuple[int, int]] = {
    1: (2, 6), 2: (3, 7), 3: (4, 8), 4: (5, 9), 5: (1, 9), 6: (2, 10), 7: (1, 8), 8: (2, 9),
    9: (3, 10), 10: (2, 3), 11: (3, 4), 12: (5, 6), 13: (6, 7), 14: (7, 8), 15: (8, 9),
    16: (9, 10), 17: (1, 4), 18: (2, 5), 19: (3, 6), 20: (4, 7), 21: (5, 8), 22: (6, 9),
    23: (1, 3), 24: (4, 6), 25: (5, 7), 26: (6, 8), 27: (7, 9), 28: (8, 10), 29: (1, 6),
    30: (2, 7), 31: (3, 8), 32: (4, 9),
}

#: G2 delay in chips per PRN, IS-GPS-200 Table 3-Ia (G2i(t) = G2(t − delay)).
G2_DELAY_CHIPS: dict[int, int] = {
    1: 5, 2: 6, 3: 7, 4: 8, 5: 17, 6: 18, 7: 139, 8: 140, 9: 141, 10: 251, 11: 252, 12: 254,
    13: 255, 14: 256, 15: 257, 16: 258, 17: 469, 18: 470, 19: 471, 20: 472, 21: 473, 22: 474,
    23: 509, 24: 512, 25: 513, 26: 514, 27: 515, 28: 516, 29: 859, 30: 860, 31: 861, 32: 862,
}

#: First 10 chips (logic values, first chip = MSB) in octal, IS-GPS-200 Table 3-Ia.
FIRST_10_CHIPS_OCTAL: dict[int, int] = {
    1: 0o1440, 2: 0o1620, 3: 0o1710, 4: 0o1744, 5: 0o1133, 6: 0o1455, 7: 0o1131, 8: 0o1454,
    9: 0o1626, 10: 0o1504, 11: 0o1642, 12: 0o1750, 13: 0o1764, 14: 0o1772, 15: 0o1775,
    16: 0o1776, 17: 0o1156, 18: 0o1467, 19: 0o1633, 20: 0o1715, 21: 0o1746, 22: 0o1763,
    23: 0o1063, 24: 0o1706, 25: 0o1743, 26: 0o1761, 27: 0o1770, 28: 0o1774, 29: 0o1127,
    30: 0o1453, 31: 0o1625, 32: 0o1712,
}


def _check_prn(prn: int) -> int:
    prn = int(prn)
    if prn not in G2_TAPS:
        raise ValueError(f"GPS C/A PRN must be 1..32, got {prn}")
    return prn


def g1_sequence() -> np.ndarray:
    """The 1023-chip G1 sequence (logic 0/1, uint8): output of stage 10, feedback 3 ⊕ 10."""
    reg = [1] * 10
    out = np.empty(CA_CODE_LENGTH_CHIPS, dtype=np.uint8)
    for i in range(CA_CODE_LENGTH_CHIPS):
        out[i] = reg[9]
        fb = reg[2] ^ reg[9]
        reg = [fb] + reg[:9]
    return out


def g2_sequence(taps: tuple[int, int] | None = None) -> np.ndarray:
    """The 1023-chip G2 sequence (logic 0/1, uint8); with ``taps`` (1-based stages) the
    phase-selected G2i = stage[a] ⊕ stage[b], otherwise the plain output of stage 10.

    Feedback: stages 2 ⊕ 3 ⊕ 6 ⊕ 8 ⊕ 9 ⊕ 10."""
    reg = [1] * 10
    out = np.empty(CA_CODE_LENGTH_CHIPS, dtype=np.uint8)
    for i in range(CA_CODE_LENGTH_CHIPS):
        out[i] = reg[9] if taps is None else reg[taps[0] - 1] ^ reg[taps[1] - 1]
        fb = reg[1] ^ reg[2] ^ reg[5] ^ reg[7] ^ reg[8] ^ reg[9]
        reg = [fb] + reg[:9]
    return out


@lru_cache(maxsize=64)
def _ca_bits(prn: int) -> np.ndarray:
    bits = g1_sequence() ^ g2_sequence(G2_TAPS[prn])
    bits.setflags(write=False)
    return bits


def ca_code_bits(prn: int) -> np.ndarray:
    """Logic values (0/1, uint8, 1023 chips) of the C/A code of ``prn`` (1..32)."""
    return _ca_bits(_check_prn(prn)).copy()


@lru_cache(maxsize=64)
def _ca_chips(prn: int) -> np.ndarray:
    chips = (1 - 2 * _ca_bits(prn).astype(np.int8)).astype(np.int8)
    chips.setflags(write=False)
    return chips


def ca_code(prn: int) -> np.ndarray:
    """±1 chip values (int8, 1023 chips; logic 0 → +1) of the C/A code of ``prn``."""
    return _ca_chips(_check_prn(prn)).copy()


def chip_index(
    n_samples: int,
    sample_rate_hz: float,
    code_phase_chips: float = 0.0,
    code_rate_hz: float = CA_CHIP_RATE_HZ,
) -> np.ndarray:
    """Chip index (0..1022, int64) of each of ``n_samples`` samples at ``sample_rate_hz``.

    ``index[n] = (ceil(code_phase_chips + (n + 1)·code_rate_hz/sample_rate_hz) − 1) mod 1023``
    (gnss-sdr/SoftGNSS convention). Exact integer arithmetic is used when the rates are integers
    in Hz and the phase is zero, otherwise float64 with a 1e-9-chip guard against round-off.
    """
    if sample_rate_hz <= 0:
        raise ValueError("sample_rate_hz must be positive")
    n1 = np.arange(1, int(n_samples) + 1, dtype=np.int64)
    fs, fc = float(sample_rate_hz), float(code_rate_hz)
    if code_phase_chips == 0.0 and fs.is_integer() and fc.is_integer():
        idx = -((-n1 * int(fc)) // int(fs)) - 1  # ceil((n+1)·fc/fs) − 1 exactly
    else:
        phase = code_phase_chips + n1 * (fc / fs)
        idx = np.ceil(phase - 1e-9).astype(np.int64) - 1
    return np.mod(idx, CA_CODE_LENGTH_CHIPS)


def ca_code_sampled(
    prn: int,
    sample_rate_hz: float,
    n_samples: int,
    code_phase_chips: float = 0.0,
    code_rate_hz: float = CA_CHIP_RATE_HZ,
    doppler_hz: float | None = None,
) -> np.ndarray:
    """C/A code of ``prn`` sampled at ``sample_rate_hz``: ``n_samples`` ±1 values (float32).

    ``code_phase_chips`` is the replica's chip phase at the sample instant before sample 0
    (see :func:`chip_index`). With ``doppler_hz`` (carrier Doppler, Hz, positive = received
    carrier above nominal), the chip rate is Doppler-scaled: ``code_rate_hz·(1 + doppler_hz/L1)``.
    """
    rate = code_rate_hz if doppler_hz is None else code_rate_hz * (1.0 + doppler_hz / L1_FREQ_HZ)
    idx = chip_index(n_samples, sample_rate_hz, code_phase_chips, rate)
    return _ca_chips(_check_prn(prn))[idx].astype(np.float32)


def ca_code_at_phase(prn: int, chip_phase: np.ndarray) -> np.ndarray:
    """±1 chip values (float32) at arbitrary chip phases (chips, float64 array): the chip in force
    just before each phase, ``ceil(phase) − 1 mod 1023`` (the same convention as
    :func:`ca_code_sampled`, for simulators with time-varying code rate)."""
    idx = np.mod(np.ceil(np.asarray(chip_phase, dtype=np.float64) - 1e-9).astype(np.int64) - 1,
                 CA_CODE_LENGTH_CHIPS)
    return _ca_chips(_check_prn(prn))[idx].astype(np.float32)


def samples_per_code(sample_rate_hz: float) -> int:
    """Samples in one 1-ms code period at ``sample_rate_hz`` (rounded to an integer)."""
    return int(round(sample_rate_hz * CA_CODE_PERIOD_S))
