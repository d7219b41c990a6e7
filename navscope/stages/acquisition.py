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

Aided vs unaided (issue 9, thesis §5; ``aided``, when the aiding stage ran): the first
``aided_coherent_ms × aided_noncoherent`` (+ Tp − 1) ms of IF are searched twice on one engine
(bit-aware, M sums realigned for the code Doppler, signals ≥ ``cancel_dbhz`` cancelled before
the others are searched again) over the visible satellites of the latest aiding epoch: unaided =
satellite Doppler from ephemeris at the previous fix (± its error for 100 m / 1 s) + LO + user
± 250 Hz; aided = the same + the aiding stage's user-Doppler prediction ± ``user_halfwidth_hz``.
LO: warm = −drift·f_L1/c of the latest fix before the IF ± ``lo_warm_halfwidth_hz``; cold = 0 ±
``oscillator_ppm``. Logged as ``/acquisition/prnNN/search`` and ``search_aided`` (tensors only)
and ``/metrics/aiding/{cells,search_ms,search_cpu_ms,detected}_{unaided,aided}``,
``cell_reduction_factor``, ``time_reduction_factor`` (CPU; ``_wall``), ``detection_agreement``,
``warm_start`` and per PRN ``prnNN/{detected,code_phase_chips,doppler_hz,metric,threshold}_
{unaided,aided}``; with ``/truth/if`` (simulations) the scoring of both searches against the
truth: ``correct_*``, ``disagreements_aided_{right,wrong}``, ``target_detection_agreement`` (the
22 dB-Hz satellite of the Done-when), per PRN ``signal_present``, ``correct_*`` (see
:meth:`AcquisitionStage._truth_metrics`, docs/aiding.md).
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
from estimators.aiding import user_doppler as ud
from estimators.gnss.orbit import select_ephemerides
from estimators.gnss.time import F_L1_HZ
from navscope.acquisition_log import log_acquisition, logged_entities
from navscope.errors import UserError
from navscope.pipeline import Block
from recorders.iffile import decode_if

REFINE_MS = 10  # extra data (ms) kept after the dwell for the fine Doppler when available
# Warm start: the satellite Doppler is predicted at the previous fix's position and time.
WARM_POS_ERROR_M = 100.0
WARM_TIME_ERROR_S = 1.0
TARGET_CN0_DBHZ = 22.0  # issue 9 Done-when: "a 22 dB-Hz satellite acquired ... same detection"
CA_CHIP_RATE = 1.023e6  # C/A chips per s (code Doppler = f_D·chip rate/f_L1)


def _lag_close(a: int, b: int, n: int, tol: int = 2) -> bool:
    d = abs(int(a) - int(b)) % n
    return min(d, n - d) <= tol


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
    aided: bool = field(default=True, metadata={
        "doc": "with the aiding stage's user-Doppler predictions: search the first IF window "
               "twice, unaided (±250 Hz of user uncertainty) and aided (search_aided), and log "
               "cells, time and detections in /metrics/aiding/"})
    aided_start: str = field(default="warm", metadata={
        "doc": "LO of the aided/unaided comparison: warm (the receiver clock drift of the "
               "latest fix before the IF) or cold (unknown, ± oscillator_ppm)"})
    aided_coherent_ms: int = field(default=20, metadata={
        "doc": "coherent integration Tp (ms) of the aided/unaided comparison (bit-aware)"})
    aided_noncoherent: int = field(default=40, metadata={
        "doc": "non-coherent sums M of the aided/unaided comparison"})
    oscillator_ppm: float = field(default=1.0, metadata={
        "doc": "receiver oscillator uncertainty at a cold start (ppm of L1)"})
    lo_warm_halfwidth_hz: float = field(default=5.0, metadata={
        "doc": "LO half-width (Hz) at a warm start (drift of the previous fix)"})
    user_halfwidth_hz: float = field(default=6.0, metadata={
        "doc": "user-Doppler half-width (Hz) of the aided search around the sensor prediction"})
    cancel_dbhz: float = field(default=35.0, metadata={
        "doc": "aided/unaided comparison: signals detected at or above this C/N0 (dB-Hz) are "
               "cancelled before the other PRNs are searched again (0 = off)"})


