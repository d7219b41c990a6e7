"""Where pipeline outputs go: a Rerun recording (file, spawned viewer or web server).

Every call is columnar (``send_columns``): a stage emits whole arrays per entity, never rows.
Entities and archetypes follow DESIGN.md's Rerun contract (docs/rerun-entities.md).
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from navscope import APP_ID

SEND_ROWS = 16384
"""Rows per ``send_columns`` call: one call per hour-long column makes Rerun split a giant chunk
and keeps ≈ 150 MB more resident (measured: 20 series of 360 000 rows, 423 vs 259 MB peak)."""


def _time(t_ns) -> list:
    return [rr.TimeColumn("time", timestamp=np.asarray(t_ns, np.int64).astype("datetime64[ns]"))]


def _slices(n: int):
    return (slice(a, a + SEND_ROWS) for a in range(0, n, SEND_ROWS))


class RerunSink:
    """A Rerun recording stream with the navscope conventions: application id ``navscope``,
    timeline ``time`` (UTC timestamps), automatic ``log_time`` disabled (reproducible files)."""

    def __init__(self, recording_id: str | None = None):
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id or str(uuid.uuid4()))
        self.rec.set_log_time_enabled(False)
        self.entities: set[str] = set()

    # -- sinks ---------------------------------------------------------------------------------
    def save(self, path, blueprint=None) -> None:
        """Write to an ``.rrd`` file with ``blueprint`` as its default, or — without one — send
        it at the end with :meth:`send_blueprint` (never both in one file)."""
        if blueprint is None:
            self.rec.save(str(path))
        else:
            self.rec.save(str(path), default_blueprint=blueprint)

    def spawn(self) -> None:
        self.rec.spawn()

    def send_blueprint(self, blueprint) -> None:
        """Store ``blueprint`` as the recording's default (built once the entities are known)."""
        self.rec.send_blueprint(blueprint, make_active=True, make_default=True)

    def tee(self, *, grpc_url: str | None = None, save_path=None) -> None:
        """Stream to a viewer's gRPC server at ``grpc_url`` and/or to an ``.rrd`` file, both at
        once when both are given (call before logging anything)."""
        sinks = []
        if grpc_url:
            sinks.append(rr.GrpcSink(grpc_url))
        if save_path:
            sinks.append(rr.FileSink(str(save_path)))
        self.rec.set_sinks(*sinks)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    # -- logging -------------------------------------------------------------------------------
    def scalars(self, entity: str, t_ns, values, names: list[str] | None = None) -> None:
        """Scalar series (N,) or (N, k) on the ``time`` timeline."""
        values = np.asarray(values, np.float64)
        if len(values) == 0:
            return
        if names:
            self.rec.log(entity, rr.SeriesLines(names=names), static=True)
        t_ns = np.asarray(t_ns, np.int64)
        for sl in _slices(len(values)):
            self.rec.send_columns(entity, indexes=_time(t_ns[sl]),
                                  columns=rr.Scalars.columns(scalars=values[sl]))
        self.entities.add(entity)

    def points3d(self, entity: str, t_ns, xyz_m, radius: float = 0.3, color=None) -> None:
        """Exactly one point per time (a track in local ENU metres)."""
        xyz_m = np.asarray(xyz_m, np.float32)
        if len(xyz_m) == 0:
            return
        if color is not None:
            self.rec.log(entity, rr.Points3D.from_fields(radii=radius, colors=[color]),
                         static=True)
        t_ns = np.asarray(t_ns, np.int64)
        for sl in _slices(len(xyz_m)):
            self.rec.send_columns(entity, indexes=_time(t_ns[sl]),
                                  columns=rr.Points3D.columns(positions=xyz_m[sl]))
        self.entities.add(entity)

    def trail(self, entity: str, xyz_m, color=None) -> None:
        """A static polyline of a whole track (child entity ``.../trail``)."""
        xyz_m = np.asarray(xyz_m, np.float32)
        xyz_m = xyz_m[np.isfinite(xyz_m).all(axis=1)]
        if len(xyz_m) > 1:
            self.rec.log(entity, rr.LineStrips3D([xyz_m], colors=[color] if color else None,
                                                 radii=0.1), static=True)
            self.entities.add(entity)

    def geopoints(self, entity: str, t_ns, lat_lon_deg, color=None) -> None:
        lat_lon_deg = np.asarray(lat_lon_deg, np.float64)
        if len(lat_lon_deg) == 0:
            return
        if color is not None:
            self.rec.log(entity, rr.GeoPoints.from_fields(
                colors=[color], radii=rr.Radius.ui_points(4)), static=True)
        t_ns = np.asarray(t_ns, np.int64)
        for sl in _slices(len(lat_lon_deg)):
            self.rec.send_columns(entity, indexes=_time(t_ns[sl]),
                                  columns=rr.GeoPoints.columns(positions=lat_lon_deg[sl]))
        self.entities.add(entity)

    def geotrail(self, entity: str, lat_lon_deg, color=None) -> None:
        """A static line of a whole track on the map (child entity ``.../trail``)."""
        lat_lon_deg = np.asarray(lat_lon_deg, np.float64)
        lat_lon_deg = lat_lon_deg[np.isfinite(lat_lon_deg).all(axis=1)]
        if len(lat_lon_deg) > 1:
            self.rec.log(entity, rr.GeoLineStrings(lat_lon=[lat_lon_deg],
                                                   colors=[color] if color else None,
                                                   radii=rr.Radius.ui_points(2)), static=True)
            self.entities.add(entity)

    def text(self, entity: str, t_ns, texts: list[str], levels: list[str]) -> None:
        """TextLog lines; lines sharing a timestamp are spread by 1 ns so that none is merged
        when the ``.rrd`` is read back as a table indexed by time."""
        if not texts:
            return
        order = np.argsort(np.asarray(t_ns, np.int64), kind="stable")
        t_ns = np.asarray(t_ns, np.int64)[order]
        texts, levels = [texts[i] for i in order], [levels[i] for i in order]
        for i in range(1, len(t_ns)):
            if t_ns[i] <= t_ns[i - 1]:
                t_ns[i] = t_ns[i - 1] + 1
        self.rec.send_columns(entity, indexes=_time(t_ns),
                              columns=rr.TextLog.columns(text=texts, level=levels))
        self.entities.add(entity)

    def metric(self, path: str, value: float) -> None:
        """A static summary figure ``/metrics/<group>/<name>`` (one overall value)."""
        self.rec.log(path, rr.Scalars(float(value)), static=True)
        self.entities.add(path)

    def tensor(self, entity: str, t_ns: int, grid, dim_names: list[str]) -> None:
        self.rec.set_time("time", timestamp=np.datetime64(int(t_ns), "ns"))
        self.rec.log(entity, rr.Tensor(np.asarray(grid), dim_names=dim_names))
        self.rec.reset_time()
        self.entities.add(entity)

    def transforms(self, entity: str, t_ns, translation_m, quat_xyzw) -> None:
        """A moving frame: one Transform3D per time (translation in the parent's metres,
        rotation child-to-parent as an x, y, z, w quaternion)."""
        if len(t_ns) == 0:
            return
        t_ns = np.asarray(t_ns, np.int64)
        translation_m = np.asarray(translation_m, np.float32)
        quat_xyzw = np.asarray(quat_xyzw, np.float32)
        for sl in _slices(len(t_ns)):
            self.rec.send_columns(entity, indexes=_time(t_ns[sl]), columns=rr.Transform3D.columns(
                translation=translation_m[sl], quaternion=quat_xyzw[sl]))
        self.entities.add(entity)

    def static(self, entity: str, archetype) -> None:
        self.rec.log(entity, archetype, static=True)
        self.entities.add(entity)


