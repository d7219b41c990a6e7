"""Magnetometer model: hard/soft iron, noise, disturbances (thesis §4.2, THESIS_NOTES §3.2).

Public API::

    simulate_mag(truth: DeviceTruth, field_ned_T, settings: MagSettings, rng,
                 disturbances: Sequence[MagDisturbance] | None = None) -> MagSamples
    random_disturbances(start_s, end_s, count, settings, rng) -> list[MagDisturbance]

``field_ned_T`` is the reference geomagnetic field in NED (tesla), (3,) or (N, 3): an INPUT — the
application evaluates the WMM at the scenario site (no I/O here). Model (``m = (1+SF)·m_true +
b + I + n``)::

    mag = S_soft · (R_nbᵀ·(B + d_ned(t)) + d_body(t)) + b_hard + n,   n ~ N(0, (0.2 %·|B|)²)

- hard iron ``b_hard`` (FRD, T) and soft iron ``S_soft`` (symmetric, I + small) from a fixed
  random draw (the device's own signature: the 360° calibration turn at the start of a walk makes
  them observable);
- disturbances (3–20 s, smooth 0.5 s onset/offset), each a :class:`MagDisturbance`:
  ``"magnitude"`` — an extra, slowly varying field fixed in NED (car-park steel, a parked car):
  changes magnitude and dip, detectable; ``"rotation"`` — the field rotated about the vertical
  by 15–60°: magnitude and dip unchanged, undetectable by magnitude/dip checks (the mismatch case
  of DESIGN.md); ``"dashboard"`` — vehicle electronics, a field fixed in the body frame;
- vehicle (``settings.vehicle``): a constant car hard-iron signature and a soft-iron shrink
  (field magnitude ≈ 0.82 of the reference as the thesis measured, Fig. 4.14) on top of the
  device's, and random dashboard disturbances (``dashboard_rate_per_min``).

:class:`MagSamples`: ``time_s`` (N,), ``mag_frd_T`` (N, 3), truth: ``field_ned_T`` (N, 3)
undisturbed reference, ``disturbance_ned_T`` (N, 3) (dashboard fields rotated to NED),
``disturbed`` (N,) bool, ``disturbance_kind`` (N,) int code into ``DISTURBANCE_KINDS``
(0 = none), ``disturbances`` (the intervals), ``hard_iron_frd_T`` (3,), ``soft_iron`` (3, 3).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estimators.frames import quat_conjugate, quat_rotate

from .gait import _smoothstep
from .placement import DeviceTruth

DISTURBANCE_KINDS = ("none", "magnitude", "rotation", "dashboard")
"""Disturbance kind codes of ``MagSamples.disturbance_kind``."""


@dataclass(frozen=True)
class MagDisturbance:
    """One disturbance: ``start_s``..``end_s`` (s), ``kind`` (``"magnitude"``, ``"rotation"`` or
    ``"dashboard"``), ``strength`` (fraction of |B| for field-adding kinds, degrees for
    ``"rotation"``), ``direction`` (unit vector: NED for magnitude, body FRD for dashboard)."""

    start_s: float
    end_s: float
    kind: str
    strength: float
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)


@dataclass
class MagSettings:
    """Magnetometer model (section ``mag``)."""

    noise_fraction: float = 0.002
    """White noise std per axis as a fraction of |B| (0.2 %)."""
    hard_iron_std_fraction: float = 0.05
    """Std of the device hard iron per axis, fraction of |B|."""
    soft_iron_diag_std: float = 0.03
    """Std of the soft-iron diagonal deviation from 1."""
    soft_iron_offdiag_std: float = 0.015
    """Std of the symmetric soft-iron off-diagonal terms."""
    disturbance_times_s: tuple[float, ...] = ()
    """Start times of disturbances (s); used when no explicit list is passed."""
    disturbance_kinds: tuple[str, ...] = ()
    """Kind per disturbance time; empty = alternating magnitude/rotation."""
    disturbance_min_s: float = 3.0
    """Shortest disturbance (s)."""
    disturbance_max_s: float = 20.0
    """Longest disturbance (s)."""
    magnitude_strength_min: float = 0.15
    """Smallest extra field of a magnitude disturbance (fraction of |B|)."""
    magnitude_strength_max: float = 0.8
    """Largest extra field of a magnitude disturbance (fraction of |B|)."""
    rotation_min_deg: float = 15.0
    """Smallest field rotation about the vertical (deg)."""
    rotation_max_deg: float = 60.0
    """Largest field rotation about the vertical (deg)."""
    onset_s: float = 0.5
    """Smooth onset/offset duration of a disturbance (s)."""
    vehicle: bool = False
    """Add the car signature and dashboard disturbances (land vehicle)."""
    car_hard_iron_fraction: float = 0.25
    """Magnitude of the car hard iron (fraction of |B|, fixed in the car/body frame)."""
    car_soft_iron_scale: float = 0.85
    """Isotropic soft-iron shrink of the car body (field magnitude ≈ 0.82 with the hard iron)."""
    dashboard_rate_per_min: float = 1.0
    """Mean number of dashboard disturbances per minute."""
    dashboard_strength_min: float = 0.05
    """Smallest dashboard disturbance (fraction of |B|)."""
    dashboard_strength_max: float = 0.3
    """Largest dashboard disturbance (fraction of |B|)."""


@dataclass
class MagSamples:
    """Simulated magnetometer output and truth; fields and units in the module docstring."""

    time_s: np.ndarray
    mag_frd_T: np.ndarray
    field_ned_T: np.ndarray
    disturbance_ned_T: np.ndarray
    disturbed: np.ndarray
    disturbance_kind: np.ndarray
    disturbances: tuple[MagDisturbance, ...]
    hard_iron_frd_T: np.ndarray
    soft_iron: np.ndarray


def _unit(rng, n=3):
    v = rng.standard_normal(n)
    return v / np.linalg.norm(v)


def _draw(kind: str, start: float, settings: MagSettings, rng) -> MagDisturbance:
    s = settings
    dur = rng.uniform(s.disturbance_min_s, s.disturbance_max_s)
    if kind == "magnitude":
        strength = rng.uniform(s.magnitude_strength_min, s.magnitude_strength_max)
    elif kind == "rotation":
        strength = rng.uniform(s.rotation_min_deg, s.rotation_max_deg) * rng.choice([-1.0, 1.0])
    elif kind == "dashboard":
        strength = rng.uniform(s.dashboard_strength_min, s.dashboard_strength_max)
    else:
        raise ValueError(f"unknown disturbance kind {kind!r}")
    return MagDisturbance(start, start + dur, kind, float(strength), tuple(_unit(rng)))


def random_disturbances(
    start_s: float, end_s: float, count: int, settings: MagSettings, rng: np.random.Generator,
    kinds: Sequence[str] = ("magnitude", "rotation"),
) -> list[MagDisturbance]:
    """``count`` non-overlapping disturbances spread over [start_s, end_s], kinds cycling."""
    if count <= 0:
        return []
    slot = (end_s - start_s) / count
    out = []
    for i in range(count):
        t0 = start_s + i * slot + rng.uniform(0.0, max(0.0, slot - settings.disturbance_max_s))
        out.append(_draw(kinds[i % len(kinds)], t0, settings, rng))
    return out


def _window(t, dist: MagDisturbance, onset: float):
    up = _smoothstep(np.clip((t - dist.start_s) / onset, 0.0, 1.0), 0)
    down = _smoothstep(np.clip((dist.end_s - t) / onset, 0.0, 1.0), 0)
    return up * down


def simulate_mag(
    truth: DeviceTruth,
    field_ned_T,
    settings: MagSettings,
    rng: np.random.Generator,
    disturbances: Sequence[MagDisturbance] | None = None,
) -> MagSamples:
    """Magnetometer samples at the truth's sample times (see the module docstring)."""
    s = settings
    t = truth.time_s
    n = t.size
    field = np.broadcast_to(np.asarray(field_ned_T, dtype=float), (n, 3)).copy()
    b_ref = float(np.median(np.linalg.norm(field, axis=1)))
    hard = s.hard_iron_std_fraction * b_ref * rng.standard_normal(3)
    soft = np.eye(3) + np.diag(s.soft_iron_diag_std * rng.standard_normal(3))
    off = s.soft_iron_offdiag_std * rng.standard_normal(3)
    soft[0, 1] = soft[1, 0] = off[0]
    soft[0, 2] = soft[2, 0] = off[1]
    soft[1, 2] = soft[2, 1] = off[2]
    if s.vehicle:
        hard = hard + s.car_hard_iron_fraction * b_ref * _unit(rng)
        soft = s.car_soft_iron_scale * soft
    if disturbances is None:
        kinds = s.disturbance_kinds or tuple(
            ("magnitude", "rotation")[i % 2] for i in range(len(s.disturbance_times_s)))
        disturbances = [_draw(k, t0, s, rng) for t0, k in zip(s.disturbance_times_s, kinds,
                                                                strict=True)]
        if s.vehicle and n:
            count = rng.poisson(s.dashboard_rate_per_min * (t[-1] - t[0]) / 60.0)
            starts = np.sort(rng.uniform(t[0], t[-1], count))
            disturbances += [_draw("dashboard", float(t0), s, rng) for t0 in starts]
    disturbances = tuple(sorted(disturbances, key=lambda d: d.start_s))
    q_bn = quat_conjugate(truth.quat_nb_wxyz)
    d_ned = np.zeros((n, 3))
    d_body = np.zeros((n, 3))
    kind_code = np.zeros(n, np.int8)
    slow_phase = rng.uniform(0.0, 2.0 * np.pi, max(len(disturbances), 1))
    for i, dist in enumerate(disturbances):
        sel = (t >= dist.start_s) & (t <= dist.end_s)
        if not np.any(sel):
            continue
        w = _window(t[sel], dist, s.onset_s)
        kind_code[sel] = DISTURBANCE_KINDS.index(dist.kind)
        direction = np.asarray(dist.direction)
        if dist.kind == "magnitude":
            slow = 1.0 + 0.15 * np.sin(2.0 * np.pi * 0.2 * t[sel] + slow_phase[i])
            d_ned[sel] += (w * slow * dist.strength * b_ref)[:, None] * direction
        elif dist.kind == "rotation":
            ang = np.deg2rad(dist.strength) * w
            c, sn = np.cos(ang), np.sin(ang)
            fn, fe = field[sel, 0], field[sel, 1]
            d_ned[sel, 0] += c * fn - sn * fe - fn
            d_ned[sel, 1] += sn * fn + c * fe - fe
        else:
            d_body[sel] += (w * dist.strength * b_ref)[:, None] * direction
    m_body = quat_rotate(q_bn, field + d_ned) + d_body
    mag = m_body @ soft.T + hard + s.noise_fraction * b_ref * rng.standard_normal((n, 3))
    return MagSamples(
        time_s=t, mag_frd_T=mag, field_ned_T=field,
        disturbance_ned_T=d_ned + quat_rotate(truth.quat_nb_wxyz, d_body),
        disturbed=kind_code > 0, disturbance_kind=kind_code, disturbances=disturbances,
        hard_iron_frd_T=hard, soft_iron=soft,
    )