class AcquisitionStage:
    """GPS L1 C/A acquisition of ``/gnss/if`` (search matrices, detections, C/N0)."""

    name = "acquisition"
    after = ("aiding", "spp", "vehicle")  # stages whose products it reads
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
        self.compared = False
        if s.aided_start not in ("warm", "cold"):
            raise UserError("acquisition.aided_start must be warm or cold")
        if not 1 <= s.aided_coherent_ms <= 20 or s.aided_noncoherent < 1:
            raise UserError("acquisition.aided_coherent_ms must be 1..20 and "
                            "aided_noncoherent >= 1")

    def wants(self, block: Block) -> bool:
        return block.has("/gnss/if")

    # -- windows -------------------------------------------------------------------------
    def _windows(self, msgs, dwell_ms: float | None = None):
        """Yield (t_first_ns, samples, fs, if_hz) search windows from contiguous messages
        (``dwell_ms`` defaults to the settings' Tp × M, + Tp − 1 when bit-aware)."""
        s = self.settings
        if dwell_ms is None:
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
                          and abs(int(msg.stamp_ns) - next_ns) <= max(per_sample_ns, 1.0))
            if not contiguous:
                buf, have, t0 = [], 0, msg.stamp_ns
            key = k
            buf.append(x)
            have += x.size
            next_ns = int(msg.stamp_ns) + int(round(x.size * per_sample_ns))  # int: 1e18 ns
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
        aiding = block.products.get("aiding")
        if s.aided and not self.compared and aiding and any(aiding["epochs"]):
            self.compared = self._compare(block, sink, aiding)

    # -- aided vs unaided (issue 9) -------------------------------------------------------
    def _lo(self, block, t_ns: int) -> tuple[float, float, str]:
        """(LO Doppler Hz, half-width Hz, start) at ``t_ns``: warm = −drift·f_L1/c of the
        latest valid fix strictly before ``t_ns`` (``products["spp"]``), else cold (0 ± ppm)."""
        s = self.settings
        cold = (0.0, s.oscillator_ppm * 1e-6 * F_L1_HZ, "cold")
        spp = block.products.get("spp")
        if s.aided_start != "warm" or spp is None:
            return cold
        t = np.asarray(spp.stamp_ns, np.int64)
        ok = np.flatnonzero(np.asarray(spp.valid, bool) & np.isfinite(spp.clock_drift_mps)
                            & (t < t_ns))
        if not ok.size:
            return cold
        return (-float(spp.clock_drift_mps[ok[-1]]) * ud.HZ_PER_MPS, s.lo_warm_halfwidth_hz,
                "warm")

    def _compare(self, block, sink, aiding) -> bool:
        """Search the first IF window unaided (user ±250 Hz) and aided (the aiding stage's
        user-Doppler prediction ± ``user_halfwidth_hz``), same satellite and LO windows, same
        engine; log both and the cells/time/detection metrics. False when not possible."""
        s = self.settings
        tp, m = s.aided_coherent_ms, s.aided_noncoherent
        dwell = tp * m + tp - 1
        win = next(self._windows(block.messages["/gnss/if"], dwell), None)
        events = block.products.get("events")
        if win is None:
            if events is not None:
                events.add(block.start_ns, f"acquisition: no {dwell} ms of contiguous IF for "
                           "the aided search", "WARN")
            return True
        t_if, x, fs, if_hz = win
        eps = [e for e in aiding["epochs"] if e is not None]
        before = [e for e in eps if e["t_ns"] <= t_if]
        ep = before[-1] if before else eps[0]
        raw = next(r for r in block.messages["/gnss/raw"] if int(r.stamp_ns) == ep["t_ns"])
        week = int(raw.week)
        tow = float(raw.rcv_tow_s) + (t_if - ep["t_ns"]) * 1e-9
        ephs = [e.ephemeris for e in block.messages["/gnss/ephemeris"]]
        wanted = {int(p) for p in s.prns}
        sel = select_ephemerides(ephs, week, tow)
        pred = {int(p): float(v) for p, v in zip(ep["prn"], ep["pred"], strict=True)
                if int(p) in wanted and int(p) in sel and np.isfinite(v)}
        if not pred:
            return False
        prns = sorted(pred)
        lo, lo_hw, start = self._lo(block, t_if)
        common = dict(lo_hz=lo, lo_halfwidth_hz=lo_hw, pos_error_m=WARM_POS_ERROR_M,
                      time_error_s=WARM_TIME_ERROR_S)
        orbits = [sel[p] for p in prns]
        budgets = {
            "aided": ud.doppler_budget(orbits, week, tow, ep["pos"],
                                       user_hz=[pred[p] for p in prns],
                                       user_halfwidth_hz=s.user_halfwidth_hz, **common),
            "unaided": ud.doppler_budget(orbits, week, tow, ep["pos"], user_hz=0.0,
                                         user_halfwidth_hz=ud.USER_SPAN_VEHICLE_HZ, **common),
        }
        eng = ParallelCodeSearch(fs, tp, prns=prns)
        out = {}
        try:
            for name, budget in budgets.items():  # aided first: it pays the cold caches
                cfg = AcquisitionConfig(
                    coherent_ms=tp, noncoherent=m, pfa=s.pfa, bit_aware=True,
                    refine_ms=REFINE_MS, windows=budget.windows(tp), code_doppler=True,
                    cancel_dbhz=s.cancel_dbhz or None)
                w0, c0 = time.perf_counter(), time.process_time()
                try:
                    res = acquire(x, fs, prns, if_hz, cfg, engine=eng)
                except ValueError as exc:
                    raise UserError(f"acquisition (aided comparison): {exc}") from None
                out[name] = (res, (time.perf_counter() - w0) * 1e3,
                             (time.process_time() - c0) * 1e3)
        finally:
            eng.close()
        for name, (res, _, _) in out.items():
            log_acquisition(sink.rec, res, int(t_if), aided=name == "aided",
                            max_code_bins=s.tensor_code_bins, metrics=False, profiles=False)
            sink.rec.reset_time()
            self._entities.update(logged_entities(res, aided=name == "aided", profiles=False))
        self._comparison_metrics(sink, out, start)
        if block.messages.get("/truth/if"):
            self._truth_metrics(sink, out, block.messages["/truth/if"][0], t_if, dwell)
        if events is not None:
            (ru, _, cu), (ra, _, ca) = out["unaided"], out["aided"]
            events.add(int(t_if), (
                f"aided acquisition ({start} start, {m} x {tp} ms): cells "
                f"{sum(r.n_cells for r in ru)} -> {sum(r.n_cells for r in ra)}, CPU "
                f"{cu:.0f} -> {ca:.0f} ms, detected {sum(r.detected for r in ru)} -> "
                f"{sum(r.detected for r in ra)} of {len(prns)}"), "INFO")
        return True

    @staticmethod
    def _comparison_metrics(sink, out, start: str) -> None:
        """``/metrics/aiding/{cells,search_ms,search_cpu_ms,detected}_{unaided,aided}``, the
        ``cell_reduction_factor``, ``time_reduction_factor`` (CPU time; ``_wall``: wall time)
        and ``detection_agreement`` (fraction of PRNs with the same detection and, when both
        detect, the same code phase within 2 samples); per PRN ``prnNN/detected_{...}`` and,
        when detected, ``prnNN/{code_phase_chips,doppler_hz}_{...}`` (code phase at the middle
        of the dwell: the M sums are realigned for the code Doppler); per PRN also the peak
        ``prnNN/metric_*`` and its detection ``prnNN/threshold_*``."""
        (ru, wu, cu), (ra, wa, ca) = out["unaided"], out["aided"]
        cells_u, cells_a = sum(r.n_cells for r in ru), sum(r.n_cells for r in ra)
        base = "/metrics/aiding"
        sink.metric(f"{base}/warm_start", 1.0 if start == "warm" else 0.0)
        for tag, res, wall, cpu, cells in (("unaided", ru, wu, cu, cells_u),
                                           ("aided", ra, wa, ca, cells_a)):
            sink.metric(f"{base}/cells_{tag}", cells)
            sink.metric(f"{base}/search_ms_{tag}", wall)
            sink.metric(f"{base}/search_cpu_ms_{tag}", cpu)
            sink.metric(f"{base}/detected_{tag}", sum(bool(r.detected) for r in res))
            for r in res:
                sink.metric(f"{base}/prn{r.prn:02d}/detected_{tag}", float(r.detected))
                # peak and threshold (χ²(2M)-normalised): the aided grid has fewer cells, so a
                # lower threshold for the same false-alarm probability of the grid
                sink.metric(f"{base}/prn{r.prn:02d}/metric_{tag}", r.metric)
                sink.metric(f"{base}/prn{r.prn:02d}/threshold_{tag}", r.threshold)
                if r.detected:
                    sink.metric(f"{base}/prn{r.prn:02d}/code_phase_chips_{tag}",
                                r.code_phase_chips)
                    sink.metric(f"{base}/prn{r.prn:02d}/doppler_hz_{tag}", r.doppler_hz)
        sink.metric(f"{base}/cell_reduction_factor", cells_u / max(cells_a, 1))
        sink.metric(f"{base}/time_reduction_factor", cu / max(ca, 1e-9))
        sink.metric(f"{base}/time_reduction_factor_wall", wu / max(wa, 1e-9))
        agree = [
            u.detected == a.detected and (not u.detected or _lag_close(
                u.code_phase_samples, a.code_phase_samples, u.grid.shape[1]))
            for u, a in zip(ru, ra, strict=True)]
        sink.metric(f"{base}/detection_agreement", float(np.mean(agree)) if agree else 0.0)

    @staticmethod
    def _truth_metrics(sink, out, truth, t_if: int, dwell_ms: float) -> None:
        """Scoring of both searches against ``/truth/if`` (the only truth read here): per PRN
        ``prnNN/signal_present`` and ``prnNN/correct_{unaided,aided}`` (detected exactly when the
        signal is in the IF, at its code phase within 1 chip at mid-dwell — the truth's code
        phase advanced by the code Doppler), ``correct_{unaided,aided}`` (counts),
        ``disagreements_aided_right`` / ``disagreements_aided_wrong`` (PRNs where the two
        searches differ and the aided one is / is not the correct one: a weak signal the aided
        search's lower threshold detects, a false alarm of the unaided search's larger grid)
        and, for the Done-when's 22 dB-Hz satellite (the IF signal closest to
        ``TARGET_CN0_DBHZ``), ``target_prn``, ``target_cn0_dbhz`` and
        ``target_detection_agreement`` (same detection and code phase, as
        ``detection_agreement``)."""
        base = "/metrics/aiding"
        tprn = np.asarray(truth.prn, int)
        cn0 = np.asarray(truth.cn0_dbhz, float)
        f_total = (np.asarray(truth.doppler_sat_hz, float) + np.asarray(truth.doppler_user_hz,
                                                                         float)
                   + np.asarray(truth.doppler_rx_clock_hz, float))
        dt_s = (t_if - int(truth.stamp_ns)) * 1e-9 + dwell_ms * 0.5e-3
        chips = np.asarray(truth.code_phase_chips, float) - f_total / F_L1_HZ * CA_CHIP_RATE * dt_s
        truth_of = {int(p): float(c) for p, c in zip(tprn, chips, strict=True)}

        def correct(r) -> bool:
            c = truth_of.get(int(r.prn))
            if c is None or not r.detected:
                return (c is None) == (not r.detected)
            return abs((r.code_phase_chips - c + 511.5) % 1023.0 - 511.5) <= 1.0

        (ru, _, _), (ra, _, _) = out["unaided"], out["aided"]
        right = wrong = 0
        n_ok = {"unaided": 0, "aided": 0}
        for u, a in zip(ru, ra, strict=True):
            cu, ca = correct(u), correct(a)
            n_ok["unaided"] += cu
            n_ok["aided"] += ca
            sink.metric(f"{base}/prn{u.prn:02d}/signal_present", float(int(u.prn) in truth_of))
            sink.metric(f"{base}/prn{u.prn:02d}/correct_unaided", float(cu))
            sink.metric(f"{base}/prn{u.prn:02d}/correct_aided", float(ca))
            if u.detected != a.detected or (u.detected and not _lag_close(
                    u.code_phase_samples, a.code_phase_samples, u.grid.shape[1])):
                right += ca and not cu
                wrong += not ca
        for tag, n in n_ok.items():
            sink.metric(f"{base}/correct_{tag}", n)
        sink.metric(f"{base}/disagreements_aided_right", right)
        sink.metric(f"{base}/disagreements_aided_wrong", wrong)
        searched = {int(r.prn) for r in ru}
        cand = [k for k in range(tprn.size) if int(tprn[k]) in searched]
        if cand:
            k = min(cand, key=lambda i: abs(cn0[i] - TARGET_CN0_DBHZ))
            u = next(r for r in ru if int(r.prn) == int(tprn[k]))
            a = next(r for r in ra if int(r.prn) == int(tprn[k]))
            same = bool(u.detected == a.detected and (not u.detected or _lag_close(
                u.code_phase_samples, a.code_phase_samples, u.grid.shape[1])))
            sink.metric(f"{base}/target_prn", int(tprn[k]))
            sink.metric(f"{base}/target_cn0_dbhz", float(cn0[k]))
            sink.metric(f"{base}/target_detection_agreement", float(same and u.detected))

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
