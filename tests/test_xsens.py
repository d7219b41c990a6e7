"""Xsens MT binary protocol: framing, configuration frames, MTData2/MTData decoding against
MT Manager's decoded values and the real .mtb log."""

from __future__ import annotations

import math
import re

import pytest

from recorders import mtmanager, xsens

GOLDEN = "xsens-mti-golden/mtmanager_packets.md"
MTB = "opensim-xsens/MT_012005D6_031.mtb"

_NAMES = {
    "PacketCounter": "packet_counter", "SampleTimeFine": "sample_time_fine",
    "Quaternion": "quaternion_wxyz", "Acceleration": "acceleration_mps2",
    "DeltaV": "delta_v_mps", "FreeAcceleration": "free_acceleration_mps2",
    "RateOfTurn": "rate_of_turn_radps", "DeltaQ": "delta_q",
    "MagneticField": "magnetic_field_au", "Temperature": "temperature_degC",
    "BaroPressure": "baro_pressure_Pa", "StatusWord": "status_word",
}


def _golden_packets(path):
    text = path.read_text()
    blocks = re.findall(r"## Raw Data\s*```\s*([0-9A-Fa-f ]+?)\s*```\s*## Decoded Info\s*```\s*"
                        r"(\{.*?\})\s*```", text, re.S)
    out = []
    for raw, decoded in blocks:
        items = re.findall(r"\((\w+)(?:\|[\w|]+)?, (\d+) bytes, (\(.*?\)|[^)]+)\)", decoded)
        out.append((bytes.fromhex(raw), items))
    return out


def test_golden_packets_match_mt_manager(shared):
    packets = _golden_packets(shared(GOLDEN))
    assert len(packets) == 6
    checked = 0
    for raw, items in packets:
        pkt = xsens.decode_mtdata2(raw)
        assert pkt.unknown == [] and pkt.bad_items == 0
        assert len(items) == len(pkt.fmt) + sum(
            getattr(pkt, n) is not None for n in ("packet_counter", "sample_time_fine",
                                                  "baro_pressure_Pa", "status_word"))
        for name, _size, value in items:
            field = _NAMES[name]
            got = getattr(pkt, field)
            if name == "StatusWord":
                assert got == int(value.strip(), 2)
            elif value.startswith("("):
                want = [float(v) for v in re.findall(r":\s*(-?[\d.]+)", value)]
                assert len(want) == len(got)
                for g, w in zip(got, want, strict=False):
                    assert g == pytest.approx(w, abs=6e-9, rel=2e-7), (name, got, want)
            elif name in ("Temperature",):
                assert got == pytest.approx(float(value.split(":")[1]), abs=1e-8)
            elif name == "BaroPressure":
                assert got == int(value.split(":")[1])
            else:
                assert got == int(value)
            checked += 1
    assert checked == sum(len(items) for _, items in packets) == 57


def test_golden_packet_in_a_frame_and_messages(shared):
    raw, _ = _golden_packets(shared(GOLDEN))[3]  # temp, mag, baro present
    frame = xsens.build_frame(xsens.MID_MTDATA2, raw)
    assert frame[:3] == b"\xfa\xff\x36" and frame[3] == len(raw)
    frames, stats = xsens.parse_frames(b"\x00\x12" + frame + b"\xfa")
    assert [f.payload for f in frames] == [raw] and stats.skipped_bytes == 3
    pkt = xsens.decode_mtdata2(frames[0].payload)
    msgs = xsens.to_messages(pkt, 123, mag_tesla_per_au=50e-6)
    kinds = {type(m).__name__: m for m in msgs}
    assert set(kinds) == {"Imu", "MagneticField", "Temperature", "FluidPressure"}
    imu = kinds["Imu"]
    assert imu.accel_mps2 == pytest.approx((-0.05550629, 9.8146553, 0.21842313), abs=1e-7)
    assert imu.gyro_radps == pytest.approx((0.0213176, -0.00327826, -0.00163019), abs=1e-7)
    x, y, z, w = imu.orientation_xyzw
    assert (w, x, y, z) == pytest.approx((0.71045315, 0.69453555, -0.07777759, -0.08262789),
                                         abs=1e-7)
    assert kinds["MagneticField"].field_T == pytest.approx(
        (-0.49215657 * 50e-6, 0.7022174 * 50e-6, -1.25496686 * 50e-6), rel=1e-6)
    assert kinds["Temperature"].temperature_degC == 37.625
    assert kinds["FluidPressure"].pressure_Pa == 100065.0


