"""Inertial navigation for land vehicles (THESIS_NOTES §2.4, §3.4, §5.1, §5.2).

- :mod:`estimators.ins.strapdown_ned`: classical strapdown INS in NED (C-INS / E-INS) and its
  15-state error model;
- :mod:`estimators.ins.loose_ekf`: closed-loop loosely coupled 15-state GNSS/INS EKF with ZUPT and
  non-holonomic constraints (source ``loose``);
- :mod:`estimators.ins.along_track`: the thesis's simplified along-track INS (eq. 6.7–6.10) and the
  IMU-to-car misalignment estimate;
- :mod:`estimators.ins.tight_ekf`: the thesis's 9-state tight EKF (source ``tight``).
"""
