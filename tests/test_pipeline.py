"""The pipeline: stages on parallel threads give exactly the sequential outputs, dependencies are
respected, a failing stage stops the run with its own error, and the ``/events`` order does not
depend on thread timing."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from navscope import stages
from navscope.cli import main
from navscope.errors import UserError
from navscope.pipeline import Block, Pipeline, default_workers
from navscope.source import load, open_recording
from tests.stage_sink import CaptureSink


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipe")
    out = {}
    for scenario in ("pocket-walk", "urban-drive"):
        path = d / f"{scenario}.mcap"
        assert main(["simulate", scenario, "-o", str(path), "--duration", "150",
                     "--seed", "3"]) == 0
        out[scenario] = path
    return out


def _run(path, workers, overrides=None):
    sink = CaptureSink()
    pipeline = Pipeline(stages.ALL, overrides or {})
    pipeline.run([load(open_recording(path))], sink, workers)
    return sink, pipeline.ran


def _same(a: CaptureSink, b: CaptureSink) -> None:
    assert a.series.keys() == b.series.keys()
    for k, (ta, va, na) in a.series.items():
        tb, vb, nb = b.series[k]
        assert np.array_equal(ta, tb), k
        assert np.array_equal(va, vb, equal_nan=True), k
        assert na == nb, k
    assert a.metrics.keys() == b.metrics.keys()
    for k, v in a.metrics.items():
        assert v == b.metrics[k] or (np.isnan(v) and np.isnan(b.metrics[k])), k
    assert a.texts == b.texts  # /events included: same lines in the same order


@pytest.mark.parametrize("scenario", ["pocket-walk", "urban-drive"])
def test_parallel_stages_equal_sequential(recordings, scenario):
    seq, ran_seq = _run(recordings[scenario], 1)
    par, ran_par = _run(recordings[scenario], 3)
    assert ran_seq == ran_par
    assert len(ran_seq) >= 9
    _same(seq, par)


def test_pedestrian_stages_skip_vehicle_recordings(recordings):
    sink, ran = _run(recordings["urban-drive"], 2)
    assert "vehicle" in ran and "pns" not in ran and "hybrid" not in ran
    assert not any(k.startswith(("/pns", "/map/pns", "/map/hybrid")) for k in sink.series)
    assert sink.events("pns: not run (the attitude stage found a vehicle recording")
    forced, ran = _run(recordings["urban-drive"], 2, {"pns": {"force": True}})
    assert "pns" in ran and "/map/pns" in forced.series


class _Stage:
    """A stage that sleeps, records when it ran and adds events at a shared timestamp."""

    Settings = None

    def __init__(self, name, after=(), sleep_s=0.0, fail=False, log=None):
        self.name, self.after, self.sleep_s, self.fail, self.log = name, after, sleep_s, fail, log

    def wants(self, block):
        return True

    def process(self, block, sink):
        start = time.monotonic()
        time.sleep(self.sleep_s)
        if self.fail:
            raise RuntimeError(f"{self.name} failed")
        for k in range(2):
            block.products["events"].add(100, f"{self.name} {k}")
        block.products[self.name] = threading.get_ident()
        self.log.append((self.name, start, time.monotonic()))

    def finish(self, sink):
        pass


def _pipeline(*specs):
    log: list = []
    p = Pipeline([], {})
    p.stages = [_Stage(*spec[:2], *spec[2:], log=log) for spec in specs]
    return p, log


def test_dependencies_and_event_order():
    # c waits for a; b is independent and slow, so it finishes last on 3 threads
    p, log = _pipeline(("a", (), 0.05), ("b", (), 1.0), ("c", ("a",), 0.0))
    sink = CaptureSink()
    p.run([Block(start_ns=0)], sink, workers=3)
    times = {name: (s, e) for name, s, e in log}
    assert times["c"][0] >= times["a"][1]
    assert times["b"][1] > times["c"][1]  # b ran beside a and c
    assert p.ran == ["a", "b", "c"]  # pipeline order, not finishing order
    assert [t for _, t, _ in sink.texts["/events"]] == ["a 0", "a 1", "b 0", "b 1", "c 0", "c 1"]


def test_failing_stage_stops_its_dependents():
    p, log = _pipeline(("a", (), 0.0, True), ("b", (), 0.1), ("c", ("a",), 0.0))
    with pytest.raises(RuntimeError, match="a failed"):
        p.run([Block(start_ns=0)], CaptureSink(), workers=2)
    assert "c" not in [name for name, _, _ in log]


def test_workers_setting(monkeypatch):
    monkeypatch.setenv("NAVSCOPE_WORKERS", "1")
    assert default_workers() == 1
    monkeypatch.setenv("NAVSCOPE_WORKERS", "two")
    with pytest.raises(UserError, match="positive integer"):
        default_workers()
    monkeypatch.delenv("NAVSCOPE_WORKERS")
    assert 1 <= default_workers() <= 2