def test_configuration_frames_match_mt_manager_capture():
    # checksums as captured in mtmanager_packets.md (bytes written by MT Manager)
    assert xsens.build_goto_config() == bytes.fromhex("faff3000d1")
    assert xsens.build_frame(xsens.MID_INIT_MT) == bytes.fromhex("faff0200ff")
    assert xsens.build_req_fw_rev() == bytes.fromhex("faff1200ef")
    assert xsens.build_frame(xsens.MID_REQ_CONFIGURATION) == bytes.fromhex("faff0c00f5")
    items = [(0x1020, 0xFFFF), (0x1060, 0xFFFF), (0x2010, 400), (0x4020, 400), (0x4010, 400),
             (0x4030, 400), (0x8020, 400), (0x8030, 400), (0xC020, 100), (0x0810, 10),
             (0x3010, 50), (0xE020, 0xFFFF)]
    frame = xsens.build_set_output_configuration(items)
    assert frame[:4] == bytes.fromhex("faffc030")
    assert frame[4:-1].hex().upper() == (
        "10 20 FF FF 10 60 FF FF 20 10 01 90 40 20 01 90 40 10 01 90 40 30 01 90 80 20 01 90 "
        "80 30 01 90 C0 20 00 64 08 10 00 0A 30 10 00 32 E0 20 FF FF").replace(" ", "")
    assert xsens.parse_output_configuration(frame[4:-1]) == items
    assert xsens.build_set_baudrate(115200)[4] == 0x02
    assert xsens.build_goto_measurement() == bytes.fromhex("faff1000f1")
    assert xsens.build_ack(xsens.MID_GOTO_CONFIG) == bytes.fromhex("faff3100d0")
    with pytest.raises(ValueError):
        xsens.build_set_baudrate(12345)
    did = xsens.parse_frames(xsens.build_device_id(0x037003F8))[0][0]
    assert did.name == "DeviceID" and xsens.parse_device_id(did.payload) == 0x037003F8
    pc = xsens.parse_frames(xsens.build_product_code("MTi-300-2A5G4"))[0][0]
    assert xsens.parse_product_code(pc.payload) == "MTi-300-2A5G4"


def test_extended_length_frame():
    payload = bytes(range(256)) * 3
    frame = xsens.build_frame(0x98, payload, bid=2)
    assert frame[3] == 0xFF and int.from_bytes(frame[4:6], "big") == len(payload)
    frames, stats = xsens.parse_frames(frame)
    assert frames == [xsens.XbusFrame(2, 0x98, payload)] and stats.bad_checksum == 0
    bad = bytearray(frame)
    bad[100] ^= 0x01
    frames, stats = xsens.parse_frames(bytes(bad) + frame)
    assert frames == [xsens.XbusFrame(2, 0x98, payload)] and stats.bad_checksum >= 1


@pytest.mark.parametrize("prec", [xsens.PREC_FLOAT32, xsens.PREC_FP1220, xsens.PREC_FP1632,
                                  xsens.PREC_FLOAT64])
