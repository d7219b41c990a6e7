"""The live view of ``navscope record`` (``--view``, ``--serve``, ``--save LIVE.rrd``).

Data flow (DESIGN.md: live and replay share the pipeline code, only the source differs)::

    recorder writer thread: decoded (topic, message) ──► RecordingWriter (MCAP, never dropped)
                                  └─► LiveView.offer ──► bounded deque (drop-oldest, counted)
    live thread, every window_s:  deque ──► Block ──► SensorsStage, GpsStage ──► Rerun sink
                                  (--estimators: + LiveHybridStage, the causal navigator)

* The MCAP never waits for the view: ``offer`` is one ``deque.append`` on the writer thread;
  when the view falls behind by ``max_queue`` messages the oldest are dropped from the *view*
  only, and counted (status line and summary).
* The raw sensor entities are logged by the replay's own ``sensors`` and ``gps`` stages, fed
  with short windows (:class:`navscope.pipeline.Block`, columns built exactly as
  ``navscope.source.load`` builds them), so a live view shows the same entities as a replay.
* Estimators (``--estimators``): while recording, the causal pedestrian navigator
  (:mod:`navscope.stages.live_hybrid`: streaming attitude filter, PNS features and GPS/PNS
  hybrid EKF) runs on the live windows and puts ``/map/hybrid_live`` on the map. Once the
  recording is finalised, every other replay stage runs over the MCAP just written, into the
  same stream: those are batch code (magnetometer and speed-model calibration on the whole
  walk, centred windows, smoothers, scoring after alignment), which short windows would change,
  and re-running them periodically over everything so far costs O(N²) and duplicates rows. At
  the end, the live ``.rrd`` equals a replay with ``--set live_hybrid.enabled=true``.
* The blueprint (``--blueprint``) is sent first, so a viewer shows the layout from the start.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from navscope import blueprints, config, stages
from navscope.pipeline import Block, Pipeline, default_workers, settings_sections
from navscope.sink import LocalWebViewer, RerunSink, ViewerError
from navscope.source import load, open_recording
from navscope.stages.basic import GpsStage, SensorsStage
from navscope.stages.live_hybrid import LiveHybridStage
from recorders import cdr

LIVE_STAGES = (SensorsStage, GpsStage)
LIVE_NAMES = frozenset(c.name for c in LIVE_STAGES)
ESTIMATOR_STAGES = (LiveHybridStage,)  # causal estimators on the live windows (--estimators)
LATENCY_EVERY = 50  # sample one message in 50 for the latency figure


class LiveSink(RerunSink):
    """A :class:`RerunSink` for many small windows: the static legend names and colours of an
    entity are sent once, not with every window."""

    def __init__(self, recording_id: str | None = None):
        super().__init__(recording_id)
        self._static: dict[str, object] = {}

    def _first(self, entity: str, value):
        """``value`` the first time it is given for ``entity``, then None."""
        if value is None or self._static.get(entity) == value:
            return None
        self._static[entity] = value
        return value

    def scalars(self, entity, t_ns, values, names=None) -> None:
        if len(values) == 0:
            return
        names = self._first(entity, tuple(names) if names else None)
        super().scalars(entity, t_ns, values, list(names) if names else None)

    def points3d(self, entity, t_ns, xyz_m, radius: float = 0.3, color=None) -> None:
        if len(xyz_m) == 0:
            return
        color = self._first(entity, tuple(color) if color is not None else None)
        super().points3d(entity, t_ns, xyz_m, radius, color)

    def geopoints(self, entity, t_ns, lat_lon_deg, color=None) -> None:
        if len(lat_lon_deg) == 0:
            return
        color = self._first(entity, tuple(color) if color is not None else None)
        super().geopoints(entity, t_ns, lat_lon_deg, color)


class _Discard:
    """A sink that logs nothing (the live stages' second run, at the end, for their
    side effects on the block only: the ENU origin)."""

    entities: set[str] = set()

    def __getattr__(self, name):
        return lambda *args, **kwargs: None


class _Quiet:
    """A stage whose outputs are discarded (they were logged live)."""

    def __init__(self, stage):
        self.stage, self.name = stage, stage.name

    def wants(self, block) -> bool:
        return self.stage.wants(block)

    def process(self, block, sink) -> None:
        self.stage.process(block, _Discard())

    def finish(self, sink) -> None:
        self.stage.finish(_Discard())


class _Done(_Quiet):
    """A live estimator: it ran on the live windows, so it sits out the final run (keeping its
    place, so that the ``/events`` lines sort as in a replay)."""

    def wants(self, block) -> bool:
        return False


def window_block(items: list[tuple[str, object, int]], start_ns: int | None = None,
                 origin_lla=None) -> Block:
    """A :class:`Block` of ``(topic, message, host receive ns)`` items: fixed-layout topics as
    columns (with ``log_time_ns``), the others as message lists, in device-time order — as
    :func:`navscope.source.load` gives them."""
    groups: dict[str, tuple[list, list]] = {}
    for topic, msg, host_ns in items:
        group = groups.setdefault(topic, ([], []))
        group[0].append(msg)
        group[1].append(host_ns)
    columns, messages = {}, {}
    for topic, (msgs, logs) in groups.items():
        cls = type(msgs[0])
        if cls in cdr.BULK_MAP and all(type(x) is cls for x in msgs):
            cols = cdr.messages_to_columns(msgs)
            cols["log_time_ns"] = np.array(logs, np.int64)
            order = np.argsort(cols["stamp_ns"], kind="stable")
            if np.any(np.diff(order) != 1):
                cols = {k: v[order] for k, v in cols.items()}
            columns[topic] = cols
        else:
            messages[topic] = sorted(msgs, key=lambda x: getattr(x, "stamp_ns", 0))
    if start_ns is None:
        starts = [int(c["stamp_ns"][0]) for c in columns.values() if len(c["stamp_ns"])]
        starts += [v[0].stamp_ns for v in messages.values() if hasattr(v[0], "stamp_ns")]
        start_ns = min(starts) if starts else 0
    products = {"origin_lla": origin_lla} if origin_lla is not None else {}
    return Block(start_ns=start_ns, columns=columns, messages=messages, products=products)


class LiveView:
    """Feeds the recorder's decoded messages to the live stages (see the module docstring).

    ``overrides``: ``--config``/``--set`` settings of every stage (the live ones and, with
    ``estimators``, the others)."""

    def __init__(self, sink: RerunSink, overrides: dict | None = None, *,
                 estimators: bool = False, window_s: float = 0.2, max_queue: int = 50_000):
        self.overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        config.check_sections(self.overrides, {c.name for c in stages.ALL})
        self.sink, self.estimators, self.window_s = sink, estimators, window_s
        classes = list(LIVE_STAGES)
        if estimators:
            classes += ESTIMATOR_STAGES
            for cls in ESTIMATOR_STAGES:  # on unless switched off (off by default in replay)
                self.overrides.setdefault(cls.name, {}).setdefault("enabled", True)
        known = settings_sections(classes)
        self.pipeline = Pipeline(classes, {k: v for k, v in self.overrides.items()
                                           if k in known})
        for stage in self.pipeline.stages:
            if isinstance(stage, GpsStage):
                stage.live = True
        self._queue: deque = deque(maxlen=max_queue)
        self.offered = self.dropped = self.shown = 0
        self.latency_ms: list[float] = []  # serial read -> logged, every LATENCY_EVERY-th message
        self.error: str | None = None  # the live thread's failure (the recording went on)
        self.estimator_error: str | None = None
        self.estimator_stages: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._start_ns: int | None = None
        self._origin = None

    # -- recorder side (writer thread): never blocks, never raises
    def offer(self, topic: str, msg, host_ns: int) -> None:
        if self.error is not None:
            return
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append((topic, msg, host_ns))
        self.offered += 1

    # -- live thread
    def start(self) -> LiveView:
        self._thread = threading.Thread(target=self._run, name="navscope-live", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            # with the estimators, the final replay sends the live lines with its own
            self.pipeline.run(self._windows(), self.sink, flush_events=not self.estimators)
        except Exception as exc:  # noqa: BLE001 - a view failure must not stop the recording
            self.error = f"{type(exc).__name__}: {exc}"
            self._queue.clear()

    def _windows(self):
        return self.blocks(self._batches())

    def _batches(self):
        """Everything queued, every ``window_s``, until stopped and drained."""
        while True:
            stopping = self._stop.wait(self.window_s)
            items = []
            while True:
                try:
                    items.append(self._queue.popleft())
                except IndexError:
                    break
            if items:
                yield items
            if stopping and not self._queue:
                return

    def blocks(self, batches):
        """Blocks of successive lists of ``(topic, message, host ns)``; the recording start and
        the ENU origin (the first valid fix) carry over from one block to the next."""
        for items in batches:
            block = window_block(items, self._start_ns, self._origin)
            self._start_ns = block.start_ns
            self.shown += len(items)
            yield block  # resumed once the live stages have logged the block
            now = time.time_ns()
            if len(self.latency_ms) < 1_000_000:
                self.latency_ms.extend((now - items[k][2]) / 1e6
                                       for k in range(0, len(items), LATENCY_EVERY))
            if self._origin is None:
                self._origin = block.products.get("origin_lla")

    # -- end
    def finish(self, mcap_path=None) -> None:
        """Log what is still queued, then (``estimators``) run the other stages over the
        finalised recording ``mcap_path``; the sink stays open."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if not self.estimators:
            return
        if mcap_path is None or self.error is not None:
            self.estimator_error = ("not run: the recording was not finalised"
                                    if mcap_path is None else "not run: the live view failed")
            if self.sink is not None:
                self.pipeline.events.flush(self.sink)
        else:
            block = load(open_recording(mcap_path))
            pipeline = Pipeline(stages.ALL, self.overrides)
            live_estimators = {c.name for c in ESTIMATOR_STAGES}
            pipeline.stages = [_Quiet(s) if s.name in LIVE_NAMES else
                               _Done(s) if s.name in live_estimators else s
                               for s in pipeline.stages]
            index = {s.name: i for i, s in enumerate(pipeline.stages)}
            pipeline.events.merge(self.pipeline.events, {
                i: index[s.name] for i, s in enumerate(self.pipeline.stages) if s.name in index})
            pipeline.run([block], self.sink, default_workers())
            self.estimator_stages = [n for n in self.pipeline.ran if n in live_estimators] + [
                n for n in pipeline.ran if n not in LIVE_NAMES]

    def lines(self) -> list[str]:
        out = [f"live view: {self.shown} messages shown, {self.dropped} dropped "
               "(viewer behind; the recording is complete)" if self.dropped else
               f"live view: {self.shown} messages shown, none dropped"]
        if self.latency_ms:
            p50, p99 = np.percentile(self.latency_ms, [50, 99])
            out.append(f"live view latency (serial read to logged): p50 {p50:.0f} ms, "
                       f"p99 {p99:.0f} ms over {len(self.latency_ms)} sampled messages")
        if self.error:
            out.append(f"live view stopped early: {self.error}")
        if self.estimator_error:
            out.append(f"estimators failed: {self.estimator_error}")
        elif self.estimators:
            out.append("estimators on the recording: " + (", ".join(self.estimator_stages)
                                                          or "none had their inputs"))
        return out


