"""Device timing: unsynchronised device clocks and host receive latency (THESIS_NOTES §5.3:
MTi and GPS over Bluetooth, not hardware-synchronised, ≤ 10 ms offset).

Public API::

    simulate_clock(time_true_s, settings: ClockSettings, rng) -> DeviceClock

A sample taken at true time t (scenario time, the truth grid) is stamped by the device with
``stamp = t + offset + drift·(t − t0) + jitter`` (``header.stamp``/``publish_time``, device
time) and received by the host at ``receive = t + latency`` (``log_time``), latency =
``latency_mean_s`` + exponential jitter. The offset is drawn uniformly in ±``offset_max_s``
(≤ 10 ms), the drift from N(0, ``drift_ppm_std``); stamps and receive times stay strictly
increasing. A GPS receiver stamps fixes with GPS time: use ``offset_max_s = 0``,
``drift_ppm_std = 0``, ``jitter_s = 0`` and a Bluetooth latency for it.

:class:`DeviceClock`: ``stamp_s`` (N,), ``receive_s`` (N,), truth ``offset_s``, ``drift_ppm``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ClockSettings:
    """Device clock model (sections ``clock.<device>``)."""

    offset_max_s: float = 0.010
    """Largest |offset| of the device clock w.r.t. scenario time (s)."""
    drift_ppm_std: float = 1.0
    """Std of the clock frequency error (ppm)."""
    jitter_s: float = 0.0002
    """Std of the white time-stamp jitter (s)."""
    latency_mean_s: float = 0.005
    """Minimum host receive latency (s)."""
    latency_jitter_s: float = 0.003
    """Mean of the exponential part of the receive latency (s)."""


@dataclass
class DeviceClock:
    """Device time stamps and host receive times of samples; see the module docstring."""

    stamp_s: np.ndarray
    receive_s: np.ndarray
    offset_s: float
    drift_ppm: float


def _strictly_increasing(x: np.ndarray, min_step_s: float) -> np.ndarray:
    """``x`` where increasing; samples that would go back in time are held at the previous
    value + ``min_step_s`` (unchanged when ``x`` is already increasing by more than that)."""
    k = np.arange(x.size) * min_step_s
    return np.maximum.accumulate(x - k) + k


def simulate_clock(time_true_s, settings: ClockSettings, rng: np.random.Generator) -> DeviceClock:
    """Device stamps and host receive times for samples taken at ``time_true_s``."""
    s = settings
    t = np.asarray(time_true_s, dtype=float)
    offset = float(rng.uniform(-s.offset_max_s, s.offset_max_s))
    drift = float(rng.normal(0.0, s.drift_ppm_std)) if s.drift_ppm_std > 0 else 0.0
    t0 = t[0] if t.size else 0.0
    stamp = t + offset + drift * 1e-6 * (t - t0) + s.jitter_s * rng.standard_normal(t.size)
    latency = s.latency_mean_s + (
        rng.exponential(s.latency_jitter_s, t.size) if s.latency_jitter_s > 0 else 0.0)
    receive = t + latency
    return DeviceClock(
        stamp_s=_strictly_increasing(stamp, 1e-9),
        receive_s=np.maximum.accumulate(receive),
        offset_s=offset,
        drift_ppm=drift,
    )