@pytest.mark.parametrize("coord", [xsens.COORD_ENU, xsens.COORD_NED, xsens.COORD_NWU])
def test_precisions_and_coordinate_flags(prec, coord):
    pkt = xsens.MtData2Packet(
        packet_counter=7, sample_time_fine=123456, sample_time_coarse=12,
        utc=xsens.UtcTime(250_000_000, 2024, 2, 29, 23, 59, 58, 0x07),
        acceleration_mps2=(0.125, -1.5, -9.80665), rate_of_turn_radps=(0.01, -0.02, 0.5),
        magnetic_field_au=(0.3, -0.1, 0.9), temperature_degC=25.5, baro_pressure_Pa=101325,
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), euler_deg=(10.0, -20.0, 170.0),
        rotation_matrix=(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0), status_word=0x400003,
        delta_q=(1.0, 1e-4, -2e-4, 3e-4), delta_v_mps=(0.001, 0.002, -0.098))
    payload = xsens.encode_mtdata2(pkt, precision=prec, coord=coord)
    got = xsens.decode_mtdata2(payload)
    tol = {xsens.PREC_FLOAT32: 1e-6, xsens.PREC_FP1220: 1e-6, xsens.PREC_FP1632: 1e-9,
           xsens.PREC_FLOAT64: 1e-15}[prec]
    for name in xsens.FLOAT_FIELD_XDI:
        want = getattr(pkt, name)
        if want is None:
            assert getattr(got, name) is None
            continue
        assert got.fmt[name] == prec | coord
        assert getattr(got, name) == pytest.approx(want, abs=tol * 10, rel=tol)
    assert got.utc == pkt.utc and got.utc.to_ns() == 1709251198_250_000_000
    assert xsens.packet_stamp_ns(got) == 1709251198_250_000_000
    assert xsens.sample_time_s(got) == pytest.approx(12.3456)
    assert (got.packet_counter, got.baro_pressure_Pa, got.status_word) == (7, 101325, 0x400003)
    imu = next(m for m in xsens.to_messages(got, 0) if type(m).__name__ == "Imu")
    if coord == xsens.COORD_NED:  # sensor FRD -> FLU
        assert imu.accel_mps2 == pytest.approx((0.125, 1.5, 9.80665), abs=1e-5)
    else:
        assert imu.accel_mps2 == pytest.approx((0.125, -1.5, -9.80665), abs=1e-5)


def _rotate(q_wxyz, v):
    w, x, y, z = q_wxyz
    r = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return [sum(r[i][j] * v[j] for j in range(3)) for i in range(3)]


