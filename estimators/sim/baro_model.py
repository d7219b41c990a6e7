"""Barometer model (thesis §4.1, THESIS_NOTES §3.1; Intersema MS5534 behaviour).

Public API::

    simulate_baro(time_s, height_m, settings: BaroSettings, rng) -> BaroSamples
    standard_pressure_pa(height_m) / standard_height_m(pressure_pa)

``p = (1 + SF)·p_std(h) + p_weather(t) + p_thermal(t) + n``, then quantised:

- standard atmosphere (eq. 4.1): ``p = P0·(1 − γh/T0)^(g0/(γ·Ra))``, P0 = 1013.25 hPa,
  T0 = 288.15 K, γ = 6.5 K/km, Ra = 287.1 J/(kg·K), g0 = 9.80665 m/s²;
- weather: a constant sea-level offset (N(0, 10 hPa): the ±20 hPa ≈ ±200 m the thesis warns of)
  plus a random walk of ≈ 0.5 hPa per hour (``weather_drift_hpa_per_sqrt_h``);
- thermal settling: ``A·e^{−t/τ}`` with A ~ N(0, 0.3 hPa), τ ≈ 2 h (13 h room test, §4.1);
- white noise 0.05 hPa (per sample), resolution 0.1 hPa (rounding to the nearest step).

Sample times are ``time_s[0] + k/rate_hz``; the true height is interpolated from the input.
:class:`BaroSamples`: ``time_s`` (M,), ``pressure_pa`` (M,) output, truth: ``height_m`` (M,),
``pressure_true_pa`` (M,) standard atmosphere at the true height, ``weather_offset_pa``,
``thermal_offset_pa`` (M,), ``scale_factor``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .processes import random_walk

P0_PA = 101325.0
T0_K = 288.15
LAPSE_K_PER_M = 0.0065
RA_J_PER_KG_K = 287.1
G0_MPS2 = 9.80665
_EXPONENT = G0_MPS2 / (LAPSE_K_PER_M * RA_J_PER_KG_K)


def standard_pressure_pa(height_m):
    """Standard-atmosphere pressure (Pa) at a height (m), troposphere (thesis eq. 4.1)."""
    return P0_PA * (1.0 - LAPSE_K_PER_M * np.asarray(height_m, dtype=float) / T0_K) ** _EXPONENT


def standard_height_m(pressure_pa):
    """Inverse of :func:`standard_pressure_pa`: height (m) of a pressure (Pa)."""
    return (
        T0_K
        / LAPSE_K_PER_M
        * (1.0 - (np.asarray(pressure_pa, dtype=float) / P0_PA) ** (1.0 / _EXPONENT))
    )


@dataclass
class BaroSettings:
    """Barometer model (section ``baro``)."""

    rate_hz: float = 10.0
    """Output rate (Hz)."""
    resolution_pa: float = 10.0
    """Quantisation step (Pa): 0.1 hPa."""
    noise_pa: float = 5.0
    """White noise std per sample (Pa): 0.05 hPa."""
    weather_offset_std_pa: float = 1000.0
    """Std of the constant weather offset of the pressure (Pa): 10 hPa."""
    weather_drift_hpa_per_sqrt_h: float = 0.5
    """Weather random walk: std after one hour (hPa)."""
    thermal_amplitude_std_pa: float = 30.0
    """Std of the thermal-settling amplitude (Pa): 0.3 hPa."""
    thermal_tau_s: float = 7200.0
    """Thermal-settling time constant (s): 2 h."""
    scale_factor_std: float = 1e-4
    """Std of the relative scale factor."""


@dataclass
class BaroSamples:
    """Simulated barometer output and truth; fields and units in the module docstring."""

    time_s: np.ndarray
    pressure_pa: np.ndarray
    height_m: np.ndarray
    pressure_true_pa: np.ndarray
    weather_offset_pa: np.ndarray
    thermal_offset_pa: np.ndarray
    scale_factor: float


def simulate_baro(
    time_s, height_m, settings: BaroSettings, rng: np.random.Generator
) -> BaroSamples:
    """Barometer samples for a true height history (``height_m`` above the ellipsoid/sea level
    at ``time_s``)."""
    s = settings
    time_s = np.asarray(time_s, dtype=float)
    n = int(np.floor((time_s[-1] - time_s[0]) * s.rate_hz)) + 1
    t = time_s[0] + np.arange(n) / s.rate_hz
    h = np.interp(t, time_s, np.asarray(height_m, dtype=float))
    dt = 1.0 / s.rate_hz
    p_true = standard_pressure_pa(h)
    density = s.weather_drift_hpa_per_sqrt_h * 100.0 / np.sqrt(3600.0)
    weather = s.weather_offset_std_pa * rng.standard_normal() + random_walk(n, dt, density, rng)
    thermal = (
        s.thermal_amplitude_std_pa * rng.standard_normal() * np.exp(-(t - t[0]) / s.thermal_tau_s)
    )
    sf = s.scale_factor_std * rng.standard_normal()
    p = (1.0 + sf) * p_true + weather + thermal + s.noise_pa * rng.standard_normal(n)
    if s.resolution_pa > 0:
        p = np.round(p / s.resolution_pa) * s.resolution_pa
    return BaroSamples(t, p, h, p_true, weather, thermal, float(sf))
