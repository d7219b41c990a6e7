"""Serial readers over pyserial on pseudo-terminals, reconnection, and the MTi device clock."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from recorders.devices import TICK_NS_FINE, WRAP_FINE, BaroDevice, DeviceClock, MtiDevice
from recorders.serial_io import PortError, SerialReader, open_port
from recorders.simdevices import SimBaro


def _wait(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_open_absent_port_is_one_line(tmp_path):
    with pytest.raises(PortError) as err:
        open_port(str(tmp_path / "ttyNONE"), 115200)
    assert "No such file or directory" in str(err.value)
    assert "\n" not in str(err.value)


def test_open_non_tty_is_an_error(tmp_path):
    path = tmp_path / "plain.txt"
    path.write_text("x")
    with pytest.raises(PortError):
        open_port(str(path), 115200)


class _Collector:
    def __init__(self):
        self.chunks, self.events, self.connects = [], [], []
        self.lock = threading.Lock()

    def sink(self, host_ns, data):
        with self.lock:
            self.chunks.append((host_ns, data))

    def event(self, host_ns, level, text):
        self.events.append((level, text))

    def connect(self, host_ns):
        self.connects.append(host_ns)

    def data(self):
        return b"".join(d for _, d in self.chunks)


def test_reader_reads_stamps_and_reconnects(tmp_path):
    sim = SimBaro(tmp_path / "baro", rate_hz=50).start()
    col = _Collector()
    reader = SerialReader("baro", sim.link_path, 115200, col.sink, col.event, col.connect,
                          reconnect_interval_s=0.05)
    reader.start()
    try:
        assert sim.wait_connected()
        assert _wait(lambda: len(sim.sent) >= 10)
        old_target = sim._slave_name
        sim.unplug()
        assert _wait(lambda: not reader.stats.connected)
        n_before = len(sim.sent)
        time.sleep(0.2)
        sim.plug()
        assert sim._slave_name != old_target or sim.plugs == 2
        assert _wait(lambda: reader.stats.connects == 2)
        assert _wait(lambda: len(sim.sent) >= n_before + 10)
    finally:
        sim.stop()
        reader.stop()
    assert reader.stats.disconnects >= 1 and reader.stats.connects == 2
    assert len(col.connects) == 2
    levels = [lv for lv, _ in col.events]
    assert "WARN" in levels and any("reconnected" in t for _, t in col.events)
    # host stamps are increasing and every line the simulator sent arrived, in order
    stamps = [t for t, _ in col.chunks]
    assert stamps == sorted(stamps)
    dev = BaroDevice()
    got = [m.pressure_Pa for topic, m in dev.decode(0, col.data()) if topic == "/baro"]
    np.testing.assert_allclose(got, sim.sent_pressures_Pa(), atol=0.006)
    assert reader.stats.disconnected_s > 0.1


def test_handshake_failure_is_reported_and_retried(tmp_path):
    sim = SimBaro(tmp_path / "notmti", rate_hz=20).start()  # a line device, not an Xsens
    col = _Collector()
    mti = MtiDevice(answer_timeout_s=0.1, retries=1)
    reader = SerialReader("mti", sim.link_path, 115200, col.sink, col.event, col.connect,
                          handshake=mti.handshake, reconnect_interval_s=0.05)
    reader.start()
    try:
        assert _wait(lambda: reader.stats.handshake_failures >= 2)
    finally:
        reader.stop()
        sim.stop()
    assert reader.stats.connects == 0
    assert any("configuration failed" in t and "GoToConfigAck" in t for _, t in col.events)


# ------------------------------------------------------------------------------ device clock

def _run_clock(ppm: float, duration_s: float, rate_hz: float, seed: int = 1,
               first_latency_s: float = 0.05, window_s: float = 10.0):
    """Device ticks at ``rate_hz`` with an oscillator error ``ppm``; host receive times =
    true time + latency (1 ms minimum, exponential tail, a slow first packet)."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    ticks = np.arange(n) * round(1e9 / rate_hz / TICK_NS_FINE)  # exact device increments
    true_s = ticks * TICK_NS_FINE / 1e9 / (1 + ppm * 1e-6)  # host (UTC) time of each sample
    latency = 0.001 + rng.exponential(0.004, n)
    latency[0] = first_latency_s
    t0_ns = 1_700_000_000_000_000_000
    host = t0_ns + np.round((true_s + latency) * 1e9).astype(np.int64)
    clock = DeviceClock(TICK_NS_FINE, WRAP_FINE, window_s=window_s)
    start = 4_294_000_000  # wraps within the first minute
    stamps = np.array([clock.stamp(int((start + k) % WRAP_FINE), int(h))
                       for k, h in zip(ticks, host, strict=True)])
    err_s = (stamps - t0_ns) / 1e9 - true_s
    return stamps, err_s, clock


@pytest.mark.parametrize("ppm", [0.0, 80.0, -150.0])
def test_device_clock_converges_on_the_latency_envelope(ppm):
    rate = 200.0
    stamps, err_s, clock = _run_clock(ppm, 120.0, rate)
    assert np.all(np.diff(stamps) > 0), "mapped time never goes back"
    dt = np.diff(stamps) / 1e9
    bad = np.abs(dt * rate - 1)
    assert bad.max() < 1.5e-3, ("spacing stays within the slew limit", bad.max(), bad.argmax())
    late = err_s[len(err_s) // 2:]
    # after convergence the stamp is the true time plus the minimum latency (1 ms), not the
    # 50 ms of the anchoring packet and without the drift of the device oscillator
    assert np.all(np.abs(late - 0.001) < 0.002), (late.min(), late.max())
    assert abs(clock.drift - 1 / (1 + ppm * 1e-6)) < 20e-6
    assert clock.reanchors == 0


def test_device_clock_without_drift_handling_would_drift():
    """The check above is meaningful: anchored once and advanced by device increments only
    (a window longer than the run), the stamps keep the anchor latency and drift by ppm x t."""
    _, err_s, _ = _run_clock(-150.0, 120.0, 200.0, window_s=1e6)
    assert err_s[-1] - err_s[0] < -0.015
    assert err_s[0] > 0.045


def test_device_clock_reanchors_on_reset():
    clock = DeviceClock(TICK_NS_FINE, WRAP_FINE)
    t = 1_700_000_000_000_000_000
    for k in range(100):
        clock.stamp(5_000_000 + 100 * k, t + k * 10_000_000)
    s = clock.stamp(3, t + 100 * 10_000_000 + 2_000_000)  # counter restarted: power cycle
    assert s == t + 100 * 10_000_000 + 2_000_000
    assert clock.reanchors == 1
