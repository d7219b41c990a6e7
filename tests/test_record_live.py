"""``navscope record`` live view (``--view``/``--serve``/``--save``): simulated devices on
pseudo-terminals as in tests/test_record_e2e.py.

* the live ``.rrd`` holds the IMU, magnetometer, barometer and GPS entities with exactly the
  values of the MCAP, already while recording, and with ``--estimators`` it equals a
  ``navscope replay`` of the recorded MCAP entity by entity;
* the live stages fed with short windows give what they give on one block (decimation phase,
  course wraps across windows, trails);
* the view drops its oldest messages when it falls behind, never the recording's;
* ``--serve`` listens on 127.0.0.1 only and prints the URL; a bad or busy port is one line.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
import warnings
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest

from navscope import cli, datasets
from navscope.checks import RrdData
from navscope.live import LIVE_STAGES, LiveSink, LiveView
from navscope.pipeline import Pipeline
from navscope.sink import RerunSink, rerun_executable
from navscope.source import load, open_recording
from recorders import messages as m
from recorders.mcap_io import Recording
from recorders.simdevices import FixArrays, SimBaro, SimGps, SimMti
from tests.recordings import LIVE_TOPICS, live_items, live_windows
from tests.rrd_compare import assert_same_rrd

LIVE_ENTITIES = {"/sensors/imu/accel_mps2", "/sensors/imu/gyro_radps", "/sensors/mag/field_uT",
                 "/sensors/baro/pressure_Pa", "/map/gps", "/world/gps", "/sensors/gps/speed_mps"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listeners(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp) listening on ``port``."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, hex_port = local.rsplit(":", 1)
            if state == "0A" and int(hex_port, 16) == port:
                out.append(addr)
    return out


def _read_growing(path, entity):
    """An entity of an ``.rrd`` still being written (a read may meet a half-written chunk)."""
    for _ in range(10):
        read_ns = time.time_ns()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "no footer": the file is still being written
                series = RrdData(path).series(entity)
        except Exception:  # noqa: BLE001 - retried: the writer is mid-chunk
            time.sleep(0.3)
            continue
        series.read_ns = read_ns
        return series
    raise AssertionError(f"{path} could not be read while recording")


def _wait_for(cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return False


@pytest.fixture
def sims(tmp_path):
    devices = {"mti": SimMti(tmp_path / "mti", rate_hz=100).start(),
               "gps": SimGps(tmp_path / "gps", protocol="nmea").start(),
               "baro": SimBaro(tmp_path / "baro", rate_hz=20).start()}
    yield devices
    for s in devices.values():
        s.stop()


def _record_cmd(sims, out, *extra):
    return [sys.executable, "-m", "navscope.cli", "record", "--mti", sims["mti"].link_path,
            "--gps", sims["gps"].link_path, "--baro", sims["baro"].link_path, "-o", str(out),
            *extra]


def test_live_rrd_has_the_mcap_values_while_recording_and_equals_a_replay(tmp_path, sims):
    out, live = tmp_path / "rec.mcap", tmp_path / "live.rrd"
    proc = subprocess.Popen(_record_cmd(sims, out, "--save", str(live), "--estimators"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert sims["mti"].wait_connected(60), "the recorder did not open the MTi port"
        assert _wait_for(lambda: len(sims["mti"].sent) > 300, 30)
        # while recording: the file already shows the last second of IMU data
        partial = _read_growing(live, "/sensors/imu/accel_mps2")
        assert len(partial.t_ns) > 100
        assert (partial.read_ns - partial.t_ns.max()) / 1e9 < 1.5
        import rerun as rr

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # no footer yet
            stores = rr.chunk.RrdReader(str(live)).blueprints()
        assert [(b.kind, b.application_id) for b in stores] == [("blueprint", "navscope")]
        assert proc.poll() is None
        assert _wait_for(lambda: len(sims["mti"].sent) > 800, 60)
        proc.send_signal(signal.SIGINT)
    finally:
        stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    assert "none dropped" in stdout, stdout
    ran = next(x for x in stdout.splitlines() if "estimators on the recording:" in x)
    assert {"attitude", "pns", "hybrid"} <= set(ran.split(":", 1)[1].replace(",", " ").split()), (
        stdout, stderr)
    devices = [x for x in stdout.splitlines() if x.strip().startswith(("mti (", "gps (", "baro ("))]
    assert len(devices) == 3 and all(" 0 dropped bytes" in x for x in devices), devices

    rec, rrd = Recording(out), RrdData(live)
    imu = rec.read_columns("/imu")
    assert len(imu["stamp_ns"]) > 600
    for entity, values in (("/sensors/imu/accel_mps2", imu["accel_mps2"]),
                           ("/sensors/imu/gyro_radps", imu["gyro_radps"])):
        s = rrd.series(entity)
        np.testing.assert_array_equal(s.t_ns, imu["stamp_ns"])
        np.testing.assert_array_equal(s.values, values)
    mag = rec.read_columns("/imu/mag")
    np.testing.assert_allclose(rrd.series("/sensors/mag/field_uT").values, mag["field_T"] * 1e6,
                               rtol=1e-12)
    baro = rec.read_columns("/baro")
    s = rrd.series("/sensors/baro/pressure_Pa")
    # lines received in one chunk share a host stamp; a table by time keeps the last of each
    t, last = np.unique(baro["stamp_ns"][::-1], return_index=True)
    np.testing.assert_array_equal(s.t_ns, t)
    np.testing.assert_array_equal(s.values, baro["pressure_Pa"][::-1][last])
    fix = rec.read_columns("/gps/fix")
    ok = fix["status"] >= 0
    assert ok.sum() >= 5
    s = rrd.series("/map/gps")
    np.testing.assert_array_equal(s.t_ns, fix["stamp_ns"][ok])
    np.testing.assert_array_equal(s.values, np.column_stack([fix["lat_deg"], fix["lon_deg"]])[ok])

    # the estimators' entities (and every other one) as a replay of the MCAP logs them
    replay = tmp_path / "replay.rrd"
    assert cli.main(["replay", str(out), "--save", str(replay),
                     "--set", "live_hybrid.enabled=true"]) == 0
    estimated = set(rrd.entities) - LIVE_ENTITIES
    assert {"/attitude/euler_raw", "/heading/filter", "/baro/height_m"} <= estimated
    assert_same_rrd(live, replay)


def test_live_estimates_reach_the_map_while_recording(tmp_path):
    """``--estimators``: the causal hybrid (``/map/hybrid_live``) is in the live stream while
    the recording runs, about ``live_hybrid.hold_s`` behind the newest sample, at the fixes of a
    standing receiver."""
    n = 600
    lat, lon, h = np.full(n, 43.5605), np.full(n, 1.4685), np.full(n, 150.0)
    mti = SimMti(tmp_path / "mti", rate_hz=100).start()
    gps = SimGps(tmp_path / "gps", source=FixArrays(lat, lon, h, np.zeros((n, 3)))).start()
    out, live = tmp_path / "rec.mcap", tmp_path / "live.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "navscope.cli", "record", "--mti",
                             mti.link_path, "--gps", gps.link_path, "-o", str(out), "--save",
                             str(live), "--estimators"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert mti.wait_connected(60), "the recorder did not open the MTi port"
        seen = []

        def on_map():
            try:
                seen.append(_read_growing(live, "/map/hybrid_live"))
            except AssertionError:  # not there yet
                return False
            return True

        assert _wait_for(lambda: len(gps.sent) >= 3 and on_map(), 60), "no live estimate"
        track = seen[-1]
        assert (track.read_ns - track.t_ns.max()) / 1e9 < 3.0  # hold_s 1 s + windows
        assert proc.poll() is None  # still recording
        proc.send_signal(signal.SIGINT)
    finally:
        stdout, stderr = proc.communicate(timeout=180)
        mti.stop()
        gps.stop()
    assert proc.returncode == 0, stderr
    ran = next(x for x in stdout.splitlines() if "estimators on the recording:" in x)
    assert "live_hybrid" in ran, stdout
    final = RrdData(live).series("/map/hybrid_live").values
    north = (final[:, 0] - 43.5605) * 111_132.0
    east = (final[:, 1] - 1.4685) * 111_320.0 * np.cos(np.radians(43.5605))
    assert np.hypot(north, east).max() < 5.0  # m: on the standing receiver's fixes


def test_live_stages_on_windows_equal_one_block(tmp_path):
    """The default recording cut into 0.2 s windows (host receive time) through the live
    stages, decimated by 3, logs exactly what the same stages log on the whole block: the
    decimation phase, the GPS course wraps between windows and the trails carry over."""
    block = load(open_recording(datasets.default_recording()), topics=LIVE_TOPICS)
    items = live_items(block)
    windows = live_windows(items)
    assert len(windows) > 500
    overrides = {"sensors": {"decimate": 3}}

    batch = RerunSink("w")
    batch.save(tmp_path / "batch.rrd")
    Pipeline(list(LIVE_STAGES), overrides).run([block], batch)
    batch.close()
    sink = LiveSink("w")
    sink.save(tmp_path / "live.rrd")
    view = LiveView(sink, overrides)
    view.pipeline.run(view.blocks(windows), sink)
    sink.close()

    course = RrdData(tmp_path / "batch.rrd").series("/heading/gps").values
    assert np.isnan(course).any()  # the walk's course wraps at ±180°: continuity is exercised
    assert view.shown == len(items)
    assert_same_rrd(tmp_path / "live.rrd", tmp_path / "batch.rrd", rtol=0, atol=0)


def test_view_drops_oldest_when_behind_never_blocks(tmp_path):
    sink = LiveSink("d")
    sink.save(tmp_path / "d.rrd")
    view = LiveView(sink, max_queue=4)  # not started: the view is "behind"
    for i in range(10):
        view.offer("/imu", m.Imu(1_000_000_000 + i * 10_000_000, (i, 0.0, 9.8), (0.0, 0.0, i)),
                   1_000_000_000 + i * 10_000_000)
    assert view.dropped == 6 and view.offered == 10
    view.start()
    view.finish()
    sink.close()
    s = RrdData(tmp_path / "d.rrd").series("/sensors/imu/accel_mps2")
    np.testing.assert_array_equal(s.values[:, 0], [6, 7, 8, 9])  # the newest four
    assert view.shown == 4 and "6 dropped" in view.lines()[0]


def test_serve_listens_on_localhost_only_and_prints_the_url(tmp_path, sims):
    web, grpc = _free_port(), _free_port()
    out = tmp_path / "s.mcap"
    proc = subprocess.Popen(_record_cmd(sims, out, "--serve", "--web-port", str(web),
                                        "--grpc-port", str(grpc)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("live web viewer"), (line, proc.stderr.read()
                                                    if proc.poll() is not None else "")
        url = urlparse(line.split()[-1])
        assert url.hostname == "127.0.0.1" and url.port == web
        assert unquote(url.query) == f"url=rerun+http://127.0.0.1:{grpc}/proxy"
        for port in (web, grpc):
            listening = _listeners(port)
            assert listening and all(a == "0100007F" for a in listening), (port, listening)
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        assert sims["mti"].wait_connected(60)
        time.sleep(1.0)
        # what a browser would get: a Rerun client of the server saves the stream it is sent
        served = _pull(f"rerun+http://127.0.0.1:{grpc}/proxy", tmp_path / "served.rrd")
        lines = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        proc.send_signal(signal.SIGINT)  # ends the recording; the viewer stays
        assert _wait_for(lambda: any("press Ctrl-C" in x for x in lines), 60), lines
        assert proc.poll() is None and _listeners(web)
        proc.send_signal(signal.SIGINT)
        stderr = proc.communicate(timeout=60)[1]
        reader.join(10)
        stdout = "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "stopped by SIGINT" in stdout and "live view:" in stdout
    rec = Recording(out)
    assert rec.finished
    imu = rec.read_columns("/imu")
    at = np.searchsorted(imu["stamp_ns"], served.t_ns)
    assert len(served.t_ns) > 50 and np.array_equal(imu["stamp_ns"][at], served.t_ns)
    np.testing.assert_array_equal(imu["accel_mps2"][at], served.values)
    assert _wait_for(lambda: not _listeners(web) and not _listeners(grpc), 10)


def test_view_streams_to_the_spawned_viewer(tmp_path, sims):
    """``--view`` spawns ``rerun`` from PATH (as Rerun does); here a stand-in that is a headless
    Rerun gRPC server saving what the viewer would show."""
    fake = tmp_path / "bin" / "rerun"
    fake.parent.mkdir()
    seen, pid_file = tmp_path / "viewer.rrd", tmp_path / "viewer.pid"
    fake.write_text(f"""#!/bin/sh
