"""GPS L1 C/A IF synthesis for the simulator (and for tests of the acquisition engine).

Signal model, complex baseband or complex IF (``real=False``), sample *n* at ``t = n/fs``::

    x[n] = Σ_sat A·d(t − τ)·c(t − τ)·exp(j(2π(f_IF + f_D)·t + π·ḟ_D·t² + φ0)) + w[n]

with ``w`` circular complex white Gaussian noise of **unit variance per complex sample**
(``E|w|² = 2σ² = 1``, σ² = ½ per component), ``c`` the C/A code from
:mod:`estimators.gnss.ca_code` (sampling convention ceil((n+1)·fc/fs)−1, chip rate scaled by
``1 + f_D(t)/L1``), ``d`` the ±1 navigation bits at 50 bit/s aligned with the code epochs.

C/N0: the noise occupies the complex sampling bandwidth ``fs``, so ``N0 = 2σ²/fs = 1/fs`` and
the carrier power is ``C = A²``, hence ``C/N0 = A²·fs/(2σ²)`` and
``A = sqrt(10^(C/N0[dB-Hz]/10) / fs)``. After a coherent correlation over ``N = Tp·fs`` samples
the signal amplitude is ``N·A`` and the noise variance per component ``N·σ² = N/2``; the
post-correlation SNR ``|N·A|²/(N·2σ²) = (C/N0)·Tp`` (the familiar result), and the normalised
non-centrality of the χ² statistic is ``λ = 2·M·(C/N0)·Tp`` (see
:mod:`estimators.acquisition.detection`).

Real IF (``real=True``): ``x[n] = a·d·c·cos(2π(f_IF + f_D)t + …) + w_r[n]`` with real noise of
unit variance over the real Nyquist band ``fs/2``: one-sided ``N0 = 2/fs``, ``C = a²/2``, hence
``C/N0 = a²·fs/4`` and ``a = 2·A``. Mixing down with ``exp(−j2π(f_IF + f_D)t)`` leaves a baseband
component of amplitude ``a/2 = A`` in noise of variance 1 per complex sample (plus the image at
``2·f_IF``, removed by the correlation): the same post-correlation SNR ``(C/N0)·Tp`` as the
complex case (verified in tests/test_if_signal.py).

Quantisation: ``ci8``/``i8`` multiply by ``int8_scale`` (default 16 → noise σ of 16/√2 per
component, far from clipping) and round; 2-bit (``levels=2``) maps to {−3, −1, +1, +3} with the
magnitude threshold at one noise σ of the component (the usual near-optimal 2-bit AGC point).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estimators.gnss.ca_code import (
    CA_CHIP_RATE_HZ,
    CA_CODE_PERIOD_S,
    L1_FREQ_HZ,
    ca_code_at_phase,
)

NAV_BIT_PERIOD_S = 0.020
"""Duration of one navigation data bit (50 bit/s), s."""


@dataclass
class SatelliteSignal:
    """One satellite's received L1 C/A signal as seen at the antenna/front end.

    ``code_phase_samples``: code delay in samples — the start of a code period (chip 0) arrives at
    sample ``code_phase_samples`` (mod one code period); this is the lag at which the acquisition
    correlation peaks (gnss-sdr "code phase").
    ``doppler_hz``: carrier Doppler at sample 0, Hz (positive = received carrier above nominal).
    ``doppler_rate_hzps``: linear Doppler drift, Hz/s. ``cn0_dbhz``: carrier-to-noise density.
    ``nav_bits``: ±1 bits (first element = bit in force at the first code period received), or
    ``None`` to draw random bits from the generator; ``data=False`` disables modulation.
    ``bit_offset_ms``: how many whole code periods of the first bit were already received before
    sample 0 (0..19), i.e. the first bit edge comes ``20 − bit_offset_ms`` code periods later.
    ``code_doppler``: scale the chip rate by ``1 + f_D/L1`` (True) or keep it nominal.
    """

    prn: int
    cn0_dbhz: float
    code_phase_samples: float = 0.0
    doppler_hz: float = 0.0
    doppler_rate_hzps: float = 0.0
    carrier_phase_rad: float = 0.0
    data: bool = True
    nav_bits: Sequence[int] | None = None
    bit_offset_ms: int = 0
    code_doppler: bool = True


def cn0_to_amplitude(cn0_dbhz: float, sample_rate_hz: float) -> float:
    """Complex amplitude ``A`` (unit-variance complex noise) of a signal of C/N0 ``cn0_dbhz``:
    ``A = sqrt(10^(cn0/10)/fs)``."""
    return float(np.sqrt(10.0 ** (cn0_dbhz / 10.0) / sample_rate_hz))


def _signal_component(
    sat: SatelliteSignal, sample_rate_hz: float, n_samples: int, if_freq_hz: float,
    rng: np.random.Generator, real: bool,
) -> np.ndarray:
    fs = float(sample_rate_hz)
    t_s = np.arange(n_samples, dtype=np.float64) / fs
    tau_s = sat.code_phase_samples / fs
    # Code phase (chips) of the received signal at sample instant n+1 (sampling convention of
    # ca_code): chip phase φ(t) = ∫ fc·(1 + fD(t)/L1) dt from the delayed code start.
    t_next = t_s + 1.0 / fs
    if sat.code_doppler:
        scale = 1.0 + sat.doppler_hz / L1_FREQ_HZ
        drift = sat.doppler_rate_hzps / L1_FREQ_HZ
        chip_phase = CA_CHIP_RATE_HZ * (scale * (t_next - tau_s) + 0.5 * drift * t_next**2)
    else:
        chip_phase = CA_CHIP_RATE_HZ * (t_next - tau_s)
    code = ca_code_at_phase(sat.prn, chip_phase)
    amplitude = cn0_to_amplitude(sat.cn0_dbhz, fs)
    phase = (2 * np.pi * (if_freq_hz + sat.doppler_hz) * t_s
             + np.pi * sat.doppler_rate_hzps * t_s**2 + sat.carrier_phase_rad)
    if sat.data:
        # code period index of each sample (transmitted time), then bit index
        period = np.floor((chip_phase - 1e-9) / 1023.0).astype(np.int64)
        bit_idx = (period + sat.bit_offset_ms) // int(round(NAV_BIT_PERIOD_S / CA_CODE_PERIOD_S))
        bit_idx -= bit_idx.min()
        n_bits = int(bit_idx.max()) + 1
        if sat.nav_bits is None:
            bits = rng.choice(np.array([-1.0, 1.0]), size=n_bits)
        else:
            bits = np.asarray(sat.nav_bits, dtype=np.float64)
            if bits.size < n_bits:
                raise ValueError(f"PRN {sat.prn}: {n_bits} navigation bits needed, "
                                 f"{bits.size} given")
        code = code * bits[bit_idx].astype(np.float32)
    if real:
        return 2.0 * amplitude * code * np.cos(phase)
    return amplitude * code * np.exp(1j * phase)


def synthesize_if(
    satellites: Sequence[SatelliteSignal],
    sample_rate_hz: float,
    n_samples: int,
    rng: np.random.Generator,
    if_freq_hz: float = 0.0,
    real: bool = False,
    noise: bool = True,
) -> np.ndarray:
    """Sum of ``satellites`` plus white Gaussian noise: ``n_samples`` samples at
    ``sample_rate_hz`` around ``if_freq_hz``.

    Returns complex64 (``real=False``: noise variance 1 per complex sample) or float32
    (``real=True``: real noise of variance 1). ``rng`` (numpy Generator) draws the noise and the
    random navigation bits; the same seed gives the same samples.
    """
    n_samples = int(n_samples)
    if real:
        out = np.zeros(n_samples, dtype=np.float64)
    else:
        out = np.zeros(n_samples, dtype=np.complex128)
    for sat in satellites:
        out += _signal_component(sat, sample_rate_hz, n_samples, if_freq_hz, rng, real)
    if noise:
        if real:
            out += rng.standard_normal(n_samples)
        else:
            # the same draws and arithmetic as out += √½·(re + j·im), without complex temporaries
            re = rng.standard_normal(n_samples)
            re *= np.sqrt(0.5)
            out.real += re
            re = rng.standard_normal(n_samples, out=re)
            re *= np.sqrt(0.5)
            out.imag += re
    return out.astype(np.float32 if real else np.complex64)


def quantise(samples: np.ndarray, levels: int = 256, int8_scale: float = 16.0,
             noise_sigma: float | None = None) -> np.ndarray:
    """Quantise float or complex samples to int8.

    ``levels=256``: round(``int8_scale``·x) clipped to ±127. ``levels=2`` (2-bit): per component
    sign and magnitude with the threshold at ``noise_sigma`` (default: the measured RMS of the
    component) → {−3, −1, +1, +3}. Complex input gives interleaved I/Q int8 (``ci8`` layout,
    length 2·n); real input gives one int8 per sample (``i8`` layout).
    """
    x = np.asarray(samples)
    comps = x.view(np.float32) if x.dtype == np.complex64 else (
        np.column_stack([x.real, x.imag]).ravel() if np.iscomplexobj(x) else x.astype(np.float64))
    comps = np.asarray(comps, dtype=np.float64)
    if levels == 256:
        return np.clip(np.round(comps * int8_scale), -127, 127).astype(np.int8)
    if levels == 2:
        sigma = float(np.sqrt(np.mean(comps**2))) if noise_sigma is None else noise_sigma
        mag = np.where(np.abs(comps) > sigma, 3, 1)
        return (np.where(comps >= 0, 1, -1) * mag).astype(np.int8)
    raise ValueError("levels must be 256 (8-bit) or 2 (2-bit)")


def encode_if(samples: np.ndarray, fmt: str, int8_scale: float = 16.0) -> bytes:
    """Bytes of ``samples`` in the file/topic format ``fmt``: ``cf32`` (complex float32),
    ``ci8`` (interleaved int8 I/Q), ``i8`` (real int8), ``i2`` is written by
    ``recorders.iffile.pack_i2`` (the bit order belongs to the file format)."""
    if fmt == "cf32":
        return np.asarray(samples, dtype=np.complex64).tobytes()
    if fmt == "ci8":
        if not np.iscomplexobj(samples):
            raise ValueError("ci8 needs complex samples")
        return quantise(samples, 256, int8_scale).tobytes()
    if fmt == "i8":
        if np.iscomplexobj(samples):
            raise ValueError("i8 needs real samples")
        return quantise(samples, 256, int8_scale).tobytes()
    raise ValueError(f"unknown IF format {fmt!r} (cf32, ci8, i8)")
