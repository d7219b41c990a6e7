"""GPS quality monitoring of the pedestrian hybrid (thesis §6.3.3.2–6.3.3.3).

Every rule is a switch in :class:`QualityRules`; every decision carries its reason (a short
text, e.g. ``"HDOP 3.1 >= 2.5"``). Two kinds of rules:

* **pre-filter** (:meth:`QualityMonitor.screen`, per epoch, no filter state needed):
  ``hdop`` (HDOP < ``hdop_max``), ``cn0`` (4th-worst C/N0 of the satellites used >
  ``cn0_4th_min_dbhz``; skipped with no per-satellite C/N0), ``motion`` (the GPS motion agrees
  with the accelerometer motion state: GPS speed above ``moving_speed_mps`` while the walker is
  detected standing, or any speed above ``max_speed_mps``, rejects the epoch);
* **in-filter** (applied by :class:`estimators.hybrid.loose_ped_ekf.PedestrianHybridEkf`):
  ``nis`` (χ² gate on the position innovation, ``nis_probability``) and ``coefficients`` (the
  speed-coefficient variability check: when the speed update moves the modelled speed at the
  current features by more than ``coef_jump_mps`` from the speed with the previous minute's mean
  coefficients, the epoch is rejected and the coefficients are replaced by that mean).

``GpsEpoch`` holds one epoch: time ns, N/E from the shared origin (m), the 2×2 N/E covariance
(m², NaN when unknown), horizontal velocity N/E (m/s, NaN when unknown), HDOP, 4th-worst C/N0
(dB-Hz, NaN when unknown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2


@dataclass
class QualityRules:
    hdop: bool = True
    hdop_max: float = 2.5
    cn0: bool = True
    cn0_4th_min_dbhz: float = 25.0
    motion: bool = True
    moving_speed_mps: float = 1.0
    max_speed_mps: float = 3.0
    nis: bool = True
    nis_probability: float = 0.999
    coefficients: bool = True
    coef_jump_mps: float = 0.15
    coef_window_s: float = 60.0

    @property
    def nis_gate(self) -> float:
        """χ² (2 dof) threshold of the position NIS."""
        return float(chi2.ppf(self.nis_probability, 2))


@dataclass
class GpsEpoch:
    t_ns: int
    pos_ne_m: np.ndarray
    cov_ne_m2: np.ndarray
    vel_ne_mps: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    hdop: float = float("nan")
    cn0_4th_dbhz: float = float("nan")

    @property
    def speed_mps(self) -> float:
        return float(math.hypot(*self.vel_ne_mps))


@dataclass
class Decision:
    accepted: bool
    reasons: list[str] = field(default_factory=list)

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons) if self.reasons else "accepted"


class QualityMonitor:
    """Pre-filter screening of GPS epochs (module doc)."""

    def __init__(self, rules: QualityRules):
        self.rules = rules

    def screen(self, ep: GpsEpoch, walking: bool) -> Decision:
        r = self.rules
        reasons = []
        if r.hdop and np.isfinite(ep.hdop) and not ep.hdop < r.hdop_max:
            reasons.append(f"HDOP {ep.hdop:.1f} >= {r.hdop_max:g}")
        if r.cn0 and np.isfinite(ep.cn0_4th_dbhz) and not ep.cn0_4th_dbhz > r.cn0_4th_min_dbhz:
            reasons.append(f"4th-worst C/N0 {ep.cn0_4th_dbhz:.1f} <= {r.cn0_4th_min_dbhz:g} dB-Hz")
        if r.motion and np.isfinite(ep.speed_mps):
            if ep.speed_mps > r.max_speed_mps:
                reasons.append(f"GPS speed {ep.speed_mps:.1f} m/s > {r.max_speed_mps:g} m/s")
            elif ep.speed_mps > r.moving_speed_mps and not walking:
                reasons.append(f"GPS moving at {ep.speed_mps:.1f} m/s, accelerometer: standing")
        return Decision(not reasons, reasons)
