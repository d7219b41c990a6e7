"""Simulated devices on pseudo-terminals: real protocol bytes through pyserial."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import serial

from recorders import nmea, ubx, xsens
from recorders.devices import GpsDevice, MtiDevice
from recorders.serial_io import PortIO, open_port
from recorders.simdevices import FixArrays, ImuArrays, SimBaro, SimGps, SimMti


def _read_for(port, seconds):
    out = bytearray()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        out += port.read(max(1, port.in_waiting))
    return bytes(out)


def _request(port, frame, mid, timeout_s=1.0):
    port.write(frame)
    parser = xsens.XbusParser()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for fr in parser.feed(port.read(max(1, port.in_waiting))):
            if fr.mid in (mid, xsens.MID_ERROR):
                return fr
    raise AssertionError(f"no answer 0x{mid:02X}")


def test_mti_config_exchange_and_stream(tmp_path):
    rng = np.random.default_rng(3)
    n = 5000
    src = ImuArrays(1000.0, rng.normal(0, 1, (n, 3)), rng.normal(0, 0.1, (n, 3)),
                    rng.normal(0, 0.5, (n, 3)), np.full(n, 30.0), np.full(n, 99_000.0))
    sim = SimMti(tmp_path / "mti", source=src, rate_hz=1000, device_id=0xCAFE0001,
                 product_code="MTi-680G").start()
    port = open_port(sim.link_path, 921600)
    try:
        assert sim.wait_connected()
        assert _request(port, xsens.build_goto_config(), xsens.MID_GOTO_CONFIG_ACK)
        assert xsens.parse_device_id(_request(port, xsens.build_req_did(),
                                              xsens.MID_DEVICE_ID).payload) == 0xCAFE0001
        assert xsens.parse_product_code(_request(port, xsens.build_req_product_code(),
                                                 xsens.MID_PRODUCT_CODE).payload) == "MTi-680G"
        bad = _request(port, xsens.build_set_output_configuration(
            [(xsens.XDI_ACCELERATION, 300)]), xsens.MID_SET_OUTPUT_CONFIGURATION_ACK)
        assert bad.mid == xsens.MID_ERROR  # 300 Hz does not divide the 1 kHz base rate
        items = [(xsens.XDI_PACKET_COUNTER, 0xFFFF), (xsens.XDI_SAMPLE_TIME_FINE, 0xFFFF),
                 (xsens.XDI_ACCELERATION | xsens.PREC_FLOAT64, 500),
                 (xsens.XDI_RATE_OF_TURN | xsens.PREC_FP1632, 500),
                 (xsens.XDI_MAGNETIC_FIELD, 100), (xsens.XDI_UTC_TIME, 0xFFFF)]
        ack = _request(port, xsens.build_set_output_configuration(items),
                       xsens.MID_SET_OUTPUT_CONFIGURATION_ACK)
        granted = dict(xsens.parse_output_configuration(ack.payload))
        assert xsens.XDI_UTC_TIME not in granted  # no GNSS on this simulated unit
        assert granted[xsens.XDI_ACCELERATION | xsens.PREC_FLOAT64] == 500
        assert not _read_for(port, 0.1)  # config mode: silent
        assert _request(port, xsens.build_goto_measurement(), xsens.MID_GOTO_MEASUREMENT_ACK)
        data = _read_for(port, 0.6)
    finally:
        port.close()
        sim.stop()
    assert sim.commands[:3] == ["GoToConfig", "ReqDID", "ReqProductCode"]
    frames, stats = xsens.parse_frames(data)
    pkts = [xsens.decode_mtdata2(f.payload) for f in frames if f.mid == xsens.MID_MTDATA2]
    assert len(pkts) > 100 and stats.bad_checksum == 0
    counters = np.array([p.packet_counter for p in pkts])
    assert np.all(np.diff(counters) == 1)
    fine = np.array([p.sample_time_fine for p in pkts])
    assert np.all(np.diff(fine) == 20)  # 500 Hz in 10 kHz ticks
    assert sum(p.magnetic_field_au is not None for p in pkts) in range(len(pkts) // 5 - 1,
                                                                       len(pkts) // 5 + 2)
    # sample index since power-up = packet counter x 2 (500 Hz out of the 1 kHz source)
    for p in pkts:
        i = 2 * p.packet_counter
        np.testing.assert_array_equal(p.acceleration_mps2, src.accel_mps2[i])  # float64 exact
        np.testing.assert_allclose(p.rate_of_turn_radps, src.gyro_radps[i], atol=1e-9)  # fp16.32
    assert set(2 * counters) <= set(sim.sent)
    assert pkts[0].fmt["acceleration_mps2"] == xsens.PREC_FLOAT64


def test_mti_device_configure_against_sim(tmp_path):
    sim = SimMti(tmp_path / "mti", rate_hz=100, utc=True).start()
    port = open_port(sim.link_path, 921600)
    seen = []
    try:
        assert sim.wait_connected()
        dev = MtiDevice(rate_hz=100)
        info = dev.configure(PortIO(port, lambda t, d: seen.append(d)))
        data = _read_for(port, 0.3)
    finally:
        port.close()
        sim.stop()
    assert "MTi-630" in info and "0123ABCD" in info and "not available" not in info
    msgs = dev.decode(time.time_ns(), data)
    imu = [m for t, m in msgs if t == "/imu"]
    assert len(imu) >= 20
    # UtcTime present and valid -> the device's UTC is the stamp, 10 ms apart exactly
    st = np.array([m.stamp_ns for m in imu])
    assert np.all(np.diff(st) == 10_000_000)
    assert abs(st[0] - SimMti.utc_t0_ns) < 3600 * 10**9
    assert b"".join(seen)  # answers were handed to the sink (recorded on the raw topic)


def test_unplug_replug_repoints_the_link(tmp_path):
    sim = SimBaro(tmp_path / "dev", rate_hz=20).start()
    try:
        first = os.readlink(sim.link_path)
        port = open_port(sim.link_path, 115200)
        assert sim.wait_connected()
        time.sleep(0.2)
        sim.unplug()
        assert not os.path.lexists(sim.link_path)
        with pytest.raises(serial.SerialException):
            for _ in range(50):
                port.read(100)
        port.close()
        keep = os.openpty()  # hold a pty so the next one cannot reuse the old number
        sim.plug()
        second = os.readlink(sim.link_path)
        assert second != first
        port = open_port(sim.link_path, 115200)
        assert sim.wait_connected()
        assert b"P=" in _read_for(port, 0.3)
        port.close()
        for fd in keep:
            os.close(fd)
    finally:
        sim.stop()
    assert sim.unsent > 0  # samples produced while unplugged were not sent


def test_nothing_is_sent_without_a_listener(tmp_path):
    sim = SimBaro(tmp_path / "dev", rate_hz=50).start()
    time.sleep(0.3)
    sim.stop()
    assert sim.sent == [] and sim.unsent >= 10


@pytest.mark.parametrize("protocol", ["nmea", "ubx", "mixed"])
def test_gps_epochs_decode(tmp_path, protocol):
    src = FixArrays(np.array([45.0, 45.0001, 45.0002]), np.array([7.0, 7.0001, 7.0002]),
                    np.array([300.0, 301.0, 302.0]))
    sim = SimGps(tmp_path / "gps", source=src, protocol=protocol).start()
    port = open_port(sim.link_path, 9600)
    try:
        assert sim.wait_connected()
        deadline = time.monotonic() + 4.5
        data = bytearray()
        while time.monotonic() < deadline and len(sim.sent) < 3:
            data += port.read(max(1, port.in_waiting))
        data += _read_for(port, 0.2)
    finally:
        port.close()
        sim.stop()
    dev = GpsDevice()
    msgs = dev.decode(time.time_ns(), bytes(data)) + dev.finish(time.time_ns())
    fixes = [m for t, m in msgs if t == "/gps/fix"]
    assert [f.stamp_ns for f in fixes] == sim.sent
    assert all(s % 1_000_000_000 == 0 for s in sim.sent)
    k0 = len(src.lat_deg) - len(fixes)
    np.testing.assert_allclose([f.lat_deg for f in fixes], src.lat_deg[k0:], atol=1e-7)
    np.testing.assert_allclose([f.height_m for f in fixes], src.height_m[k0:], atol=2e-3)
    nm = [m for t, m in msgs if t == "/gps/nmea"]
    assert (len(nm) > 0) == (protocol != "ubx")
    if protocol != "nmea":
        assert ubx.MixedStreamParser().feed(bytes(data))
    assert nmea.check_sentence(nm[0].sentence) if nm else True
