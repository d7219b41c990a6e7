"""GPS position-fix streams: AGPS-like and HSGPS-like receivers (thesis §2.3, Tables 2.2–2.4).

Public API::

    simulate_gps_fixes(time_s, pos_ned_m, vel_ned_mps, environment, settings, rng) -> GpsFixes
    GpsFixSettings()      AGPS-like defaults (primary ``/gps``)
    HsgpsFixSettings()    HSGPS-like defaults (``/gps2``): ≈ twice the errors, more outliers,
                          longer TTFF (Table 2.3 urban cold start: 2 min 30 s vs 31 s AGPS)

``environment``: sequence of ``(start_s, end_s, label)`` with label ``"open"``, ``"urban"`` or
``"indoor"`` (``"open"`` outside the intervals). Per epoch (1 Hz, at whole seconds from the
truth start) and per environment:

- horizontal error per axis (N, E) = first-order Gauss–Markov (σ_env scaled by HDOP/HDOP_ref,
  τ_env; :func:`estimators.sim.processes.gauss_markov`, carried as a unit process so a change of
  environment changes the level without a transient) + white noise; vertical ×
  ``vertical_factor`` (1.5); defaults open σ 2.5 m, τ 30 s, white 1 m; urban σ 6 m, τ 20 s;
- multipath outliers (urban; indoor more): with probability p per epoch a jump of 20–60 m in a
  random horizontal direction (``is_outlier`` truth flag);
- indoor: no fix, or in bursts (``indoor_fix_probability``) wild fixes (σ 20 m + outliers);
- TTFF at the start, reacquisition delay after an outage ≥ 10 s;
- HDOP within the environment's range (a slow GM mapped onto the range), VDOP = 1.6·HDOP,
  satellites used anti-correlated with HDOP, per-satellite C/N0 within the environment's range;
- velocity errors (GM, τ 5 s, + white), NED.

:class:`GpsFixes` (arrays over E epochs): ``time_s``, ``valid`` (bool), ``pos_ned_m``/
``vel_ned_mps`` (E, 3; NaN without a fix), ``hdop``/``vdop``/``pdop``, ``num_sats`` (int),
``cn0_dbhz`` (E, 12; NaN for unused channels), ``fix_type`` (0 none, 3 = 3-D), and truth:
``error_pos_ned_m``/``error_vel_ned_mps`` (E, 3), ``is_outlier``, ``environment`` (labels),
``sigma_h_m`` (per-axis GM σ in force), ``outages`` ((start_s, end_s), ...) without a fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .processes import gauss_markov

ENVIRONMENTS = ("open", "urban", "indoor")
MAX_CHANNELS = 12


@dataclass
class GpsFixSettings:
    """AGPS-like fix stream (section ``gps``); distances m, times s."""

    rate_hz: float = 1.0
    """Fix rate (Hz)."""
    ttff_s: float = 31.0
    """Time to first fix from the start (s): AGPS urban cold start, thesis Table 2.3."""
    reacquisition_s: float = 5.0
    """Delay before the first fix after an outage (s)."""
    reacquisition_after_outage_s: float = 10.0
    """Outage length that triggers the reacquisition delay (s)."""
    vertical_factor: float = 1.5
    """Vertical error std / horizontal error std."""
    open_sigma_m: float = 2.5
    """Open sky: per-axis horizontal GM std (m) at the reference HDOP."""
    open_tau_s: float = 30.0
    """Open sky: GM correlation time (s)."""
    open_white_m: float = 1.0
    """Open sky: per-axis horizontal white noise (m)."""
    open_outlier_probability: float = 0.0
    """Open sky: outlier probability per epoch."""
    open_hdop: tuple[float, float] = (0.8, 1.5)
    """Open sky: HDOP range."""
    open_sats: tuple[int, int] = (7, 11)
    """Open sky: satellites used (min, max)."""
    open_cn0_dbhz: tuple[float, float] = (35.0, 48.0)
    """Open sky: C/N0 range (dB-Hz)."""
    urban_sigma_m: float = 6.0
    """Urban: per-axis horizontal GM std (m)."""
    urban_tau_s: float = 20.0
    """Urban: GM correlation time (s)."""
    urban_white_m: float = 2.0
    """Urban: white noise (m)."""
    urban_outlier_probability: float = 0.04
    """Urban: multipath outlier probability per epoch."""
    urban_hdop: tuple[float, float] = (1.5, 4.0)
    """Urban: HDOP range."""
    urban_sats: tuple[int, int] = (4, 8)
    """Urban: satellites used."""
    urban_cn0_dbhz: tuple[float, float] = (25.0, 42.0)
    """Urban: C/N0 range (dB-Hz)."""
    indoor_fix_probability: float = 0.3
    """Indoor: fraction of epochs with a (wild) fix, in bursts."""
    indoor_sigma_m: float = 20.0
    """Indoor: per-axis GM std of wild fixes (m)."""
    indoor_tau_s: float = 10.0
    """Indoor: GM correlation time (s)."""
    indoor_white_m: float = 5.0
    """Indoor: white noise (m)."""
    indoor_outlier_probability: float = 0.3
    """Indoor: outlier probability per fix."""
    indoor_hdop: tuple[float, float] = (3.0, 10.0)
    """Indoor: HDOP range."""
    indoor_sats: tuple[int, int] = (3, 6)
    """Indoor: satellites used."""
    indoor_cn0_dbhz: tuple[float, float] = (15.0, 30.0)
    """Indoor: C/N0 range (dB-Hz)."""
    outlier_min_m: float = 20.0
    """Smallest multipath outlier (m)."""
    outlier_max_m: float = 60.0
    """Largest multipath outlier (m)."""
    indoor_outlier_max_m: float = 150.0
    """Largest indoor outlier (m)."""
    vel_sigma_open_mps: float = 0.1
    """Open sky: per-axis velocity GM std (m/s)."""
    vel_sigma_urban_mps: float = 0.3
    """Urban: per-axis velocity GM std (m/s)."""
    vel_sigma_indoor_mps: float = 1.0
    """Indoor: per-axis velocity GM std (m/s)."""
    vel_tau_s: float = 5.0
    """Velocity error correlation time (s)."""
    vel_white_fraction: float = 0.5
    """Velocity white noise std as a fraction of the GM std."""
    hdop_tau_s: float = 60.0
    """Correlation time of the HDOP / satellite-count process (s)."""
    vdop_ratio: float = 1.6
    """VDOP / HDOP."""
    fix_burst_tau_s: float = 10.0
    """Correlation time of the indoor fix / no-fix bursts (s)."""


@dataclass
class HsgpsFixSettings(GpsFixSettings):
    """HSGPS-like fix stream (section ``gps2``): ≈ twice the AGPS errors, more outliers, longer
    TTFF (thesis Tables 2.3/2.4: urban RMS 23 m vs 8.5 m, TTFF 150 s vs 31 s), worse DOPs."""

    ttff_s: float = 150.0
    reacquisition_s: float = 15.0
    open_sigma_m: float = 5.0
    open_white_m: float = 2.0
    open_outlier_probability: float = 0.005
    open_hdop: tuple[float, float] = (0.9, 2.0)
    urban_sigma_m: float = 12.0
    urban_white_m: float = 4.0
    urban_outlier_probability: float = 0.08
    urban_hdop: tuple[float, float] = (2.0, 5.0)
    indoor_fix_probability: float = 0.5
    indoor_sigma_m: float = 40.0
    indoor_white_m: float = 10.0
    indoor_outlier_probability: float = 0.4
    vel_sigma_open_mps: float = 0.2
    vel_sigma_urban_mps: float = 0.6
    vel_sigma_indoor_mps: float = 2.0


@dataclass
class GpsFixes:
    """Simulated fix stream and its truth; fields and units in the module docstring."""

    time_s: np.ndarray
    valid: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    hdop: np.ndarray
    vdop: np.ndarray
    pdop: np.ndarray
    num_sats: np.ndarray
    cn0_dbhz: np.ndarray
    fix_type: np.ndarray
    error_pos_ned_m: np.ndarray
    error_vel_ned_mps: np.ndarray
    is_outlier: np.ndarray
    environment: np.ndarray
    sigma_h_m: np.ndarray
    outages: tuple[tuple[float, float], ...]


def environment_labels(epoch_s: np.ndarray, environment: Sequence[tuple[float, float, str]]):
    """Environment code (index into ``ENVIRONMENTS``) per epoch from labelled intervals."""
    code = np.zeros(epoch_s.shape, dtype=np.int64)
    for start, end, label in environment:
        if label not in ENVIRONMENTS:
            raise ValueError(f"unknown GPS environment {label!r}; use {ENVIRONMENTS}")
        code[(epoch_s >= start) & (epoch_s < end)] = ENVIRONMENTS.index(label)
    return code


def _per_env(s: GpsFixSettings, name: str):
    return [getattr(s, f"{env}_{name}") for env in ENVIRONMENTS]


def _intervals(mask: np.ndarray, t: np.ndarray, dt: float):
    out = []
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0], strict=True):
        out.append((float(t[a]), float(t[b - 1] + dt)))
    return tuple(out)


def simulate_gps_fixes(
    time_s,
    pos_ned_m,
    vel_ned_mps,
    environment: Sequence[tuple[float, float, str]],
    settings: GpsFixSettings,
    rng: np.random.Generator,
) -> GpsFixes:
    """Fix stream for an antenna trajectory (truth arrays at ``time_s``); module docstring."""
    s = settings
    time_s = np.asarray(time_s, dtype=float)
    dt = 1.0 / s.rate_hz
    t = np.arange(np.ceil(time_s[0] * s.rate_hz) * dt, time_s[-1] + 1e-9, dt)
    n = t.size
    pos_true = np.stack([np.interp(t, time_s, pos_ned_m[:, k]) for k in range(3)], axis=1)
    vel_true = np.stack([np.interp(t, time_s, vel_ned_mps[:, k]) for k in range(3)], axis=1)
    env = environment_labels(t, environment)

    # geometry: HDOP and satellites from one slow unit GM mapped to the environment's range
    unit_geom = ndtr(gauss_markov(n, dt, 1.0, s.hdop_tau_s, rng))
    hdop_rng = np.array(_per_env(s, "hdop"), dtype=float)[env]
    hdop = hdop_rng[:, 0] * (hdop_rng[:, 1] / hdop_rng[:, 0]) ** unit_geom
    hdop_ref = np.sqrt(hdop_rng[:, 0] * hdop_rng[:, 1])
    sats_rng = np.array(_per_env(s, "sats"), dtype=float)[env]
    num_sats = np.rint(sats_rng[:, 1] - unit_geom * (sats_rng[:, 1] - sats_rng[:, 0])).astype(int)
    vdop = s.vdop_ratio * hdop
    pdop = np.hypot(hdop, vdop)

    # position errors
    scale = hdop / hdop_ref
    sigma_h = np.array(_per_env(s, "sigma_m"))[env] * scale
    tau = np.array(_per_env(s, "tau_s"))[env]
    white = np.array(_per_env(s, "white_m"))[env] * scale
    axis_factor = np.array([1.0, 1.0, s.vertical_factor])
    gm = gauss_markov(n, dt, sigma_h[:, None] * axis_factor, np.repeat(tau[:, None], 3, 1), rng,
                      (3,))
    err = gm + white[:, None] * axis_factor * rng.standard_normal((n, 3))

    # outliers
    p_out = np.array(_per_env(s, "outlier_probability"))[env]
    is_outlier = rng.uniform(size=n) < p_out
    out_max = np.where(env == 2, s.indoor_outlier_max_m, s.outlier_max_m)
    mag = s.outlier_min_m + rng.uniform(size=n) * (out_max - s.outlier_min_m)
    azim = rng.uniform(0.0, 2.0 * np.pi, n)
    jump = np.stack([mag * np.cos(azim), mag * np.sin(azim),
                     0.5 * s.vertical_factor * mag * rng.standard_normal(n)], axis=1)
    err = err + np.where(is_outlier[:, None], jump, 0.0)

    # velocity errors
    vel_sigma = np.array([s.vel_sigma_open_mps, s.vel_sigma_urban_mps, s.vel_sigma_indoor_mps])[env]
    vel_sigma = vel_sigma * scale
    vgm = gauss_markov(n, dt, vel_sigma[:, None] * axis_factor, s.vel_tau_s * np.ones((n, 3)), rng,
                       (3,))
    verr = vgm + s.vel_white_fraction * (vel_sigma[:, None] * axis_factor) * rng.standard_normal(
        (n, 3))

    # availability: TTFF, indoor bursts, reacquisition after outages
    burst = ndtr(gauss_markov(n, dt, 1.0, s.fix_burst_tau_s, rng)) < s.indoor_fix_probability
    possible = (env != 2) | burst
    valid = np.zeros(n, dtype=bool)
    gap = np.inf  # seconds without a possible fix
    wait_until = time_s[0] + s.ttff_s
    for k in range(n):
        if not possible[k]:
            gap += dt
            continue
        if gap >= s.reacquisition_after_outage_s and k > 0 and t[k] >= time_s[0] + s.ttff_s:
            wait_until = max(wait_until, t[k] + s.reacquisition_s)
        gap = 0.0
        valid[k] = t[k] >= wait_until
    is_outlier &= valid

    # C/N0 per channel: slow per-channel GM mapped into the environment's range, sorted
    cn0_rng = np.array(_per_env(s, "cn0_dbhz"), dtype=float)[env]
    unit_cn0 = ndtr(gauss_markov(n, dt, 1.0, 30.0, rng, (MAX_CHANNELS,)))
    cn0 = cn0_rng[:, :1] + unit_cn0 * (cn0_rng[:, 1:] - cn0_rng[:, :1])
    cn0 = -np.sort(-cn0, axis=1)
    cn0[np.arange(MAX_CHANNELS)[None, :] >= num_sats[:, None]] = np.nan

    pos = np.where(valid[:, None], pos_true + err, np.nan)
    vel = np.where(valid[:, None], vel_true + verr, np.nan)
    return GpsFixes(
        time_s=t, valid=valid, pos_ned_m=pos, vel_ned_mps=vel, hdop=hdop, vdop=vdop, pdop=pdop,
        num_sats=np.where(valid, num_sats, 0), cn0_dbhz=cn0, fix_type=np.where(valid, 3, 0),
        error_pos_ned_m=err, error_vel_ned_mps=verr, is_outlier=is_outlier,
        environment=np.array(ENVIRONMENTS)[env], sigma_h_m=sigma_h,
        outages=_intervals(~valid, t, dt),
    )
