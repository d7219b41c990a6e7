"""IF synthesis: noise level, C/N0 amplitude law, real IF, bits, quantisation, reproducibility."""

import numpy as np
import pytest

from estimators.acquisition.search import coherent_power
from estimators.gnss.ca_code import ca_code_sampled
from estimators.gnss.if_signal import (
    SatelliteSignal,
    cn0_to_amplitude,
    encode_if,
    quantise,
    synthesize_if,
)

FS = 2.046e6


def test_noise_unit_variance_and_seed():
    x = synthesize_if([], FS, 200_000, np.random.default_rng(1))
    assert x.dtype == np.complex64
    assert np.mean(np.abs(x) ** 2) == pytest.approx(1.0, abs=0.01)
    assert abs(np.mean(x.real * x.imag)) < 0.01
    y = synthesize_if([], FS, 200_000, np.random.default_rng(1))
    assert np.array_equal(x, y)
    r = synthesize_if([], FS, 200_000, np.random.default_rng(1), real=True)
    assert r.dtype == np.float32 and np.var(r) == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("real,if_hz", [(False, 0.0), (True, 511.5e3)])
def test_post_correlation_snr_is_cn0_times_tp(real, if_hz):
    """E[T/σn²] = 2 + 2·(C/N0)·Tp for one 1-ms coherent sum, complex or real IF."""
    cn0, n = 40.0, 2046
    rng = np.random.default_rng(5)
    sat = SatelliteSignal(prn=3, cn0_dbhz=cn0, code_phase_samples=100, doppler_hz=1200.0,
                          data=False, code_doppler=False)
    metrics = []
    for _ in range(300):
        sat.carrier_phase_rad = rng.uniform(0, 2 * np.pi)
        x = synthesize_if([sat], FS, n, rng, if_freq_hz=if_hz, real=real)
        noise_var = n / 2  # σn² per component for unit-variance complex (or real) noise
        metrics.append(coherent_power(x, 3, FS, 100, 1200.0, 1, 1, if_hz) / noise_var)
    assert np.mean(metrics) == pytest.approx(2 + 2 * 10 ** (cn0 / 10) * 1e-3, rel=0.05)


def test_noise_free_amplitude_code_phase_and_doppler_sign():
    sat = SatelliteSignal(prn=7, cn0_dbhz=50.0, code_phase_samples=300, doppler_hz=-2500.0,
                          data=False, code_doppler=False)
    x = synthesize_if([sat], FS, 2046, np.random.default_rng(0), noise=False)
    a = cn0_to_amplitude(50.0, FS)
    assert np.allclose(np.abs(x), a, rtol=1e-5)
    base = x * np.exp(2j * np.pi * 2500.0 * np.arange(2046) / FS)  # wipe −2.5 kHz
    code = np.roll(ca_code_sampled(7, FS, 2046), 300)
    assert np.abs(np.sum(base * code)) / (2046 * a) > 0.999
    # with code Doppler the chip edges move by ≈ 0.0016 chip: ties at 2 samples/chip break
    sat.code_doppler = True
    x = synthesize_if([sat], FS, 2046, np.random.default_rng(0), noise=False)
    base = x * np.exp(2j * np.pi * 2500.0 * np.arange(2046) / FS)
    assert 0.85 < np.abs(np.sum(base * code)) / (2046 * a) < 0.999


def test_navigation_bits_flip_on_code_epochs():
    sat = SatelliteSignal(prn=1, cn0_dbhz=60.0, code_phase_samples=0, data=True,
                          nav_bits=[1, -1, 1], bit_offset_ms=15, code_doppler=False)
    x = synthesize_if([sat], FS, 30 * 2046, np.random.default_rng(0), noise=False)
    code = ca_code_sampled(1, FS, 2046)
    signs = np.sign([np.sum(x[k * 2046:(k + 1) * 2046].real * code) for k in range(30)])
    assert np.all(signs[:5] == 1) and np.all(signs[5:25] == -1) and np.all(signs[25:] == 1)
    with pytest.raises(ValueError):
        sat2 = SatelliteSignal(prn=1, cn0_dbhz=60.0, nav_bits=[1], code_doppler=False)
        synthesize_if([sat2], FS, 30 * 2046, np.random.default_rng(0))


def test_quantisation():
    x = synthesize_if([], FS, 10_000, np.random.default_rng(2))
    q = quantise(x)
    assert q.dtype == np.int8 and q.size == 20_000
    assert np.allclose(q[0::2], np.round(16 * x.real), atol=0.51)
    q2 = quantise(x, levels=2)
    assert set(np.unique(q2)) == {-3, -1, 1, 3}
    assert np.mean(np.abs(q2) == 3) == pytest.approx(0.317, abs=0.02)  # P(|z| > σ)
    assert len(encode_if(x, "ci8")) == 20_000 and len(encode_if(x, "cf32")) == 80_000
    with pytest.raises(ValueError):
        encode_if(x, "i8")
