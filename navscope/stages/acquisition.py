"""Replay stage ``acquisition``: GPS L1 C/A acquisition of the ``/gnss/if`` sample blocks.

Consecutive ``/gnss/if`` messages (contiguous in time, same rate/IF/format) are decoded with
``recorders.iffile.decode_if`` and joined into search windows of ``coherent_ms × noncoherent``
ms (+ ``coherent_ms − 1`` with ``bit_aware``, + the fine-Doppler margin when the data holds it);
each window is searched (``estimators.acquisition.search.acquire``) and logged at the time of its
first sample, up to ``max_blocks`` windows. Outputs (docs/rerun-entities.md):
``/acquisition/prnNN/{search,doppler_profile,code_profile}``, ``/acquisition/cn0_dbhz`` (see
:mod:`navscope.acquisition_log`), one ``/events`` INFO line per detection, and the static
``/metrics/acquisition/{searches,detected,search_ms}`` plus per PRN
``/metrics/acquisition/prnNN/{detected,cn0_dbhz,doppler_hz,code_phase_chips}`` (detected = the
fraction of windows in which the PRN was detected; the others from its last detection).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    SearchWindow,
    acquire,
    default_doppler_step_hz,
)
from navscope.acquisition_log import log_acquisition, logged_entities
from navscope.errors import UserError
from navscope.pipeline import Block
from recorders.iffile import decode_if

REFINE_MS = 10  # extra data (ms) kept after the dwell for the fine Doppler when available


@dataclass
class AcquisitionSettings:
    enabled: bool = field(default=True, metadata={"doc": "acquire GPS L1 C/A in /gnss/if"})
    prns: tuple = field(default=tuple(range(1, 33)), metadata={"doc": "PRNs searched"})
    coherent_ms: int = field(default=1, metadata={"doc": "coherent integration Tp, ms (1..20)"})
    noncoherent: int = field(default=1, metadata={"doc": "non-coherent sums M"})
    doppler_center_hz: float = field(default=0.0, metadata={"doc": "Doppler search centre, Hz"})
    doppler_span_hz: float = field(
        default=10_000.0, metadata={"doc": "Doppler search half-width, Hz"})
    doppler_step_hz: float = field(
        default=0.0, metadata={"doc": "Doppler bin width, Hz (0 = 1/(2·Tp))"})
    pfa: float = field(
        default=1e-3, metadata={"doc": "false-alarm probability of one PRN's whole grid"})
    bit_aware: bool = field(
        default=False, metadata={"doc": "search the navigation-bit alignment of the blocks"})
    max_blocks: int = field(
        default=1, metadata={"doc": "search windows processed (0 = every window)"})
    tensor_code_bins: int = field(
        default=4096, metadata={"doc": "search tensors max-pooled to at most this many code "
                                       "columns"})


class AcquisitionStage:
    """GPS L1 C/A acquisition of ``/gnss/if`` (search matrices, detections, C/N0)."""

    name = "acquisition"
    Settings = AcquisitionSettings

    def __init__(self, settings: AcquisitionSettings):
        s = settings
        if not 1 <= s.coherent_ms <= 20:
            raise UserError("acquisition.coherent_ms must be 1..20")
        if s.noncoherent < 1:
            raise UserError("acquisition.noncoherent must be at least 1")
        if not 0 < s.pfa < 1:
            raise UserError("acquisition.pfa must be in (0, 1)")
        if s.doppler_span_hz < 0 or s.doppler_step_hz < 0:
            raise UserError("acquisition.doppler_span_hz and doppler_step_hz must be >= 0")
        bad = [p for p in s.prns if not isinstance(p, int) or not 1 <= p <= 32]
        if bad or not s.prns:
            raise UserError("acquisition.prns must list PRNs 1..32")
        self.settings = s
        step = s.doppler_step_hz or default_doppler_step_hz(s.coherent_ms)
        self.config = AcquisitionConfig(
            coherent_ms=s.coherent_ms, noncoherent=s.noncoherent, pfa=s.pfa,
            bit_aware=s.bit_aware, refine_ms=REFINE_MS,
            window=SearchWindow(s.doppler_center_hz, s.doppler_span_hz, step))
        self._engines: dict[float, ParallelCodeSearch] = {}
        self.searches = 0
        self.search_s = 0.0
        self.detections: dict[int, list] = {int(p): [] for p in s.prns}
        self._entities: set[str] = set()

    def wants(self, block: Block) -> bool:
        return block.has("/gnss/if")

    # -- windows -------------------------------------------------------------------------
    def _windows(self, msgs):
        """Yield (t_first_ns, samples, fs, if_hz) search windows from contiguous messages."""
        s = self.settings
        dwell_ms = s.coherent_ms * s.noncoherent + (s.coherent_ms - 1 if s.bit_aware else 0)
        buf: list[np.ndarray] = []
        have = 0
        t0 = None
        key = None
        next_ns = None
        for msg in sorted(msgs, key=lambda m: m.stamp_ns):
            try:
                x = decode_if(msg.samples, msg.format)
            except ValueError as exc:
                raise UserError(f"/gnss/if at {msg.stamp_ns} ns: {exc}") from None
            fs = float(msg.sample_rate_hz)
            k = (fs, float(msg.if_freq_hz), msg.format)
            per_sample_ns = 1e9 / fs
            contiguous = (key == k and next_ns is not None
                          and abs(msg.stamp_ns - next_ns) <= per_sample_ns)
            if not contiguous:
                buf, have, t0 = [], 0, msg.stamp_ns
            key = k
            buf.append(x)
            have += x.size
            next_ns = msg.stamp_ns + x.size * per_sample_ns
            need = int(round(dwell_ms * 1e-3 * fs))
            want = int(round(max(dwell_ms, REFINE_MS) * 1e-3 * fs))
            while have >= want:
                joined = np.concatenate(buf)
                yield t0, joined[:want], fs, k[1]
                rest = joined[need:]
                t0 = t0 + int(round(need * per_sample_ns))
                buf, have = [rest], rest.size
        if buf and have >= int(round(dwell_ms * 1e-3 * key[0])):
            yield t0, np.concatenate(buf), key[0], key[1]

    def process(self, block: Block, sink) -> None:
        s = self.settings
        events = block.products.get("events")
        for t_ns, x, fs, if_hz in self._windows(block.messages["/gnss/if"]):
            if s.max_blocks and self.searches >= s.max_blocks:
                break
            eng = self._engines.get(fs)
            if eng is None:
                eng = ParallelCodeSearch(fs, s.coherent_ms, prns=s.prns)
                self._engines[fs] = eng
            c0 = time.perf_counter()
            try:
                results = acquire(x, fs, list(s.prns), if_hz, self.config, engine=eng)
            except ValueError as exc:
                raise UserError(f"acquisition: {exc}") from None
            self.search_s += time.perf_counter() - c0
            self.searches += 1
            log_acquisition(sink.rec, results, int(t_ns), max_code_bins=s.tensor_code_bins,
                            metrics=False)
            sink.rec.reset_time()
            self._entities.update(logged_entities(results))
            for r in results:
                if not r.detected:
                    continue
                self.detections[r.prn].append(r)
                if events is not None:
                    events.add(int(t_ns), (
                        f"acquisition: PRN {r.prn:02d} detected, code phase "
                        f"{r.code_phase_samples} samples ({r.code_phase_chips:.2f} chips), "
                        f"Doppler {r.doppler_hz:+.1f} Hz, C/N0 {r.cn0_dbhz:.1f} dB-Hz, "
                        f"{r.noncoherent} x {r.coherent_ms} ms"), "INFO")
        block.products["acquisition"] = self.detections

    def finish(self, sink) -> None:
        sink.entities.update(self._entities)
        n = max(self.searches, 1)
        sink.metric("/metrics/acquisition/searches", self.searches)
        sink.metric("/metrics/acquisition/detected",
                    sum(1 for v in self.detections.values() if v))
        sink.metric("/metrics/acquisition/search_ms", self.search_s * 1e3 / n)
        for prn, hits in self.detections.items():
            base = f"/metrics/acquisition/prn{prn:02d}"
            sink.metric(f"{base}/detected", len(hits) / n)
            if hits:
                last = hits[-1]
                sink.metric(f"{base}/cn0_dbhz", last.cn0_dbhz)
                sink.metric(f"{base}/doppler_hz", last.doppler_hz)
                sink.metric(f"{base}/code_phase_chips", last.code_phase_chips)
        for eng in self._engines.values():
            eng.close()
        self._engines.clear()
