"""``navscope record`` end to end: simulated MTi + GPS + barometer on pseudo-terminals, through
pyserial exactly as with hardware, with unplug/replug and injected garbage.

The simulated devices log what they sent (``sent``: samples whose frames were completely written
while a host had the port open); the recording must contain every one of them — except those
produced while unplugged — in order, without duplicates. Duration: ``NAVSCOPE_E2E_S`` (default
20 s as the issue says; shorter with ``NAVSCOPE_E2E_S=10`` while developing).
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from navscope import cli
from navscope.recorder import EVENTS_TOPIC, RecordingSession
from recorders import xsens
from recorders.devices import BaroDevice, GpsDevice, MtiDevice
from recorders.mcap_io import Recording, RecordingWriter
from recorders.simdevices import SimBaro, SimGps, SimMti

E2E_S = float(os.environ.get("NAVSCOPE_E2E_S", "20"))
GARBAGE = {
    # a false preamble with a plausible length, random bytes, a bad-checksum "frame"
    "mti": [b"\xfa\xff\x36\x20" + bytes(range(7, 40)), b"\x00\xfa\x13garbage\xfa\xff",
            bytes(np.random.default_rng(5).integers(0, 256, 64, dtype=np.uint8))],
    "gps": [b"$GPGGA,broken*00\r\n", b"\xb5\x62\x01\x07\x10\x00junk", b"\xd3\x00\x05abc\r\n"],
    "baro": [b"P=abc,T=\x01\x02\r\n", b"\xff\xfe noise\r\n", b"T=only\r\n"],
}


def _record_cmd(sims, out, *extra):
    return [sys.executable, "-m", "navscope.cli", "record", "--mti", sims["mti"].link_path,
            "--gps", sims["gps"].link_path, "--baro", sims["baro"].link_path, "-o", str(out),
            *extra]


def _start_sims(tmp_path):
    return {"mti": SimMti(tmp_path / "mti", rate_hz=100, clock_ppm=40.0).start(),
            "gps": SimGps(tmp_path / "gps", protocol="nmea").start(),
            "baro": SimBaro(tmp_path / "baro", rate_hz=20).start()}


def _assert_complete_mti(rec: Recording, sim: SimMti):
    imu = rec.read_columns("/imu")
    stamps = imu["stamp_ns"]
    acc, gyr = sim.expected_imu(sim.sent)
    assert len(stamps) == len(sim.sent), (len(stamps), len(sim.sent))
    assert np.all(np.diff(stamps) > 0)  # in order, no duplicates
    # the recorded values are exactly the sent ones, one for one (float32 on the wire)
    np.testing.assert_allclose(imu["accel_mps2"], acc, rtol=0, atol=1e-6)
    np.testing.assert_allclose(imu["gyro_radps"], gyr, rtol=0, atol=1e-7)
    # packet counters re-decoded from the raw bytes: the same samples again
    raw = rec.read_raw(["/device/mti/raw"])["/device/mti/raw"]
    from recorders import cdr

    blob = b"".join(cdr.decode("navscope_msgs/msg/DeviceRaw", p).data for p in raw.payloads)
    frames, _ = xsens.parse_frames(blob, max_payload=2048)
    counters = [xsens.decode_mtdata2(f.payload).packet_counter for f in frames
                if f.mid == xsens.MID_MTDATA2]
    assert len(counters) == len(sim.sent)
    return stamps


@pytest.mark.parametrize("duration_s", [E2E_S])
def test_record_three_devices_with_unplug_and_garbage(tmp_path, duration_s):
    sims = _start_sims(tmp_path)
    out = tmp_path / "rec.mcap"
    proc = subprocess.Popen(_record_cmd(sims, out, "--duration", str(duration_s + 1.5)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for s in sims.values():
            if not s.wait_connected(60):
                proc.kill()
                raise AssertionError(f"recorder did not open the ports: {proc.communicate()}")
        t0 = time.monotonic()

        def at(frac):
            time.sleep(max(0.0, t0 + frac * duration_s - time.monotonic()))

        for k, frac in enumerate((0.15, 0.3)):
            at(frac)
            for name, s in sims.items():
                s.inject_garbage(GARBAGE[name][k])
        at(0.4)
        sims["mti"].unplug()
        sims["baro"].unplug()
        at(0.5)
        sims["gps"].unplug()
        at(0.55)
        sims["mti"].plug()
        sims["baro"].plug()
        at(0.65)
        sims["gps"].plug()
        for name, s in sims.items():
            s.inject_garbage(GARBAGE[name][2])
        at(1.0)
    finally:
        for s in sims.values():
            s.stop()
        stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    assert "finalised" in stdout and "reconnections" in stdout

    rec = Recording(out)
    assert rec.finished and not rec.damage
    mti, gps, baro = sims["mti"], sims["gps"], sims["baro"]
    assert mti.unsent > 0.1 * 100 * duration_s * 0.1  # the unplug really lost samples
    stamps = _assert_complete_mti(rec, mti)
    # one gap: the unplugged interval (device time reanchored after the power cycle)
    gaps = np.diff(stamps) / 1e9
    assert np.sum(gaps > 0.1) == 1 and gaps.max() > 0.1 * duration_s
    assert np.median(gaps) == pytest.approx(0.01, rel=1e-3)

    fixes = rec.read_columns("/gps/fix")
    assert fixes["stamp_ns"].tolist() == gps.sent
    assert len(gps.sent) >= duration_s * 0.7

    pressure = rec.read_columns("/baro")["pressure_Pa"]
    np.testing.assert_allclose(pressure, baro.sent_pressures_Pa(), atol=0.006)
    assert "/imu/baro" in rec.topics()  # the MTi's barometer does not mix with the baro's

    events = [m for _, _, m in rec.read_messages([EVENTS_TOPIC])]
    texts = [e.text for e in events]
    for name in sims:
        assert any(t.startswith(f"{name}: disconnected") for t in texts), name
        assert any(t.startswith(f"{name}: reconnected") for t in texts), name
    assert sum("configured" in t for t in texts) == 2  # MTi configured at start and at replug
    assert "garbage" in stdout and "0 dropped bytes" in stdout
    for line in stdout.splitlines():
        if line.strip().startswith(("mti (", "gps (", "baro (")):
            assert " 0 errors" not in line, line  # the garbage was seen and counted
    log_minus_stamp = (rec.read_columns("/imu")["log_time_ns"] - stamps) / 1e9
    # device time anchored at the first packet's receive time: ahead of later receive times by
    # at most that packet's extra latency until the clock converges (tests/test_serial_io.py)
    assert np.all(log_minus_stamp > -0.05) and abs(np.median(log_minus_stamp)) < 0.05


def test_sigint_finalises_and_kill_is_recoverable(tmp_path):
    sims = _start_sims(tmp_path)
    out1, out2 = tmp_path / "int.mcap", tmp_path / "kill.mcap"
    p1 = subprocess.Popen(_record_cmd(sims, out1), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    try:
        assert sims["mti"].wait_connected(15)
        time.sleep(1.5)
        n_commands = len(sims["mti"].commands)
        p1.send_signal(signal.SIGINT)
        stdout, stderr = p1.communicate(timeout=20)
        assert p1.returncode == 0, stderr
        assert "stopped by SIGINT" in stdout
        rec = Recording(out1)
        assert rec.finished and len(rec.read_columns("/imu")["stamp_ns"]) > 100
        # a crash (SIGKILL): no finalisation, yet everything up to the last flush is there
        p2 = subprocess.Popen(_record_cmd(sims, out2), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE)
        assert _wait_for(lambda: len(sims["mti"].commands) > n_commands, 60)
        assert sims["mti"].wait_connected(15)
        sent_at_start = len(sims["mti"].sent)
        time.sleep(2.0)
        sent_during = len(sims["mti"].sent) - sent_at_start
        kill_ns = time.time_ns()
        p2.kill()
        p2.communicate(timeout=10)
    finally:
        for s in sims.values():
            s.stop()
    rec = Recording(out2)
    assert not rec.finished
    imu = rec.read_columns("/imu")
    assert len(imu["stamp_ns"]) > 100
    lost_s = (kill_ns - imu["log_time_ns"].max()) / 1e9
    assert lost_s < 1.0, f"{lost_s:.2f} s lost at the crash"
    assert len(imu["stamp_ns"]) >= sent_during - 100  # <= 1 s of 100 Hz data


def _wait_for(cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_cli_errors_are_one_line(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert cli.main(["record", "--mti", str(tmp_path / "ttyNONE"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--mti" in err and "No such file" in err
    assert not out.exists()
    out.write_bytes(b"precious")
    sim = SimBaro(tmp_path / "baro").start()
    try:
        assert cli.main(["record", "--baro", sim.link_path, "-o", str(out)]) == 2
        assert "exists" in capsys.readouterr().err
        assert out.read_bytes() == b"precious"
        assert cli.main(["record", "-o", str(out)]) == 2
        assert "nothing to record" in capsys.readouterr().err
        assert cli.main(["record", "--baro", sim.link_path, "--baud", "baro=fast",
                         "-o", str(out)]) == 2
        assert cli.main(["record", "--baro", sim.link_path, "-o", str(out), "--force",
                         "--duration", "0.5"]) == 0
    finally:
        sim.stop()
    assert Recording(out).finished


class _FillingFile:
    """A file that fails with ENOSPC once ``limit`` bytes were written (a full disk)."""

    def __init__(self, f, limit):
        self._f, self.limit, self.written = f, limit, 0

    def write(self, data):
        if self.written + len(data) > self.limit:
            room = self.limit - self.written
            if room > 0:
                self._f.write(bytes(data[:room]))
                self.written += room
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_disk_full_stops_cleanly_and_keeps_data(tmp_path):
    def factory(path, **kw):
        w = RecordingWriter(path, **kw)
        w._file = _FillingFile(w._file, 60_000)
        w._writer._Writer__stream = w._file  # the mcap Writer's output stream
        return w

    sim = SimMti(tmp_path / "mti", rate_hz=200).start()
    out = tmp_path / "full.mcap"
    session = RecordingSession(out, [(MtiDevice(rate_hz=200), sim.link_path)],
                               writer_factory=factory, fsync=False, duration_s=30,
                               status_stream=open(os.devnull, "w"))  # noqa: SIM115
    session.open()
    done = threading.Event()
    result = {}

    def run():
        result["summary"] = session.run()
        done.set()

    threading.Thread(target=run, daemon=True).start()
    try:
        assert done.wait(25), "the recording did not stop on the write error"
    finally:
        sim.stop()
    summary = result["summary"]
    assert summary.stop_reason.startswith("write error") and "space" in summary.stop_reason
    assert not summary.finalised and session.write_error
    rec = Recording(out)
    imu = rec.read_columns("/imu")
    assert len(imu["stamp_ns"]) > 50 and np.all(np.diff(imu["stamp_ns"]) > 0)
    assert out.stat().st_size <= 60_000 + 64  # + the header written before the disk "filled"


def test_in_process_session_devices_and_gps2(tmp_path):
    """GPS on UBX and NMEA at once (each epoch once), a second receiver on /gps2."""
    g1 = SimGps(tmp_path / "g1", protocol="mixed").start()
    g2 = SimGps(tmp_path / "g2", protocol="ubx").start()
    out = tmp_path / "gps.mcap"
    session = RecordingSession(out, [(GpsDevice("gps"), g1.link_path),
                                     (GpsDevice("gps2", prefix="/gps2", gnss_prefix="/gnss2"),
                                      g2.link_path), (BaroDevice(), str(tmp_path / "nobaro"))],
                               duration_s=3.5, status_stream=open(os.devnull, "w"))  # noqa: SIM115
    with pytest.raises(Exception, match="--baro"):
        session.open()
    session = RecordingSession(out, [(GpsDevice("gps"), g1.link_path),
                                     (GpsDevice("gps2", prefix="/gps2", gnss_prefix="/gnss2"),
                                      g2.link_path)],
                               status_stream=open(os.devnull, "w"))  # noqa: SIM115
    result = {}
    thread = threading.Thread(target=lambda: result.update(summary=session.run()))
    thread.start()
    time.sleep(3.5)
    g1.stop()  # the devices stop first (after the host read everything), then the recorder
    g2.stop()
    session.stop()
    thread.join(20)
    summary = result["summary"]
    rec = Recording(out)
    assert rec.read_columns("/gps/fix")["stamp_ns"].tolist() == g1.sent
    assert rec.read_columns("/gps2/fix")["stamp_ns"].tolist() == g2.sent
    assert "/gps/nmea" in rec.topics() and "/gps2/nmea" not in rec.topics()
    assert summary.finalised and len(g1.sent) >= 2