def test_orientation_to_enu_flu():
    # device x pointing north, level: NED identity (FRD = NED), NWU identity, ENU yaw +90 deg
    h = math.sqrt(0.5)
    for q, coord in (((1.0, 0, 0, 0), "NED"), ((1.0, 0, 0, 0), "NWU"), ((h, 0, 0, h), "ENU")):
        q_enu = xsens.orientation_enu_flu(q, coord)
        assert _rotate(q_enu, [1, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)  # x -> north
        assert _rotate(q_enu, [0, 0, 1]) == pytest.approx([0, 0, 1], abs=1e-12)  # z up


def test_unknown_and_malformed_items_are_counted():
    payload = bytes.fromhex("1020 02 0102") + bytes.fromhex("7777 03 aabbcc") + bytes.fromhex(
        "4020 05 0000000000") + bytes.fromhex("8020 0c 00")
    pkt = xsens.decode_mtdata2(payload)
    assert pkt.packet_counter == 0x0102
    assert pkt.unknown == [(0x7777, b"\xaa\xbb\xcc")]
    assert pkt.acceleration_mps2 is None and pkt.bad_items == 2


def test_dq_dv_give_imu_rates():
    pkt = xsens.MtData2Packet(delta_v_mps=(0.0, 0.0, 0.0981),
                              delta_q=(math.cos(0.005), 0.0, 0.0, math.sin(0.005)))
    imu = xsens.to_messages(pkt, 5, sample_period_s=0.01)[0]
    assert imu.accel_mps2 == pytest.approx((0, 0, 9.81))
    assert imu.gyro_radps == pytest.approx((0, 0, 1.0))


@pytest.mark.parametrize("settings", [
    xsens.OS_TIMESTAMP_COUNTER, xsens.OS_TIMESTAMP_COUNTER | xsens.OS_ORIENT_EULER,
    xsens.OS_ORIENT_MATRIX | xsens.OS_FORMAT_FP1220 | xsens.OS_COORD_NED,
    xsens.OS_TIMESTAMP_COUNTER | xsens.OS_FORMAT_FP1632 | xsens.OS_CAL_NO_MAG,
    xsens.OS_FORMAT_DOUBLE | xsens.OS_TIMESTAMP_UTC | xsens.OS_TIMESTAMP_COUNTER,
])
def test_legacy_mtdata(settings):
    mode = xsens.OM_TEMPERATURE | xsens.OM_CALIBRATED | xsens.OM_ORIENTATION | xsens.OM_STATUS
    data = xsens.LegacyMtData(
        temperature_degC=31.25, acceleration_mps2=(0.1, 0.2, 9.8),
        rate_of_turn_radps=(0.01, 0.02, 0.03), magnetic_field_au=(0.5, 0.1, -0.8),
        quaternion_wxyz=(0.5, 0.5, 0.5, 0.5), euler_deg=(1.0, 2.0, 3.0),
        rotation_matrix=(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), status=3,
        sample_counter=65535, utc=xsens.UtcTime(5, 2010, 1, 2, 3, 4, 5, 4))
    payload = xsens.encode_mtdata(data, mode, settings)
    assert len(payload) == xsens.legacy_payload_size(mode, settings)
    got = xsens.decode_mtdata(payload, mode, settings)
    assert xsens.decode_mtdata(payload + b"\x00", mode, settings) is None
    assert got.temperature_degC == pytest.approx(31.25, abs=1e-6)
    assert got.acceleration_mps2 == pytest.approx((0.1, 0.2, 9.8), abs=1e-6)
    assert got.status == 3 and got.coord_ned == bool(settings & xsens.OS_COORD_NED)
    om = (settings >> 2) & 3
    if om == 0:
        assert got.quaternion_wxyz == pytest.approx((0.5,) * 4, abs=1e-6)
    elif om == 1:
        assert got.euler_deg == pytest.approx((1.0, 2.0, 3.0), abs=1e-6)
    else:
        assert got.rotation_matrix == pytest.approx(data.rotation_matrix, abs=1e-6)
    if settings & xsens.OS_CAL_NO_MAG:
        assert got.magnetic_field_au is None
    if settings & xsens.OS_TIMESTAMP_COUNTER:
        assert got.sample_counter == 65535
    if settings & xsens.OS_TIMESTAMP_UTC:
        assert got.utc == data.utc
    assert any(type(m).__name__ == "Imu" for m in xsens.to_messages(got, 1))


def test_real_mtb_all_frames_and_counts(shared):
    log = mtmanager.read_mtb(shared(MTB))
    assert log.stats.frames == 20252 and len(log.frames) == 20252
    assert (log.stats.bad_checksum, log.stats.resyncs, log.stats.skipped_bytes) == (0, 0, 0)
    assert log.stats.truncated == 0 and log.stats.bytes_in == 1_652_104
    expected_mtdata2 = {1: 3370, 2: 3369, 3: 3370, 4: 3369, 5: 3370}
    assert {b: log.mtdata2_count(b) for b in range(1, 6)} == expected_mtdata2
    assert log.counts[(0xFF, 0x46)] == 3386 and log.counts[(0xFF, xsens.MID_CONFIGURATION)] == 1
    assert sum(log.counts[(b, 0x91)] for b in range(1, 6)) == 10
    assert sum(log.counts[(b, 0x98)] for b in range(1, 6)) == 5
    assert log.devices == {0xFF: 0x012005D6, 1: 0x00B421AF, 2: 0x00B42263, 3: 0x00B42268,
                           4: 0x00B42279, 5: 0x00B4227B}
    cfg = log.configuration
    assert cfg.sample_rate_hz == 100.0 and cfg.date == "20180927"
    assert [d.device_id for d in cfg.devices] == [0x00B421AF, 0x00B42263, 0x00B42268,
                                                  0x00B42279, 0x00B4227B]
    assert not log.unknown_xdi and log.bad_items == 0


def test_mtb_snapshots_match_mt_manager_exports(shared):
    log = mtmanager.read_mtb(shared(MTB))
    by_bid: dict[int, dict[int, xsens.AwindaSnapshot]] = {}
    for bid, pkt in log.packets():
        assert pkt.snapshot is not None and pkt.rssi_dbm is not None
        by_bid.setdefault(bid, {})[pkt.snapshot.frame_number & 0xFFFF] = pkt.snapshot
    bid_of = {dev: bid for bid, dev in log.devices.items()}
    for dev in ("00B421AF", "00B42263", "00B42268", "00B42279", "00B4227B"):
        exp = mtmanager.read_mt_export(shared(f"opensim-xsens/MT_012005D6_031-000_{dev}.txt"))
        snaps = by_bid[bid_of[int(dev, 16)]]
        mag = [exp.data[f"Mag_{a}"] for a in "XYZ"]
        matched = 0
        for i, pc in enumerate(exp.data["PacketCounter"]):
            s = snaps[int(pc)]
            assert s.magnetic_field_au == pytest.approx([m[i] for m in mag], abs=6e-7)
            matched += 1
        assert matched == len(exp) >= 3368
    msgs = mtmanager.mtb_to_messages(log, 1)
    stamps = [m.stamp_ns for m in msgs]
    assert stamps == sorted(stamps) and len(msgs) == 2 * 3370
