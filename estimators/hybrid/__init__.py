"""Pedestrian GPS/PNS hybridisation (thesis §6.3.3): the closed-loop loose EKF
(:mod:`estimators.hybrid.loose_ped_ekf`) and the GPS quality monitor
(:mod:`estimators.hybrid.gps_quality`)."""

from estimators.hybrid.gps_quality import GpsEpoch, QualityMonitor, QualityRules
from estimators.hybrid.loose_ped_ekf import (
                                             HeadingSpeedState,
                                             HybridInputs,
                                             HybridResult,
                                             HybridSettings,
                                             PedestrianHybridEkf,
                                             run_hybrid,
)

__all__ = ["GpsEpoch", "QualityRules", "QualityMonitor", "HeadingSpeedState", "HybridInputs",
           "HybridResult", "HybridSettings", "PedestrianHybridEkf", "run_hybrid"]
