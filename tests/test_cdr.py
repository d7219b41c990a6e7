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
