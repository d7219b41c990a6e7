"""GPS quality monitoring of the pedestrian hybrid (thesis §6.3.3.2–6.3.3.3).

Every rule is a switch in :class:`QualityRules`; every decision carries its reason (a short
text, e.g. ``"HDOP 3.1 >= 2.5"``). Two kinds of rules:

* **pre-filter** (:meth:`QualityMonitor.screen`, per epoch, no filter state needed): ``hdop``
  (HDOP < ``hdop_max``), ``accuracy`` (the receiver's reported horizontal accuracy ``√(½·trace
  C)`` < ``accuracy_max_m``; skipped when the fix has no covariance — not a thesis rule: the
  reported accuracy folds the environment (multipath, signal level) into the DOP, so it
  separates wild fixes from merely poor geometry better than HDOP alone), ``cn0`` (4th-worst
  C/N0 of the satellites used > ``cn0_4th_min_dbhz``; skipped with no per-satellite C/N0),
  ``motion`` (the GPS motion agrees with the accelerometer motion state: GPS speed above
  ``moving_speed_mps`` while the walker is detected standing, or any speed above
  ``max_speed_mps``, rejects the epoch);
* **in-filter** (applied by :class:`estimators.hybrid.loose_ped_ekf.PedestrianHybridEkf`):
  ``nis`` (χ² gate on the position innovation, ``nis_probability``; when every fix that passed
  the pre-filter has failed the gate for ``nis_recovery_s`` and their innovations agree — ≥ 3
  fixes, RMS spread < the mean innovation's length: the filter, not the fixes, has drifted, e.g.
  after an outage — the position covariance is inflated by the innovation and the fix is used:
  a recovery step not in the thesis, 0 disables it) and ``coefficients`` (the
  speed-coefficient variability check: when the speed update moves the modelled speed at the
  current features by more than ``coef_jump_mps`` from the speed with the previous minute's mean
  coefficients, the epoch is rejected and the coefficients are replaced by that mean).

``GpsEpoch`` holds one epoch: time ns, N/E from the shared origin (m), the 2×2 N/E covariance
(m², NaN when unknown), horizontal velocity N/E (m/s, NaN when unknown), HDOP, 4th-worst C/N0
(dB-Hz, NaN when unknown).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2


@functools.lru_cache(maxsize=32)
def _chi2_2dof(probability: float) -> float:
    """χ² quantile, 2 degrees of freedom (cached: one gate per epoch otherwise costs ~0.1 ms)."""
    return float(chi2.ppf(probability, 2))


@dataclass
class QualityRules:
    hdop: bool = True
    hdop_max: float = 2.5
    accuracy: bool = False
    accuracy_max_m: float = 10.0
    cn0: bool = True
    cn0_4th_min_dbhz: float = 25.0
    motion: bool = True
    moving_speed_mps: float = 1.0
    max_speed_mps: float = 3.0
    nis: bool = True
    nis_probability: float = 0.999
    nis_recovery_s: float = 3.0
    coefficients: bool = True
    coef_jump_mps: float = 0.15
    coef_window_s: float = 60.0

    @property
    def nis_gate(self) -> float:
        """χ² (2 dof) threshold of the position NIS."""
        return _chi2_2dof(self.nis_probability)


@dataclass
class GpsEpoch:
    t_ns: int
    pos_ne_m: np.ndarray
    cov_ne_m2: np.ndarray
    vel_ne_mps: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    hdop: float = float("nan")
    cn0_4th_dbhz: float = float("nan")

    @property
    def accuracy_m(self) -> float:
        """Reported horizontal accuracy √(½·trace C) (m; NaN without a covariance)."""
        c = self.cov_ne_m2
        if not np.isfinite(c).all() or c[0, 0] <= 0:
            return float("nan")
        return float(math.sqrt(0.5 * (c[0, 0] + c[1, 1])))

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
        acc = ep.accuracy_m
        if r.accuracy and np.isfinite(acc) and not acc < r.accuracy_max_m:
            reasons.append(f"reported accuracy {acc:.1f} m >= {r.accuracy_max_m:g} m")
        if r.cn0 and np.isfinite(ep.cn0_4th_dbhz) and not ep.cn0_4th_dbhz > r.cn0_4th_min_dbhz:
            reasons.append(f"4th-worst C/N0 {ep.cn0_4th_dbhz:.1f} <= {r.cn0_4th_min_dbhz:g} dB-Hz")
        speed = ep.speed_mps
        if r.motion and math.isfinite(speed):
            if speed > r.max_speed_mps:
                reasons.append(f"GPS speed {speed:.1f} m/s > {r.max_speed_mps:g} m/s")
            elif speed > r.moving_speed_mps and not walking:
                reasons.append(f"GPS moving at {speed:.1f} m/s, accelerometer: standing")
        return Decision(not reasons, reasons)