class ViewerError(Exception):
    """A viewer could not be started (busy or invalid port...): one line for the user."""


def check_local_port(port: int, option: str) -> None:
    """Raise :class:`ViewerError` unless ``port`` can be listened on at 127.0.0.1."""
    if not 1 <= port <= 65535:
        raise ViewerError(f"{option} {port}: not a TCP port (1-65535)")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            why = "already in use" if exc.errno == errno.EADDRINUSE else (exc.strerror or exc)
            raise ViewerError(f"{option} {port}: cannot listen on 127.0.0.1:{port}: "
                              f"{why}") from None


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def rerun_executable() -> list[str]:
    """The ``rerun`` viewer binary of the installed rerun-sdk (same version as the SDK)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return [str(exe)]
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the rerun viewer executable was not found (pip install rerun-sdk)")
    return [found]


class LocalWebViewer:
    """A Rerun web viewer and its gRPC server listening on 127.0.0.1 only, in a child process
    (``rerun --serve-web --bind 127.0.0.1``; the in-process ``rr.serve_web_viewer`` listens on
    every interface). Log to it with ``RerunSink.tee(grpc_url=viewer.grpc_url)``; the server
    keeps up to ``memory_limit`` of data for browsers that connect late (oldest dropped)."""

    def __init__(self, web_port: int = 9090, grpc_port: int = 9876,
                 memory_limit: str = "1GiB"):
        self.web_port, self.grpc_port, self.memory_limit = web_port, grpc_port, memory_limit
        self.proc: subprocess.Popen | None = None
        self._log = None

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """What to open in a browser on this machine."""
        return (f"http://127.0.0.1:{self.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
                f"{self.grpc_port}%2Fproxy")

    def start(self, timeout_s: float = 30.0) -> LocalWebViewer:
        if self.web_port == self.grpc_port:
            raise ViewerError(f"--web-port and --grpc-port must differ ({self.web_port})")
        check_local_port(self.web_port, "--web-port")
        check_local_port(self.grpc_port, "--grpc-port")
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - read back if the child fails
        self.proc = subprocess.Popen(
            [*rerun_executable(), "--serve-web", "--bind", "127.0.0.1",
             "--port", str(self.grpc_port), "--web-viewer-port", str(self.web_port),
             "--server-memory-limit", self.memory_limit],
            stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True, env={**os.environ, "RUST_LOG": "warn"})
        deadline = time.monotonic() + timeout_s
        while not (_listening(self.grpc_port) and _listening(self.web_port)):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                detail = self._last_log_line() or (
                    f"exit code {self.proc.returncode}" if self.proc.returncode is not None
                    else f"not listening after {timeout_s:.0f} s")
                self.stop()
                raise ViewerError(f"the web viewer did not start: {detail}")
            time.sleep(0.1)
        return self

    def _last_log_line(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        lines = [x.strip() for x in self._log.read().decode(errors="replace").splitlines()]
        lines = [x for x in lines if x]
        return lines[-1][-200:] if lines else ""

    def stop(self) -> None:
        """Stop the child process (its whole process group)."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(5)
            except (ProcessLookupError, PermissionError):
                pass
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        if self._log is not None:
            self._log.close()
            self._log = None