class LiveTarget:
    """Where a live view goes: a spawned viewer (``view``), a web viewer on localhost
    (``serve``), an ``.rrd`` file (``save_path``), or several (file + viewer)."""

    def __init__(self, *, view: bool = False, serve: bool = False, save_path=None,
                 web_port: int = 9090, grpc_port: int = 9876):
        self.view, self.serve, self.save_path = view, serve, save_path
        self.web_port, self.grpc_port = web_port, grpc_port
        self.web: LocalWebViewer | None = None
        self.grpc_url: str | None = None

    def start_viewer(self) -> str | None:
        """Start the viewer (before the recording opens its ports); returns the URL to open."""
        if self.serve:
            self.web = LocalWebViewer(self.web_port, self.grpc_port).start()
            self.grpc_url = self.web.grpc_url
            return self.web.url
        if self.view:
            if not 1 <= self.grpc_port <= 65535:
                raise ViewerError(f"--grpc-port {self.grpc_port}: not a TCP port (1-65535)")
            self.grpc_url = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        return None

    def open_sink(self, recording_id: str, blueprint_name: str) -> LiveSink:
        sink = LiveSink(recording_id)
        if self.view:
            sink.rec.spawn(port=self.grpc_port, connect=False)
        sink.tee(grpc_url=self.grpc_url, save_path=self.save_path)
        sink.send_blueprint(blueprints.get(blueprint_name))
        return sink

    def serve_until(self, done) -> None:
        """Keep the web viewer up until ``done()`` is true (or the viewer exits)."""
        while not done() and self.web is not None and self.web.proc.poll() is None:
            time.sleep(0.2)

    def stop(self) -> None:
        if self.web is not None:
            self.web.stop()
