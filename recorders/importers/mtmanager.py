"""Xsens MT Manager text exports (``.txt``) and binary logs (``.mtb``) -> ``/imu``,
``/imu/mag``, ``/imu/temperature``, ``/baro`` (decoded by :mod:`recorders.mtmanager`).

Topics: the first device imported goes to the standard topics; every further device (another
export file, or another bus id of an Awinda ``.mtb``) to ``/imu_<DEVICEID>`` (and
``/imu_<DEVICEID>/mag``, ...), so several sensors of one trial stay apart.

Time: the export's UTC columns (or the MTData2 UTC item) when valid; otherwise relative time from
SampleTimeFine (10 kHz) or the packet counter, started at ``--start`` (default the Unix epoch).
Exports of one trial share the master's clock: when several are imported together each keeps its
offset to the earliest one (SampleTimeFine, else PacketCounter / update rate), so the sensors stay
aligned.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recorders import mtmanager
from recorders.importers.base import Collected, ImporterError, ImportOptions
from recorders.messages import FluidPressure, Imu, MagneticField, Temperature

NONE = 1 << 62  # "no such column"
SUFFIX = {Imu: "", MagneticField: "/mag", Temperature: "/temperature", FluidPressure: "/baro"}


def looks_like_export(head: bytes) -> bool:
    text = head.decode("utf-8", "replace")
    return text.startswith("//") and ("PacketCounter" in text or "MT Manager" in text
                                      or "Xsens" in text or "SampleTimeFine" in text)


class MtImporter:
    """Keeps the device -> topic assignment and the shared time origin across files."""

    def __init__(self, out: Collected, opts: ImportOptions):
        self.out, self.opts = out, opts
        self.devices: list[str] = []
        self.origin: tuple[int, int] | None = None

    def prefix(self, device: str) -> str:
        if device not in self.devices:
            self.devices.append(device)
        return "/imu" if self.devices[0] == device else f"/imu_{device}"

    def _emit(self, device: str, msgs: list) -> None:
        base = self.prefix(device)
        by_cls: dict[type, list] = {}
        for m in msgs:
            by_cls.setdefault(type(m), []).append(m)
        for cls, lst in by_cls.items():
            if cls is FluidPressure:
                topic = "/baro" if base == "/imu" else f"{base}/baro"
            else:
                topic = base + SUFFIX[cls]
            self.out.add(topic, lst)

    def export(self, path: Path, exports: list[Path]) -> None:
        exp = mtmanager.read_mt_export(path)
        if not len(exp):
            raise ImporterError(f"{path}: MT Manager export without data rows")
        start = self.opts.start_utc_ns or 0
        first = self._first_counts(path)
        if self.origin is None:
            self.origin = tuple(min(c) for c in zip(*(self._first_counts(p) for p in exports),
                                                       strict=True))
        if first[0] < NONE and self.origin[0] < NONE:  # SampleTimeFine: 10 kHz
            start += ((first[0] - self.origin[0]) % (1 << 32)) * 100_000
        elif first[1] < NONE and self.origin[1] < NONE:  # PacketCounter at the update rate
            rate = exp.update_rate_hz or 100.0
            start += round(((first[1] - self.origin[1]) % (1 << 16)) * 1e9 / rate)
        msgs = mtmanager.export_to_messages(exp, start_ns=start)
        device = exp.device_id or path.stem
        self._emit(device, msgs)
        self.out.note(f"{path.name}: MT Manager export, device {device}, {len(exp)} rows, "
                      f"{exp.update_rate_hz or '?'} Hz, {exp.coordinate_system} -> "
                      f"{self.prefix(device)}"
                      + (f", {exp.bad_rows} bad rows skipped" if exp.bad_rows else ""))
        if self.opts.start_utc_ns is None and not any(c.startswith("UTC_") and
                                                      np.isfinite(exp.data[c]).any()
                                                      for c in exp.data):
            self.out.note(f"{path.name}: no UTC in the export: starts at the Unix epoch "
                          "(use --start)")

    @staticmethod
    def _first_counts(path: Path) -> tuple[int, int]:
        """(SampleTimeFine, PacketCounter) of the first data row; NONE where absent."""
        found = [NONE, NONE]
        try:
            with Path(path).open("r", encoding="utf-8", errors="replace") as fh:
                cols = None
                for line in fh:
                    if line.startswith("//") or not line.strip():
                        continue
                    cells = line.rstrip("\r\n").split("\t")
                    if cols is None:
                        cols = [c.strip() for c in cells]
                        continue
                    for k, name in enumerate(("SampleTimeFine", "PacketCounter")):
                        if name in cols and cols.index(name) < len(cells) and \
                                cells[cols.index(name)].strip():
                            found[k] = int(float(cells[cols.index(name)]))
                    break
        except (OSError, ValueError):
            pass
        return found[0], found[1]

    def mtb(self, path: Path) -> None:
        log = mtmanager.read_mtb(path)
        bids = sorted({f.bid for f in log.frames if f.mid == 0x36})
        if not bids:
            raise ImporterError(f"{path}: no MTData2 frames in the .mtb log")
        for bid in bids:
            msgs = mtmanager.mtb_to_messages(log, bid, start_ns=self.opts.start_utc_ns or 0)
            dev = log.devices.get(bid)
            device = f"{dev:08X}" if dev is not None else f"bid{bid:02X}"
            self._emit(device, msgs)
        st = log.stats
        self.out.note(f"{path.name}: .mtb, {len(log.frames)} frames, devices "
                      f"{', '.join(self.devices)}; checksum errors {st.bad_checksum}"
                      + (f", unknown data ids {dict(log.unknown_xdi)}" if log.unknown_xdi
                         else ""))
