"""CDR mapping: every message type round-trips, and the bulk path equals the per-message path."""

import numpy as np
import pytest

from recorders import cdr
from recorders import messages as m
from tests.recordings import sample_messages


def _equal(a, b):
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray | list | tuple) and len(x) and isinstance(
                x[0], int | float | np.number):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        else:
            assert x == y, name


@pytest.mark.parametrize("topic,msg", sample_messages(), ids=lambda x: getattr(x, "__name__", ""))
def test_round_trip_per_message(topic, msg):
    kind = cdr.KINDS[type(msg)]
    data = cdr.encode(msg)
    assert data[:4] == cdr.ENCAPSULATION
    assert cdr.stamp_ns_of(data) == msg.stamp_ns
    _equal(cdr.decode(kind.schema, data), msg)


FIXED = [(t, x) for t, x in sample_messages() if cdr.KINDS[type(x)].layout is not None]


@pytest.mark.parametrize("topic,msg", FIXED)
def test_bulk_equals_per_message(topic, msg):
    msgs = [msg, msg]
    cols = cdr.messages_to_columns(msgs)
    blobs = cdr.encode_columns(type(msg), cols)
    assert blobs == [cdr.encode(x) for x in msgs]
    back = cdr.decode_records(cdr.KINDS[type(msg)].schema, b"".join(blobs), 2)
    assert cdr.columns_to_messages(type(msg), back) == msgs


def test_imu_without_orientation_uses_ros_convention():
    data = cdr.encode(m.Imu(1, (0, 0, 9.8), (0, 0, 0), None))
    cols = cdr.decode_records("sensor_msgs/msg/Imu", data, 1)
    assert np.isnan(cols["orientation_xyzw"]).all()
    assert cdr.decode("sensor_msgs/msg/Imu", data).orientation_xyzw is None


def test_bulk_handles_other_frame_ids():
    msg = m.MagneticField(5, (1e-5, 2e-5, -3e-5))
    data = cdr.encode(msg, frame_id="mti_sensor_frame")
    cols = cdr.decode_records("sensor_msgs/msg/MagneticField", data, 1)
    np.testing.assert_array_equal(cols["field_T"][0], msg.field_T)


def test_negative_stamps_before_1970():
    msg = m.Temperature(-1_500_000_000, 20.0)
    assert cdr.decode("sensor_msgs/msg/Temperature", cdr.encode(msg)).stamp_ns == msg.stamp_ns


VARIABLE = [(t, x) for t, x in sample_messages()
            if cdr.KINDS[type(x)].layout is None and cdr.KINDS[type(x)].schema in cdr._FAST]
VARIABLE += [("/gnss/raw", m.GnssRaw(5, 1.5, 2300, np.zeros(0, np.uint8), np.zeros(0, np.uint8),
                                     [], *([np.zeros(0)] * 6))),
             ("/gps/quality", m.GpsQuality(7, 0, 1.0, 2.0, 3.0, 0, [
                 m.SatelliteStatus("", 1, 2.0, 3.0, 4.0, False)])),
             ("/truth/events", m.TextEvent(9, "", "é ü — non-ASCII"))]


def _dynamic(schema, data):
    """The reference: mcap_ros2's dynamic decoder and the per-type mapping."""
    kind = cdr.KIND_BY_SCHEMA[schema]
    return kind.from_ros(cdr.decoder_for(schema, cdr.definition(schema))(data))


def _same_outcome(schema, data):
    try:
        want = _dynamic(schema, data)
    except Exception:  # noqa: BLE001 - the reference refuses: so must the direct decoder
        with pytest.raises(Exception):  # noqa: B017
            cdr.decode(schema, data)
        return False
    got = cdr.decode(schema, data)
    assert type(got) is type(want)
    for name in want.__dataclass_fields__:
        a, b = getattr(got, name), getattr(want, name)
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        else:  # repr: exact for floats, NaN equal to NaN, recursive into satellites
            assert type(a) is type(b) and repr(a) == repr(b), name
    return True


@pytest.mark.parametrize("topic,msg", VARIABLE, ids=lambda x: getattr(x, "__name__", ""))
def test_direct_decoder_equals_mcap_ros2_on_good_cut_and_corrupt_records(topic, msg):
    """The direct decoders of the variable-size types give exactly what the dynamic decoder
    gives, and fail exactly where it fails: every truncation, random byte changes, and
    oversized lengths (a uint8[] cut short by the end of the data is not an error there)."""
    schema = cdr.KINDS[type(msg)].schema
    data = cdr.encode(msg)
    assert _same_outcome(schema, data)
    for cut in range(len(data)):
        _same_outcome(schema, data[:cut])
    rng = np.random.default_rng(12)
    for _ in range(300):
        bad = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            bad[int(rng.integers(0, len(bad)))] = int(rng.integers(0, 256))
        _same_outcome(schema, bytes(bad))
    for at in range(4, len(data) - 3, 4):  # a huge length or count anywhere
        _same_outcome(schema, data[:at] + b"\xff\xff\xff\x7f" + data[at + 4:])
    # big-endian data and foreign definitions go through mcap_ros2 itself
    _same_outcome(schema, data[:1] + b"\x00" + data[2:])
