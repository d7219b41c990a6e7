"""Generic line protocol of a stand-alone barometer: one text line per sample, parsed with a
configurable regular expression.

The default pattern accepts ``P=101325.12,T=21.5`` (pressure in Pa, temperature in °C; the
temperature is optional). A pattern must have a named group ``p`` and may have ``t``; values are
multiplied by ``pressure_scale_to_Pa`` (e.g. 100 for a device that prints hPa) and offset by
``temperature_offset_degC``. Optional ``*HH`` NMEA-style XOR checksum is verified when present.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from recorders.messages import FluidPressure, Temperature

DEFAULT_PATTERN = (r"^\s*P\s*=\s*(?P<p>[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"
                   r"(?:\s*[,;]\s*T\s*=\s*(?P<t>[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?))?\s*$")
MAX_LINE = 256


@dataclass
class BaroStats:
    lines: int = 0
    samples: int = 0
    unparsed: int = 0
    bad_checksum: int = 0
    out_of_range: int = 0
    too_long: int = 0


def encode_line(pressure_Pa: float, temperature_degC: float | None = None) -> bytes:
    """Line of the default protocol, CR LF terminated (used by the simulated barometer)."""
    text = f"P={pressure_Pa:.2f}"
    if temperature_degC is not None:
        text += f",T={temperature_degC:.2f}"
    return (text + "\r\n").encode("ascii")


class BaroLineParser:
    """Incremental parser: ``feed(bytes, stamp_ns)`` -> FluidPressure (and Temperature) messages
    stamped with ``stamp_ns`` (the barometer has no clock of its own; pass the host receive
    time). Garbage lines are counted, never raised; pressures outside
    ``[min_Pa, max_Pa]`` are rejected and counted."""

    def __init__(self, pattern: str = DEFAULT_PATTERN, pressure_scale_to_Pa: float = 1.0,
                 temperature_offset_degC: float = 0.0, min_Pa: float = 1_000.0,
                 max_Pa: float = 120_000.0):
        self.regex = re.compile(pattern)
        if "p" not in self.regex.groupindex:
            raise ValueError("barometer pattern needs a named group 'p' (pressure)")
        self.scale = pressure_scale_to_Pa
        self.t_offset = temperature_offset_degC
        self.min_Pa, self.max_Pa = min_Pa, max_Pa
        self.stats = BaroStats()
        self._buf = bytearray()

    def feed(self, data: bytes, stamp_ns: int = 0) -> list[FluidPressure | Temperature]:
        out: list[FluidPressure | Temperature] = []
        self._buf += data
        while True:
            idx = -1
            for sep in (b"\n", b"\r"):
                k = self._buf.find(sep)
                if k >= 0 and (idx < 0 or k < idx):
                    idx = k
            if idx < 0:
                if len(self._buf) > MAX_LINE:
                    self.stats.too_long += 1
                    self._buf.clear()
                break
            raw = bytes(self._buf[:idx])
            del self._buf[: idx + 1]
            if raw.strip():
                out.extend(self.parse_line(raw.decode("ascii", "replace"), stamp_ns))
        return out

    def parse_line(self, line: str, stamp_ns: int = 0) -> list[FluidPressure | Temperature]:
        self.stats.lines += 1
        line = line.strip()
        star = line.rfind("*")
        if star >= 0 and len(line) - star == 3:
            cs = 0
            for ch in line[:star].lstrip("$").encode("ascii", "replace"):
                cs ^= ch
            try:
                ok = int(line[star + 1 :], 16) == cs
            except ValueError:
                ok = False
            if not ok:
                self.stats.bad_checksum += 1
                return []
            line = line[:star].lstrip("$")
        m = self.regex.search(line)
        if m is None:
            self.stats.unparsed += 1
            return []
        try:
            p = float(m.group("p")) * self.scale
        except (TypeError, ValueError):
            self.stats.unparsed += 1
            return []
        if not (math.isfinite(p) and self.min_Pa <= p <= self.max_Pa):
            self.stats.out_of_range += 1
            return []
        out: list[FluidPressure | Temperature] = [FluidPressure(stamp_ns, p)]
        t = m.groupdict().get("t")
        if t is not None:
            try:
                tv = float(t) + self.t_offset
            except ValueError:
                tv = math.nan
            if math.isfinite(tv):
                out.append(Temperature(stamp_ns, tv))
        self.stats.samples += 1
        return out