for a in "$@"; do case $a in --port=*) port=${{a#--port=}};; esac; done
echo $$ > {pid_file}
exec {rerun_executable()[0]} --save {seen} --bind 127.0.0.1 --port "$port" \\
    </dev/null >/dev/null 2>&1
""")
    fake.chmod(0o755)
    out = tmp_path / "v.mcap"
    env = {**os.environ, "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}"}
    try:
        proc = subprocess.run(_record_cmd(sims, out, "--view", "--grpc-port", str(_free_port()),
                                          "--duration", "4"),
                              capture_output=True, text=True, env=env, timeout=120)
        assert proc.returncode == 0, proc.stderr
        shown = _read_growing(seen, "/sensors/imu/accel_mps2")
    finally:
        if pid_file.exists():
            try:
                os.kill(int(pid_file.read_text()), signal.SIGTERM)
            except ProcessLookupError:
                pass
    imu = Recording(out).read_columns("/imu")
    assert len(imu["stamp_ns"]) > 200
    np.testing.assert_array_equal(shown.t_ns, imu["stamp_ns"])
    np.testing.assert_array_equal(shown.values, imu["accel_mps2"])


def _pull(url: str, path: Path, entity: str = "/sensors/imu/accel_mps2"):
    """``entity`` as streamed by the gRPC server at ``url`` (``rerun URL --save``)."""
    cmd = [*rerun_executable(), url, "--save", str(path), "--bind", "127.0.0.1",
           "--port", str(_free_port())]
    client = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        series = None
        deadline = time.monotonic() + 30
        while series is None and time.monotonic() < deadline:
            time.sleep(1.0)
            if path.exists():
                try:
                    series = _read_growing(path, entity)
                except AssertionError:
                    series = None
    finally:
        os.killpg(client.pid, signal.SIGTERM)
        client.wait(10)
    assert series is not None, f"nothing received from {url}"
    return series


def test_bad_live_options_are_one_line(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    baro = SimBaro(tmp_path / "baro").start()
    record = ["record", "--baro", baro.link_path, "-o", str(out)]
    try:
        with socket.socket() as busy:
            busy.bind(("127.0.0.1", 0))
            busy.listen()
            port = busy.getsockname()[1]
            for extra, message in (
                    (["--serve", "--web-port", str(port)], "already in use"),
                    (["--serve", "--grpc-port", str(port), "--web-port", str(_free_port())],
                     "already in use"),
                    (["--serve", "--web-port", "70000"], "not a TCP port"),
                    (["--serve", "--web-port", "9999", "--grpc-port", "9999"], "must differ"),
                    (["--view", "--grpc-port", "0"], "not a TCP port"),
                    (["--estimators"], "need a live view"),
                    (["--save", str(tmp_path / "l.rrd"), "--set", "nosuch.key=1"], "nosuch"),
                    (["--save", str(out)], "must differ"),
                    (["--save", str(tmp_path / "no" / "l.rrd")], "does not exist")):
                code = cli.main([*record, *extra])
                err = capsys.readouterr().err
                assert code == 2 and err.count("\n") == 1 and message in err, (extra, err)
                assert not out.exists()  # the recording had not started: nothing left
        (tmp_path / "old.rrd").write_bytes(b"keep")
        assert cli.main([*record, "--save", str(tmp_path / "old.rrd")]) == 2
        assert "exists" in capsys.readouterr().err
        assert (tmp_path / "old.rrd").read_bytes() == b"keep"
    finally:
        baro.stop()
    # a device port is checked before any viewer starts
    web, grpc = _free_port(), _free_port()
    assert cli.main(["record", "--baro", str(tmp_path / "ttyNONE"), "-o", str(out), "--serve",
                     "--web-port", str(web), "--grpc-port", str(grpc)]) == 2
    assert "--baro" in capsys.readouterr().err.splitlines()[-1]
    assert not _listeners(web) and not _listeners(grpc) and not out.exists()
