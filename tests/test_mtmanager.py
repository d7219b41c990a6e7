"""MT Manager text exports (both header styles)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recorders import mtmanager


def test_mt2022_export_with_nan_and_orientation_consistency(shared):
    exp = mtmanager.read_mt_export(
        shared("opensim-xsens/MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt"))
    assert exp.device_id == "00B42D4B" and exp.coordinate_system == "ENU"
    assert exp.header["ProductCode"] == "MTW2-3A7G6" and len(exp) == 5 and exp.bad_rows == 0
    assert math.isnan(exp.data["Acc_X"][0]) and exp.data["Acc_Z"][0] == 9.922524
    for i in range(len(exp)):  # quaternion, matrix and Euler columns describe the same attitude
        q = [exp.data[f"Quat_q{k}"][i] for k in range(4)]
        m = np.array([exp.data[f"Mat[{r}][{c}]"][i] for r in (1, 2, 3) for c in (1, 2, 3)])
        qm = mtmanager._rotmat_to_quat(m)
        qe = mtmanager._euler_to_quat(*(exp.data[n][i] for n in ("Roll", "Pitch", "Yaw")))
        sign = 1 if q[0] >= 0 else -1
        assert qm == pytest.approx([sign * c for c in q], abs=2e-5)
        assert abs(sum(a * b for a, b in zip(qe, q, strict=False))) == pytest.approx(1.0, abs=1e-6)
    msgs = mtmanager.export_to_messages(exp)
    assert len(msgs) == 4  # the row with a NaN acceleration is skipped


def test_mt4_exports_and_times(shared):
    exp = mtmanager.read_mt_export(shared("opensim-xsens/MT_012005D6_031-000_00B421AF.txt"))
    assert exp.update_rate_hz == 100.0 and exp.device_id == "00B421AF" and len(exp) == 3369
    assert np.isnan(exp.data["UTC_Year"]).all()
    t = mtmanager.export_times_ns(exp, start_ns=10**18)
    pc = mtmanager.unwrap_counter(exp.data["PacketCounter"])
    assert t[0] == 10**18 and (np.diff(t) == np.diff(pc) * 10_000_000).all()
    msgs = mtmanager.export_to_messages(exp, mag_tesla_per_au=5e-5)
    imu = [m for m in msgs if type(m).__name__ == "Imu"]
    mag = [m for m in msgs if type(m).__name__ == "MagneticField"]
    assert len(imu) == len(mag) == 3369
    assert imu[0].accel_mps2 == (3.030769, 5.254238, -7.714005)
    assert mag[0].field_T == pytest.approx((-0.04541 * 5e-5, -0.266113 * 5e-5, 0.897217 * 5e-5))
    short = mtmanager.read_mt_export(shared("opensim-xsens/MT46_01-000_00B42D4D.txt"))
    assert len(short) == 5 and short.data["PacketCounter"][0] == 4097
    orient_only = mtmanager.read_mt_export(
        shared("opensim-xsens/MT_012005D6-000_sit_to_stand-000_00B421ED.txt"))
    assert len(orient_only) == 1459 and orient_only.update_rate_hz == 40.0
    q = mtmanager.export_orientation(orient_only, 0)
    assert sum(c * c for c in q) == pytest.approx(1.0)


def test_unwrap_counter():
    assert mtmanager.unwrap_counter(np.array([65534, 65535, 0, 2])).tolist() == [
        65534, 65535, 65536, 65538]
